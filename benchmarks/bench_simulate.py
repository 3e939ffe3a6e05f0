"""Benchmark of the dynamic simulation on the seed grid (not a test).

36 operating points (200-600 rpm in 50 rpm steps x 0, 2.5, 5, 7 N m), one
sprag unit, 3 s from rest each:

- compile time and warm wall time of the vmapped JAX run (``simulate(...,
  steady=False)``);
- warm time of the gradient of a grid loss (squared error of the 36 window
  speed ratios against a target, w.r.t. every parameter) against the warm
  forward time of the same loss;
- in the same run, the baseline a Python user would write: the same smoothed
  model as a numpy right-hand side in ``scipy.integrate.solve_ivp`` (LSODA and
  Radau, same tolerances; the faster counts), looped over the grid
  (``benchmarks/baseline_scipy.py``);
- the time to the settled grid: 36 steady-state speed ratios (Newton shooting),
  and the gradient of a loss on them (implicit function theorem on each orbit:
  one reverse-mode cycle per point) against that loss's forward time.

Run: ``PYTHONPATH=. python benchmarks/bench_simulate.py [--baseline-points N]``
(N < 36 times the baseline on N points spread evenly over the grid and scales
it to 36). Warm times are the median of three calls (the machine is shared).
"""

from __future__ import annotations

import argparse
import importlib.util
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from bcvt_jax import Params, run_trace, simulate, steady_speed_ratio

RTOL, ATOL = 1e-7, 1e-6  # the package defaults, used by both sides
DURATION = 3.0


def _baseline_module():
    spec = importlib.util.spec_from_file_location(
        "baseline_scipy", Path(__file__).with_name("baseline_scipy.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _timed(fn, *args):
    t = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    return out, time.perf_counter() - t


def _warm(fn, *args):
    """Median wall time of three warm calls."""
    times = [_timed(fn, *args)[1] for _ in range(3)]
    return float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline-points", type=int, default=36)
    args = ap.parse_args()
    p = Params()
    rpm, tb = (a.ravel() for a in np.meshgrid(np.arange(200.0, 601.0, 50.0),
                                               [0.0, 2.5, 5.0, 7.0], indexing="ij"))

    def forward():
        return simulate(p, rpm, tb, duration=DURATION, n_samples=2, steady=False,
                        rtol=RTOL, atol=ATOL).window_speed_ratio

    ratio, t_first = _timed(forward)
    t_warm = _warm(forward)

    # differentiable grid loss: window speed ratio over the last whole crank cycle
    period = 60.0 / rpm
    k = np.floor(DURATION / period)
    ts = jnp.asarray(np.stack([(k - 1) * period, k * period], axis=1))
    target = jnp.asarray(np.asarray(ratio) * 1.05)

    @jax.jit
    def loss(params):
        def one(r, b, t):
            tr = run_trace(params, r, b, t, rtol=RTOL, atol=ATOL)
            return (tr.tho[1] - tr.tho[0]) / (2 * jnp.pi)
        got = jax.vmap(one)(jnp.asarray(rpm), jnp.asarray(tb), ts)
        return jnp.mean((got - target) ** 2)

    grad = jax.jit(jax.grad(loss))
    _timed(loss, p)
    t_loss = _warm(loss, p)
    _, t_grad_first = _timed(grad, p)
    t_grad = _warm(grad, p)

    def settled():
        return simulate(p, rpm, tb, duration=DURATION, n_samples=2, rtol=RTOL,
                        atol=ATOL).speed_ratio

    steady, t_settled_first = _timed(settled)
    t_settled = _warm(settled)

    target_s = jnp.asarray(np.asarray(steady) * 1.05)

    @jax.jit
    def settled_loss(params):
        one = lambda r, b: steady_speed_ratio(params, r, b, rtol=RTOL, atol=ATOL)  # noqa: E731
        got = jax.vmap(one)(jnp.asarray(rpm), jnp.asarray(tb))
        return jnp.mean((got - target_s) ** 2)

    settled_grad = jax.jit(jax.grad(settled_loss))
    _timed(settled_loss, p)
    t_sloss = _warm(settled_loss, p)
    _timed(settled_grad, p)
    t_sgrad = _warm(settled_grad, p)

    base = _baseline_module()
    m = max(1, min(36, args.baseline_points))
    pick = np.unique(np.linspace(0, 35, m).round().astype(int))
    m = len(pick)
    pd = p.to_dict()
    t_base = {}
    for method in ("LSODA", "Radau"):
        t0 = time.perf_counter()
        for r, b in zip(rpm[pick], tb[pick]):
            sol = base.simulate_np(pd, r, b, DURATION, RTOL, ATOL, method)
            base.speed_ratio_np(sol, r, 1)
        t_base[method] = (time.perf_counter() - t0) * 36 / m
    fastest = min(t_base, key=t_base.get)

    rows = [
        ("JAX compile (first call - warm)", t_first - t_warm, ""),
        ("JAX warm grid, 36 x 3 s", t_warm, "target <= 1 s"),
        ("scipy baseline LSODA" + (" (scaled)" if m < 36 else ""), t_base["LSODA"], ""),
        ("scipy baseline Radau" + (" (scaled)" if m < 36 else ""), t_base["Radau"], ""),
        (f"speed-up vs {fastest}", t_base[fastest] / t_warm, "target >= 50x"),
        ("grid loss, forward (run_trace)", t_loss, ""),
        ("grid loss, gradient", t_grad, f"{t_grad / t_loss:.2f}x forward (target <= 4x)"),
        ("gradient compile", t_grad_first - t_grad, ""),
        ("settled grid (36 steady ratios), warm", t_settled, ""),
        ("settled grid, first call", t_settled_first, ""),
        ("settled-ratio loss, forward", t_sloss, ""),
        ("settled-ratio loss, gradient", t_sgrad, f"{t_sgrad / t_sloss:.2f}x forward"),
    ]
    print(f"{'quantity':42s}{'value':>12s}  note")
    for name, v, note in rows:
        unit = "x" if name.startswith("speed-up") else "s"
        print(f"{name:42s}{v:>11.3f}{unit}  {note}")
    print("settled speed ratios (rpm x 0, 2.5, 5, 7 N m):")
    print(np.round(np.asarray(steady).reshape(9, 4), 4))


if __name__ == "__main__":
    main()
