"""``bcvt compare LOG... --params P.toml --out table.csv``: the model beside a campaign."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from . import _common

COLUMNS = [
    ("log", "the log's file name"),
    ("rpm", "crank speed read from the log [rev/min]"),
    ("brake_torque", "brake torque read from the log (0 below 0.25 N m: unloaded) [N m]"),
    ("measured_speed_ratio", "speed ratio of the log [-]"),
    ("model_speed_ratio", "settled speed ratio of the model there [-]"),
    ("difference", "model - measured speed ratio [-]"),
    ("relative_difference", "model / measured - 1 [-]"),
    ("rms_theta4", "RMS of model - measured housing angle over the mean cycle [deg]"),
    ("rms_theta_out", "RMS of model - measured output advance over the mean cycle [deg]"),
    ("ratio_per_torque", "the model's d(speed ratio)/d(brake torque) there [1/(N m)]"),
    ("torque_offset", "brake-torque change that would make the model meet the log [N m]"),
]
#: Table columns that may name the log a row of --run-sheet is for.
NAME_COLUMNS = ("log", "processed", "raw")


def add_parser(sub) -> None:
    p = sub.add_parser(
        "compare",
        help="the model beside rig logs: which it meets, which it misses",
        description="Simulate the model at every log's operating point (read from the log) "
        "on its settled cycle and set it beside the log's mean cycle. Columns: "
        + ", ".join(f"{c} = {d}" for c, d in COLUMNS) + ". The figure draws measured "
        "and model speed ratio against rpm per brake torque (the seed's fig. 82), their "
        "parity, and the traces of the worst-met logs. Raw logs need the rig's [rig] "
        "table in --params.",
    )
    p.add_argument("logs", nargs="+", metavar="LOG", help="rig logs, raw or processed")
    _common.add_params_option(p)
    p.add_argument("--tolerance", type=float, default=0.01, metavar="FRACTION",
                   help="speed-ratio difference counted as met (default 0.01: 1 %%)")
    p.add_argument("--torque-uncertainty", type=float, default=0.05, metavar="NM",
                   help="how far the brake torque read from a log may be off [N m] (default "
                        "0.05): a miss that a torque change this small explains is named")
    p.add_argument("--run-sheet", metavar="TABLE.csv",
                   help="operating points from the rig's run sheet instead of those read "
                        "from the logs: a CSV with columns rpm, brake_torque and the log's "
                        "file name in a column log, processed or raw (as data/logs/"
                        "campaign.csv); logs it does not list keep what they read")
    _common.add_output_options(p, "comparison")
    p.set_defaults(run=run, inputs=("params", "run_sheet", "logs"))


def run(args) -> None:
    from .. import compare, load_rig, read_log

    _common.require(0 < args.tolerance < 1, "--tolerance must be a fraction between 0 and 1")
    _common.require(args.torque_uncertainty >= 0, "--torque-uncertainty must not be negative")
    params, rig = load_rig(args.params)  # rig None: the defaults, warned of per raw log
    params = _common.apply_sets(params, args)
    points = _points(args.run_sheet) if args.run_sheet else {}
    logs = [read_log(path, rig=rig, params=params, **points.get(Path(path).name, {}))
            for path in args.logs]
    print(f"compare: the model with {args.params or 'the seed parameters'} on "
          f"{len(logs)} log{'s' * (len(logs) != 1)}", flush=True)
    cmp = compare(logs, params)
    rel = cmp.relative_difference
    if args.out:
        _write(args.out, cmp)
        print(f"wrote {args.out}")
    print(f"{'log':<28}{'rpm':>8}{'torque':>8}{'measured':>10}{'model':>10}{'diff %':>8}"
          f"{'rms th4':>9}{'rms out':>9}")
    for i, name in enumerate(cmp.names):
        print(f"{name[:27]:<28}{cmp.rpm[i]:8.1f}{cmp.brake_torque[i]:8.2f}"
              f"{cmp.measured_speed_ratio[i]:10.4f}{cmp.model_speed_ratio[i]:10.4f}"
              f"{100 * rel[i]:+8.2f}{cmp.rms_theta4[i]:9.2f}{cmp.rms_theta_out[i]:9.2f}")
    met = np.abs(rel) <= args.tolerance
    worst = int(np.nanargmax(np.abs(rel))) if np.isfinite(rel).any() else None
    summary = (f"{int(met.sum())} of {len(rel)} logs within {100 * args.tolerance:g} % in "
               "speed ratio")
    if worst is not None:
        summary += f"; worst {cmp.names[worst]} ({100 * rel[worst]:+.2f} %)"
    print(summary)
    for i in np.flatnonzero(np.isfinite(rel) & ~met):
        off, slope = cmp.torque_offset[i], cmp.ratio_per_torque[i]
        if cmp.brake_torque[i] == 0:  # brake released: an offset is drag on the output
            print(f"note: {cmp.names[i]} (unloaded): {off:+.3f} N m more drag on the output "
                  "would explain it (bearing drag: fit bearing_tau0 with bcvt fit)")
        elif abs(off) <= args.torque_uncertainty:
            print(f"note: {cmp.names[i]}: a brake torque {off:+.3f} N m from the reading "
                  f"would explain it (the ratio changes {slope:+.3g} per N m there)")
    fig_path = _common.figure_path(args)
    if fig_path:
        from .. import compare_figure

        _common.save_figure(compare_figure(cmp, tolerance=args.tolerance), fig_path)
        print(f"wrote {fig_path}")


def _points(path) -> dict[str, dict[str, float]]:
    """``{log file name: {"rpm": ..., "brake_torque": ...}}`` from a run-sheet table."""
    from .. import BcvtError

    try:
        rows = list(csv.DictReader(io.StringIO(Path(path).read_text(encoding="utf-8"))))
    except FileNotFoundError:
        raise BcvtError(f"--run-sheet table {path!r} not found") from None
    except UnicodeDecodeError:
        raise BcvtError(f"--run-sheet table {path!r} is not UTF-8 text") from None
    header = list(rows[0]) if rows else []
    names = [c for c in NAME_COLUMNS if c in header]
    if not rows or "rpm" not in header or "brake_torque" not in header or not names:
        raise BcvtError(f"--run-sheet {path!r}: needs a header with rpm, brake_torque and one "
                        f"of {', '.join(NAME_COLUMNS)}, and rows under it")
    out = {}
    for k, row in enumerate(rows, start=2):
        try:
            point = {"rpm": float(row["rpm"]), "brake_torque": float(row["brake_torque"])}
        except (TypeError, ValueError):
            raise BcvtError(f"--run-sheet {path!r}: row {k}: rpm and brake_torque must be "
                            "numbers") from None
        if not (np.isfinite(point["rpm"]) and point["rpm"] > 0 and point["brake_torque"] >= 0):
            raise BcvtError(f"--run-sheet {path!r}: row {k}: rpm must be > 0 and brake_torque "
                            ">= 0")
        for c in names:
            if row.get(c):
                out[Path(row[c]).name] = point
    return out


def _write(path, cmp) -> None:
    from .._io import atomic_write

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([c for c, _ in COLUMNS])
    values = [cmp.rpm, cmp.brake_torque, cmp.measured_speed_ratio, cmp.model_speed_ratio,
              cmp.difference, cmp.relative_difference, cmp.rms_theta4, cmp.rms_theta_out,
              cmp.ratio_per_torque, cmp.torque_offset]
    for i, name in enumerate(cmp.names):
        w.writerow([name] + [f"{float(v[i]):.10g}" for v in values])
    atomic_write(path, buf.getvalue())
