"""What a user waits for: whole-process wall time of the first commands, with the
program cache cold (a fresh temporary directory) and warm (the same directory,
second run), beside ``python -c "import jax"`` (the floor) in the same run;
then, in one live session, what a new grid size costs beyond its compute.

    PYTHONPATH=. python benchmarks/bench_latency.py [--skip fit,design]

Each row runs a fresh process. "cold" traces, exports and compiles every
program it needs; "warm" loads them (bcvt_jax._programs). The in-process warm
compute of the same work is timed in a third process after both, so the rest
(import, loading, writing, plotting) is the difference.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# the 12 logs of optimize/fit_campaign.py
LOGS = [str(ROOT / f"data/logs/processed/cycles_{r}rpm_{t}Nm.csv")
        for r in (200, 300, 400, 500) for t in ("0", "2.5", "5")]

API = ("import bcvt_jax as bcvt; p = bcvt.load_params('data/seed.toml'); "
       "print(bcvt.steady_speed_ratio(p, 450.0, 2.5))")

JOBS = {
    "README first command (36 points, figure)": (
        ["bcvt", "simulate", "--params", "data/seed.toml", "--rpm", "200:600:50", "--torque",
         "0,2.5,5,7", "--out", "{tmp}/seed_grid.csv", "--plot"],
        "bcvt.simulate(p, *np.meshgrid(np.arange(200, 601, 50.0), [0, 2.5, 5, 7]), "
        "duration=3.0, n_samples=2)"),
    "bcvt simulate --rpm 300 --torque 2.5": (
        ["bcvt", "simulate", "--rpm", "300", "--torque", "2.5", "--out", "{tmp}/one.csv"],
        "bcvt.simulate(p, 300.0, 2.5, duration=3.0, n_samples=2)"),
    "first steady_speed_ratio, fresh python": (
        [sys.executable, "-c", API], "bcvt.steady_speed_ratio(p, 450.0, 2.5)"),
    "bcvt fit, 12 shipped logs": (
        ["bcvt", "fit", *LOGS, "--out", "{tmp}/fitted.toml", "--no-figure"], None),
    "bcvt design, 12-point target, 5 free": (
        ["bcvt", "design", "--target", "{tmp}/target.csv", "--out", "{tmp}/design.toml",
         "--no-figure"], None),
}

NEW_GRID = """
import time, numpy as np, bcvt_jax as bcvt
p = bcvt.load_params('data/seed.toml')
run = lambda rpm: bcvt.steady_speed_ratio(p, rpm, 2.5)
run(np.arange(200.0, 601.0, 50.0))        # a 9-point grid: programs loaded or built
t = time.perf_counter(); run(np.linspace(250.0, 550.0, 13)); first = time.perf_counter() - t
t = time.perf_counter(); run(np.linspace(250.0, 550.0, 13)); again = time.perf_counter() - t
print(first, again)
"""

COMPUTE = """
import time, numpy as np, bcvt_jax as bcvt
p = bcvt.load_params('data/seed.toml')
f = lambda: {expr}
f(); t = time.perf_counter(); f(); print(time.perf_counter() - t)
"""


def _design_target(path: Path) -> None:
    """12 points of the shipped (synthetic) campaign as a design target."""
    rows = (ROOT / "data/logs/campaign.csv").read_text().splitlines()[1:]
    keep = [r.split(",")[:3] for r in rows
            if r.split(",")[0] in ("300", "400", "450", "500") and r.split(",")[1] in
            ("0", "2.5", "5")]
    path.write_text("rpm,brake_torque,speed_ratio\n" + "".join(",".join(r) + "\n" for r in keep))


def _run(cmd, env, tmp) -> float:
    cmd = [c.replace("{tmp}", tmp) for c in cmd]
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        print(f"  failed ({r.returncode}): {' '.join(cmd)}\n{r.stderr[-800:]}", file=sys.stderr)
        return float("nan")
    return wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skip", default="", help="comma-separated words: skip rows naming them")
    args = ap.parse_args()
    skip = [w for w in args.skip.split(",") if w]
    with tempfile.TemporaryDirectory() as cache, tempfile.TemporaryDirectory() as tmp:
        _design_target(Path(tmp) / "target.csv")
        env = {**os.environ, "BCVT_CACHE_DIR": cache, "BCVT_NO_CACHE": "0", "BCVT_QUIET": "1",
               "PYTHONPATH": str(ROOT)}
        floor = _run([sys.executable, "-c", "import jax"], env, tmp)
        imp = _run([sys.executable, "-c", "import bcvt_jax"], env, tmp)
        print(f"{'work':42} {'cold [s]':>9} {'warm [s]':>9} {'compute [s]':>12}")
        for name, wall in (("python -c 'import jax' (floor)", floor),
                           ("python -c 'import bcvt_jax'", imp)):
            print(f"{name:42} {wall:9.1f} {wall:9.1f}")
        for name, (cmd, expr) in JOBS.items():
            if any(w in name for w in skip):
                continue
            cold = _run(cmd, env, tmp)
            warm = _run(cmd, env, tmp)
            compute = float("nan")
            if expr:
                code = COMPUTE.format(expr=expr)
                r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env,
                                   capture_output=True, text=True)
                compute = float(r.stdout.split()[-1]) if r.returncode == 0 else float("nan")
            print(f"{name:42} {cold:9.1f} {warm:9.1f} {compute:12.2f}", flush=True)
        r = subprocess.run([sys.executable, "-c", NEW_GRID], cwd=ROOT, env=env,
                           capture_output=True, text=True)
        first, again = (float(x) for x in r.stdout.split()) if r.returncode == 0 else (
            float("nan"),) * 2
        print(f"new grid size (13 points after 9) in a live session: {first:.2f} s, "
              f"{first - again:+.2f} s beyond its compute ({again:.2f} s)")


if __name__ == "__main__":
    main()
