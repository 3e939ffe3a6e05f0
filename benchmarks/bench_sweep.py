"""Benchmark of design sweeps: throughput over 1, 2, 4 devices, and the compile cache.

1. Throughput: a sweep of ``--designs`` designs (a grid of r2 x k_spring) x 4
   operating points on 1, 2 and 4 devices. On a CPU the devices are host
   devices (``--xla_force_host_platform_device_count``), each run in its own
   process since the count is fixed when JAX starts. Each run times a first
   sweep (compile + run), then ``--repeat`` more with the same shapes (run
   only); throughput is operating points per second of the fastest repeat,
   and the speed-up is against 1 device measured in the same invocation. On a machine with
   accelerators pass ``--platform gpu`` (devices 1, 2, 4 of those visible).
2. Cache: the wall time of two identical ``bcvt`` calls in fresh processes
   sharing an empty persistent compilation cache; the second one loads the
   compiled solver instead of compiling it. ``bcvt simulate`` when the CLI has
   it, else ``bcvt sweep --model dynamic`` on one design.

The default model is the pseudo-static one with four sprag units (the full rig:
the quasi-static ratchet stepped over three crank turns per point), so the
run takes a minute on two cores; ``--model dynamic`` sweeps the steady state
of the full dynamic model (about a second per point per CPU core).

    python benchmarks/bench_sweep.py [--model pseudostatic] [--designs 1000] [--units 4]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
POINTS = ([300.0, 300.0, 450.0, 450.0], [0.0, 2.5, 2.5, 5.0])  # rpm, brake torque [N m]


def _grid_axes(n_designs: int):
    import numpy as np

    n_r2 = max(1, int(round(np.sqrt(n_designs / 2))))
    n_k = -(-n_designs // n_r2)
    return {"r2": np.linspace(0.025, 0.045, n_r2), "k_spring": np.linspace(15.0, 40.0, n_k)}


def worker(args) -> None:
    """One device count: time two sweeps of the same shapes; print JSON."""
    import jax
    import numpy as np

    import bcvt_jax as bj

    devices = jax.devices()[: args.worker]
    assert len(devices) == args.worker, f"only {len(jax.devices())} devices visible"
    grid = bj.grid_designs(_grid_axes(args.designs), bj.Params(n_units=args.units))
    rpm, torque = (np.asarray(x) for x in POINTS)
    times, results = [], []
    for _ in range(1 + args.repeat):
        t0 = time.perf_counter()
        res = bj.sweep(grid, rpm, torque, model=args.model, devices=devices)
        times.append(time.perf_counter() - t0)
        results.append(res.speed_ratio)
    for r in results[1:]:
        np.testing.assert_array_equal(r, results[0])
    print(json.dumps({"devices": len(devices), "points": int(results[0].size),
                      "designs": grid.size, "first_s": times[0], "second_s": min(times[1:]),
                      "failed": int(np.sum(~np.isfinite(results[0]))),
                      "speed_ratio": results[0].tolist()}))


def _run_worker(n: int, args) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "BCVT_NO_CACHE": "1"}
    if args.platform == "cpu":
        env["JAX_PLATFORMS"] = "cpu"
        env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={n}"
    cmd = [sys.executable, __file__, "--worker", str(n), "--model", args.model,
           "--designs", str(args.designs), "--units", str(args.units),
           "--repeat", str(args.repeat)]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        sys.exit(f"worker with {n} devices failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def throughput(args) -> None:
    print(f"sweep throughput, {args.model} model, n_units = {args.units}, platform "
          f"{args.platform}, 4 operating points per design")
    print(f"{'devices':>8} {'designs':>8} {'points':>7} {'first [s]':>10} {'repeat [s]':>11} "
          f"{'points/s':>10} {'speed-up':>9}")
    import numpy as np

    base = first = None
    worst = 0.0
    for n in args.devices:
        r = _run_worker(n, args)
        rate = r["points"] / r["second_s"]
        base = base or rate
        ratio = np.array(r["speed_ratio"], dtype=float)
        first = ratio if first is None else first
        worst = max(worst, float(np.nanmax(np.abs(ratio / first - 1))))
        print(f"{n:>8} {r['designs']:>8} {r['points']:>7} {r['first_s']:>10.2f} "
              f"{r['second_s']:>11.3f} {rate:>10.1f} {rate / base:>8.2f}x"
              + (f"  ({r['failed']} failed)" if r["failed"] else ""))
    print(f"largest relative difference from the first device count: {worst:.1e}")


def cache(args) -> None:
    from bcvt_jax._cli import SUBCOMMANDS

    with tempfile.TemporaryDirectory() as tmp:
        out = str(Path(tmp) / "table.csv")
        if "simulate" in SUBCOMMANDS:
            cli = ["simulate", "--rpm", "300", "--torque", "2.5", "--out", out]
        else:
            cli = ["sweep", "--model", "dynamic", "--grid", "k_spring=24.07", "--rpm", "300",
                   "--torque", "2.5", "--no-progress", "--out", out]
        env = {**os.environ, "PYTHONPATH": str(ROOT), "BCVT_CACHE_DIR": str(Path(tmp) / "xla"),
               "BCVT_NO_CACHE": "0", "JAX_PLATFORMS": args.platform}
        env.pop("XLA_FLAGS", None)
        walls = []
        for _ in range(2):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "bcvt_jax", *cli], env=env, check=True,
                           capture_output=True)
            walls.append(time.perf_counter() - t0)
        entries = len(list((Path(tmp) / "xla").iterdir()))
    print(f"\npersistent compilation cache: `bcvt {' '.join(cli[:-2])}`")
    print(f"  first call {walls[0]:.1f} s (compiles, {entries} cache entries written), "
          f"second call {walls[1]:.1f} s (cache): {walls[0] / walls[1]:.1f}x faster")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", choices=("dynamic", "pseudostatic"), default="pseudostatic")
    ap.add_argument("--designs", type=int, default=1000)
    ap.add_argument("--units", type=int, default=4)
    ap.add_argument("--devices", type=lambda s: [int(x) for x in s.split(",")],
                    default=[1, 2, 4])
    ap.add_argument("--platform", default="cpu")
    ap.add_argument("--repeat", type=int, default=3, help="timed sweeps after the first")
    ap.add_argument("--no-cache-check", action="store_true")
    ap.add_argument("--cache-only", action="store_true", help="only the cache check")
    ap.add_argument("--worker", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker is not None:
        worker(args)
        return
    if not args.cache_only:
        throughput(args)
    if not args.no_cache_check:
        cache(args)


if __name__ == "__main__":
    main()
