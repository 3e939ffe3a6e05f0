"""Benchmark (not a test): where the settled seed grid's time goes at a number of
sprag units. All 36 points (200-600 rpm x 0, 2.5, 5, 7 N m) in one vmapped batch:
the run up from rest (12 revolutions, loose tolerances), the whole orbit search
(run up included), one revolution map and one exact Jacobian of it at the orbit,
and the same over the map the search used (``1 / n`` revolution with the units
relabelled, for several units); first call (compile and run) and the warm median
of three, and the exact Jacobians each point's search took.

Run: ``PYTHONPATH=. python benchmarks/bench_orbit_phases.py UNITS`` (compare two
unit counts in one session, beside the same load).
"""

from __future__ import annotations

import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import bcvt_jax as bcvt
from bcvt_jax._model.dynamics import rest_state
from bcvt_jax._solve import orbit as orbit_mod
from bcvt_jax._solve import solve as solve_mod


def main(units: int) -> None:
    rpm, torque = (jnp.asarray(a.ravel()) for a in np.meshgrid(
        np.arange(200.0, 601.0, 50.0), [0.0, 2.5, 5.0, 7.0], indexing="ij"))
    p, o = bcvt.Params(n_units=units), solve_mod.Options()
    point = lambda r, b: solve_mod.operating_point(p, r, b)  # noqa: E731

    def runup(r, b):
        q, d = point(r, b)
        t = o.warmup_cycles * solve_mod.period(d)
        loose = solve_mod.Options(rtol=1e-6, atol=1e-6)
        return solve_mod.solve(q, d, rest_state(q, d), t, t[None], loose)[0][-1]

    def search(r, b):
        orb, _ = orbit_mod.find_orbit(*point(r, b), o)
        return orb.x, orb.newton_steps, orb.span

    def one_map(r, b, x, span):
        return orbit_mod.cycle_map(x, *point(r, b), o, revolutions=span)[0]

    def jacobian(r, b, x, span):
        return orbit_mod._map_and_jacobian(x, *point(r, b), o, span)[1]

    def timed(fn, *args):
        fn = jax.jit(jax.vmap(fn))
        t = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        first = time.perf_counter() - t
        warm = []
        for _ in range(3):
            t = time.perf_counter()
            jax.block_until_ready(fn(*args))
            warm.append(time.perf_counter() - t)
        return out, first, float(np.median(warm))

    print(f"{units} unit(s), 36 points: phase, first call s, warm s")
    _, first, warm = timed(runup, rpm, torque)
    print(f"  run up            {first:7.2f} {warm:7.3f}")
    (x, steps, span), first, warm = timed(search, rpm, torque)
    print(f"  orbit search      {first:7.2f} {warm:7.3f}")
    for over, s in (("revolution", jnp.ones_like(span)), ("search's", span)):
        for name, fn in ((f"{over} map", one_map), ("exact Jacobian", jacobian)):
            _, first, warm = timed(fn, rpm, torque, x, s)
            print(f"  {name:17s} {first:7.2f} {warm:7.3f}")
    print("  the search's map spans (revolutions):", sorted(set(np.asarray(span).tolist())))
    print("  exact Jacobians per point:", np.asarray(steps).tolist())


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 1)
