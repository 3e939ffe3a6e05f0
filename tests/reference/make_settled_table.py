"""Settled speed ratios of the seed grid from long runs of the event-driven reference.

    PYTHONPATH=tests python tests/reference/make_settled_table.py [--units 1,2,3,4] [--jobs 2]

Writes ``tests/reference/settled_seed_grid.csv``: for each number of units and each
seed-grid point (200-600 rpm in 50 rpm steps x 0, 2.5, 5, 7 N m) the mean speed ratio
of the last 10 whole crank revolutions of a run from rest with the ideal-clutch
reference (:mod:`reference.hard_switching`, no code shared with ``bcvt_jax``), and
how far it still drifts there (the range of those 10 revolutions' ratios). Unloaded
points settle slowly (Floquet multipliers 0.95-0.98 at high speed), so they run
80 s; loaded ones settle within a few seconds and run 20 s. ``window_speed_ratio``
is the transient: the ratio of the last whole revolution within the first 3 s.
The tests compare the package's settled orbits and transients with this table
(tests/test_reference_grid.py); rerun the script when the reference or the seed
parameters change (delete the table first: rows already in it are kept; about 13
minutes on one core per number of units). Three units are in the table unloaded over
the whole grid and loaded up to 350 rpm: at 400 rpm / 2.5 N m the reference's mode
selection chatters at every tolerance tried (``--units 3 --torque 0`` made the rest).
"""

import argparse
import csv
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parents[1]))
from reference.hard_switching import simulate_hard  # noqa: E402

OUT = Path(__file__).with_name("settled_seed_grid.csv")
RPM = np.arange(200.0, 601.0, 50.0)
TORQUE = (0.0, 2.5, 5.0, 7.0)
LAST = 10  # revolutions averaged
WINDOW = 3.0  # s: the transient column is the last whole revolution before this


def seed_params() -> dict:
    """The seed rig's values from data/seed.toml (read as plain TOML, not via bcvt_jax)."""
    import tomllib

    root = Path(__file__).parents[2]
    with open(root / "data/seed.toml", "rb") as f:
        return {k: float(v) for k, v in tomllib.load(f)["params"].items()
                if isinstance(v, (int, float))}


#: Tolerances tried in turn: the reference's mode selection can chatter at a
#: near-simultaneous switch of several units at one tolerance and not at another.
TOLERANCES = ((1e-8, 1e-10), (1e-9, 1e-11), (1e-7, 1e-9))
#: Columns read back as numbers when the table is extended.
NUMERIC = ("rpm", "brake_torque", "t_end", "rtol", "seconds")


def one(job):
    units, rpm, torque = job
    t_end = 80.0 if torque == 0.0 else 20.0
    t0 = time.perf_counter()
    for rtol, atol in TOLERANCES:
        try:
            r = simulate_hard(seed_params(), rpm, torque, t_end, n_units=units, rtol=rtol,
                              atol=atol)
            break
        except RuntimeError as e:
            print(f"{units} units, {rpm:g} rpm, {torque:g} N m, rtol {rtol:g}: {e}", flush=True)
    else:
        raise RuntimeError(f"{units} units, {rpm:g} rpm, {torque:g} N m: no tolerance worked")
    cycles = r.cycle_speed_ratios()
    late = cycles[-LAST:]
    window = cycles[int(np.floor(WINDOW / r.period + 1e-9)) - 1]
    return dict(n_units=units, rpm=rpm, brake_torque=torque, t_end=t_end,
                speed_ratio=f"{late.mean():.9g}", drift=f"{np.ptp(late):.3g}",
                window_speed_ratio=f"{window:.9g}", rtol=rtol,
                seconds=round(time.perf_counter() - t0, 1))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--units", default="1,2,3,4")
    ap.add_argument("--torque", default=",".join(str(t) for t in TORQUE),
                    help="brake torques [N m] (default: the seed grid's)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    torques = [float(t) for t in args.torque.split(",")]
    jobs = [(int(u), float(r), t) for u in args.units.split(",") for r in RPM for t in torques]
    # rows of the table already written are kept; rows done so far, one JSON line
    # each: an interrupted run resumes where it stopped
    partial = args.out.with_suffix(".partial")
    done = {}
    if args.out.exists():
        with open(args.out, newline="") as f:
            for row in csv.DictReader(line for line in f if not line.startswith("#")):
                row = {k: (int(v) if k == "n_units" else float(v) if k in NUMERIC else v)
                       for k, v in row.items()}
                done[row["n_units"], row["rpm"], row["brake_torque"]] = row
    if partial.exists():
        for line in partial.read_text().splitlines():
            row = json.loads(line)
            done[row["n_units"], row["rpm"], row["brake_torque"]] = row
    todo = [j for j in jobs if j not in done]
    print(f"{len(jobs) - len(todo)} of {len(jobs)} points from {args.out} and {partial}",
          flush=True)
    with ProcessPoolExecutor(args.jobs) as pool, open(partial, "a") as log:
        for k, row in enumerate(pool.map(one, todo), 1):
            done[row["n_units"], row["rpm"], row["brake_torque"]] = row
            log.write(json.dumps(row) + "\n")
            log.flush()
            print(f"[{k}/{len(todo)}] {row}", flush=True)
    rows = [done[j] for j in sorted(done)]
    tmp = args.out.with_suffix(".tmp")
    with open(tmp, "w", newline="") as f:
        f.write("# SETTLED SPEED RATIOS OF THE EVENT-DRIVEN REFERENCE (tests/reference/"
                "hard_switching.py), seed parameters (data/seed.toml);\n"
                "# made by tests/reference/make_settled_table.py: mean of the last 10 "
                "revolutions of a run from rest to t_end [s], drift = their range; "
                "window_speed_ratio: the last whole revolution within 3 s; rtol: the "
                "tolerance used\n")
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    tmp.replace(args.out)
    partial.unlink()
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
