"""Benchmark (not a test): the cost of one Rosenbrock step of the dynamic model at a
number of sprag units. A batch of 8 operating points (250-600 rpm, 0-7 N m) at random
states, vmapped as the package's chunks are, stepped 200 times in a compiled loop with
the parameters traced (as in the package's programs); the median of seven loops.

Run: ``PYTHONPATH=. python benchmarks/bench_step.py [UNITS ...]`` (default 1 8).
"""

from __future__ import annotations

import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import bcvt_jax as bcvt
from bcvt_jax._solve import solve as solve_mod

LANES, STEPS = 8, 200


def step_time(units: int) -> float:
    """Median seconds of one vmapped step of ``LANES`` points at ``units`` units."""
    p = bcvt.Params(n_units=units)
    rpm, torque = jnp.linspace(250.0, 600.0, LANES), jnp.linspace(0.0, 7.0, LANES)
    ys = 0.1 * jax.random.normal(jax.random.PRNGKey(0), (LANES, 2 * units + 2))
    solver = solve_mod.solver(p)

    def loop(p, rpm, torque, ys):
        def one(r, b, y):
            q, d = solve_mod.operating_point(p, r, b)
            return solver.step(solve_mod._TERM, 0.01, 0.0101, y, (q, d), None, False)[0]

        def body(i, acc):
            return acc + jnp.sum(jax.vmap(one)(rpm, torque, ys + 1e-9 * i))

        return jax.lax.fori_loop(0, STEPS, body, 0.0)

    run = jax.jit(loop)
    jax.block_until_ready(run(p, rpm, torque, ys))
    times = []
    for _ in range(7):
        t = time.perf_counter()
        jax.block_until_ready(run(p, rpm, torque, ys))
        times.append(time.perf_counter() - t)
    return float(np.median(times)) / STEPS


def main(units: list[int]) -> None:
    for u in units:
        print(f"{u} unit(s), {LANES} points: {step_time(u) * 1e6:6.1f} us a step", flush=True)


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [1, 8])
