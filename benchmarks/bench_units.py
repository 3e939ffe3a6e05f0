"""Benchmark over the number of sprag units (not a test): the settled seed grid
(36 steady speed ratios, 200-600 rpm x 0, 2.5, 5, 7 N m) with 1, 2, 4 and 8
units, the step's linear algebra as the package does it ("package": block
elimination over the units from three units on, the dense path below) against
the dense LU (unrolled up to 6 states, LAPACK beyond) in the same run.

Each case runs in a fresh process without the program cache, so its first
call traces and compiles: reported are the time of that trace, lowering and XLA
compile by JAX's own timers ("compile"; the first call less the warm time also
holds the first run, slower than a warm one and longer with more units), the
warm time (median of five calls), the peak memory of the
process, the mean accepted steps per revolution on the orbit, and the largest
difference of the ratios from the dense solve's.

Run: ``PYTHONPATH=. python benchmarks/bench_units.py [--units 1,2,4,8] [--dense-units 1,4]``
from the checkout to measure (the cases run ``python -c``, which puts the working
directory first on ``sys.path``: to compare two checkouts, run each from its own).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

import numpy as np

CHILD = r"""
import json, resource, sys, time
import numpy as np
import jax
import bcvt_jax as bcvt
from bcvt_jax._solve import solve as solve_mod
from bcvt_jax._solve.rodas import Rodas4

units, linear, points = int(sys.argv[1]), sys.argv[2], int(sys.argv[3])
if linear == "dense":
    solve_mod.solver = lambda *args: Rodas4()
rpm, torque = (a.ravel() for a in np.meshgrid(np.arange(200.0, 601.0, 50.0),
                                               [0.0, 2.5, 5.0, 7.0], indexing="ij"))
pick = np.linspace(0, rpm.size - 1, points).round().astype(int)
p = bcvt.Params(n_units=units)
run = lambda: np.asarray(bcvt.steady_speed_ratio(p, rpm[pick], torque[pick], throw=False))
events = {}
jax.monitoring.register_event_duration_secs_listener(
    lambda name, secs, **kw: events.setdefault(name, []).append(secs))
t = time.perf_counter(); ratios = run(); first = time.perf_counter() - t
# the first call's compile: its trace (nested traces lie inside the outermost, the
# longest), lowering and XLA's compile, from JAX's own timers
ev = lambda key: events.get("/jax/core/compile/" + key, [0.0])  # noqa: E731
trace = max(ev("jaxpr_trace_duration")) + sum(ev("jaxpr_to_mlir_module_duration"))
xla = sum(ev("backend_compile_duration"))
warm = []
for _ in range(5):
    t = time.perf_counter(); run(); warm.append(time.perf_counter() - t)
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

# accepted steps over one revolution on the orbit, at four points of the grid
from bcvt_jax._solve.integrate import Config, _diffeqsolve
from bcvt_jax._solve.orbit import settle
o = solve_mod.Options()

def steps(r, b):
    pp, d = solve_mod.operating_point(p, r, b)
    _, y0, _, _ = settle(pp, d, o)
    cfg = Config(solve_mod._TERM, solve_mod.solver(pp), o.rtol, o.atol, o.max_steps,
                 o.reverse_steps)
    T = solve_mod.period(d)
    sol, _ = _diffeqsolve(cfg, (pp, d), y0, T, (T[None],), 1e-5 * T)
    return sol.stats["num_accepted_steps"]

n = jax.jit(jax.vmap(steps))(np.array([200.0, 350.0, 450.0, 600.0]), np.array([0.0, 2.5, 5.0, 7.0]))
print(json.dumps(dict(first=first, warm=float(np.median(warm)), trace=trace, xla=xla,
                      ratios=[None if np.isnan(r) else float(r) for r in ratios],
                      peak_mb=peak, steps=float(np.mean(n)))))
"""


def case(units: int, linear: str, points: int) -> dict:
    env = dict(os.environ, BCVT_NO_CACHE="1", BCVT_QUIET="1")
    out = subprocess.run([sys.executable, "-c", CHILD, str(units), linear, str(points)],
                         env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--units", default="1,2,4,8")
    ap.add_argument("--points", type=int, default=36)
    ap.add_argument("--dense-units", default="1,4",
                    help="unit counts also run with the dense solve (slow beyond 4)")
    args = ap.parse_args()
    units = [int(u) for u in args.units.split(",")]
    rows = []
    for u in units:
        dense = u in [int(d) for d in args.dense_units.split(",") if d]
        for linear in ("package", *(("dense",) if dense else ())):
            r = case(u, linear, args.points)
            rows.append((u, linear, r))
            print(f"{u} units, {linear:7s}: first call {r['first']:6.1f} s (trace "
                  f"{r['trace']:.1f} s, XLA {r['xla']:.1f} s), warm {r['warm']:6.2f} s, peak "
                  f"{r['peak_mb']:6.0f} MB, {r['steps']:.0f} steps a revolution", flush=True)
    base = {lin: next(r for u, lv, r in rows if u == units[0] and lv == lin)
            for lin in {lv for _, lv, _ in rows}}
    print(f"\n{'units':>5} {'solve':>6} {'compile s':>10} {'first-warm':>10} {'warm s':>8} "
          f"{'x 1 unit':>9} {'compile x':>10} {'peak MB':>8} {'steps/rev':>9} "
          f"{'max rel. diff vs dense':>23} {'no orbit':>8}")
    for u, lin, r in rows:
        b = base[lin]
        dense = next((d for uu, lv, d in rows if uu == u and lv == "dense"), None)
        nan = lambda v: np.array([np.nan if x is None else x for x in v])  # noqa: E731
        rel = (None if dense is None else
               np.abs(nan(r["ratios"]) - nan(dense["ratios"])) / np.abs(nan(dense["ratios"])))
        diff = "-" if rel is None else f"{np.nanmax(rel):.1e}"
        failed = sum(x is None for x in r["ratios"])
        comp, comp_b = r["trace"] + r["xla"], b["trace"] + b["xla"]
        print(f"{u:5d} {lin:>6} {comp:10.1f} {r['first'] - r['warm']:10.1f} {r['warm']:8.2f} "
              f"{r['warm'] / b['warm']:9.2f} "
              f"{comp / comp_b:10.2f} {r['peak_mb']:8.0f} {r['steps']:9.0f} {diff:>23} "
              f"{failed:8d}")


if __name__ == "__main__":
    main()
