"""``bcvt simulate``: steady-state speed ratio (and more) over a grid of operating points."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from .. import BcvtError, validate
from .._errors import failed, messages
from ._common import (
    MAX_POINTS,
    add_params_option,
    number_list,
    params_from_args,
    plot_path,
    print_table,
    save_figure,
    write_csv,
)

COLUMNS = [
    ("rpm", "crank speed [rev/min]"),
    ("brake_torque", "brake sliding torque [N m]"),
    ("speed_ratio", "output/crank rotation over a settled cycle [-]"),
    ("window_speed_ratio", "the same over the last crank cycle of the run from rest [-]"),
    ("settled", "1 if a stable periodic orbit was found [-]"),
    ("period", "its period in crank revolutions: 1, 2 (past a period doubling), 0 if none "
               "was found [-]"),
    ("multiplier", "largest Floquet multiplier modulus [-]"),
    ("engage_angle", "crank angle where unit 1's clutch engages [deg]"),
    ("release_angle", "crank angle where it releases [deg]"),
    ("engaged_fraction", "fraction of a cycle unit 1 is engaged [-]"),
    ("n_engagements", "engagements per cycle of unit 1 [-]"),
    ("output_torque", "mean brake torque as it acts [N m]"),
    ("link_force_max", "peak coupler force, unit 1 [N]"),
    ("input_torque_mean", "mean crank torque [N m]"),
    ("input_torque_max", "peak crank torque [N m]"),
    ("input_power", "mean power into the crank [W]"),
    ("output_power", "mean power into the brake [W]"),
    ("efficiency", "output_power / input_power [-]"),
    ("bearing_load_o2", "peak crank-bearing load [N]"),
    ("bearing_load_o4", "peak output-axis bearing load [N]"),
    ("casing_force", "peak casing force [N]"),
    ("base_margin", "least distance of a housing to the base's travel stops [rad] (negative: "
                    "past a stop)"),
    ("base_torque_max", "peak torque of the base on a housing [N m] (0: no base)"),
    ("base_contact_fraction", "fraction of the cycle a housing is past a stop [-]"),
    ("solved", "1 if the point was solved; 0 if the solver failed there (its other "
               "columns nan) [-]"),
]
#: Columns of the motor drive (--motor), before ``solved``.
MOTOR_COLUMNS = [
    ("duty", "PWM duty [-] (found where the motor holds --rpm)"),
    ("crank_rpm", "mean crank speed [rev/min] (found where it runs at --duty)"),
    ("crank_speed_ripple", "half the crank speed's range over a cycle / its mean [-]"),
    ("motor_current_mean", "mean armature current [A]"),
    ("motor_current_max", "peak armature current [A]"),
    ("electrical_power", "mean power drawn by the motor [W]"),
    ("motor_efficiency", "motor shaft power / electrical_power [-]"),
    ("overall_efficiency", "output_power / electrical_power [-]"),
]
#: Each column's index in the table.
COL = {c: k for k, (c, _) in enumerate(COLUMNS)}


def _point(text: str):
    try:
        rpm, torque = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not RPM,TORQUE like 450,0") from None
    return rpm, torque


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="dynamic simulation: steady speed ratio over rpm x brake torque",
        description=(
            "Simulate the dynamic model (sprag units on beam springs, smoothed one-way "
            "clutches, Coulomb brake, bearing drag) at every rpm x brake torque. "
            "speed_ratio is the settled periodic response (found by Newton shooting); "
            "the run from rest over --duration gives window_speed_ratio. "
            "Columns: " + ", ".join(f"{c} = {d}" for c, d in COLUMNS) + "; with --motor "
            "also " + ", ".join(f"{c} = {d}" for c, d in MOTOR_COLUMNS) + "."
        ),
    )
    p.add_argument("--rpm", type=number_list,
                   help="crank speeds [rev/min]: list 200,300 or range 200:600:50 (needed "
                        "but with --duty)")
    p.add_argument("--torque", type=number_list, default=np.array([0.0]),
                   help="brake sliding torques [N m], list or range (default 0)")
    p.add_argument("--units", type=int, default=None,
                   help="number of sprag units at 360/N deg crank phase (default: params file)")
    p.add_argument("--duration", type=float, default=3.0,
                   help="length of the run from rest [s] (default 3, as on the rig)")
    p.add_argument("--motor", action="store_true",
                   help="drive the crank by the rig's DC motor (motor_* and crank_inertia "
                        "parameters) at a constant PWM duty: the duty that turns the crank at "
                        "--rpm on average is found, or give --duty")
    p.add_argument("--duty", type=float, metavar="D",
                   help="with --motor: run at this PWM duty (0 < D <= 1) instead of a speed; "
                        "the rpm column is then the crank speed found")
    add_params_option(p)
    p.add_argument("--out", metavar="FILE.csv", help="write the table here")
    p.add_argument("--plot", metavar="FILE.png", nargs="?", const="",
                   help="plot speed ratio vs input speed per brake torque "
                        "(default file: --out with .png)")
    p.add_argument("--plot-window", action="store_true",
                   help="with --plot, also draw window_speed_ratio (the run from rest over "
                        "--duration) dashed beside the settled ratio")
    p.add_argument("--trace", metavar="RPM,TORQUE", type=_point,
                   help="also write time traces of this point over 3 steady cycles: "
                        "a processed-log CSV (t,theta2,theta4,theta_out,link_force,"
                        "output_torque) and a figure, next to --out as *_trace.*")
    p.set_defaults(run=run, inputs=("params",))


def _params(args):
    p = params_from_args(args)
    if args.units is not None:
        p = validate(p.replace(n_units=args.units))
    return p


def run(args: argparse.Namespace) -> int | None:
    from .. import simulate

    p = _params(args)
    motor = _motor_options(args, p)
    rpm, torque = np.asarray(args.rpm, float), np.asarray(args.torque, float)
    if rpm.size == 0 or torque.size == 0:
        raise BcvtError("--rpm and --torque need at least one value each")
    if np.any(rpm <= 0):
        raise BcvtError(f"--rpm values must be positive, got {rpm.min():g}")
    if np.any(torque < 0):
        raise BcvtError(f"--torque values must not be negative, got {torque.min():g}")
    if not 0 < args.duration <= 600:
        raise BcvtError(f"--duration must be positive and at most 600 s, got {args.duration:g} s")
    if rpm.size * torque.size > MAX_POINTS:
        raise BcvtError(f"--rpm x --torque is {rpm.size * torque.size} points; at most "
                        f"{MAX_POINTS} in one run (split the grid)")
    grid_rpm, grid_torque = (a.reshape(-1) for a in np.meshgrid(rpm, torque))
    # a point that fails keeps its row (nan, solved 0) and does not take the grid down
    s = simulate(p, grid_rpm, grid_torque, duration=args.duration, n_samples=2, throw=False,
                 **motor)
    bad = np.asarray(failed(s.result)).reshape(-1)
    columns = COLUMNS[:-1] + (MOTOR_COLUMNS if motor else [])
    rows = np.array([[float(np.asarray(getattr(s, c))[i].reshape(-1)[0]) for c, _ in columns]
                     for i in range(grid_rpm.size)])
    header = [c for c, _ in columns] + ["solved"]
    if args.duty is not None:
        rows[:, 0] = rows[:, header.index("crank_rpm")]  # the crank speed found
    rows[bad, 2:] = np.nan
    rows = np.column_stack([rows, (~bad).astype(float)])
    if args.out:
        write_csv(args.out, header, rows)
    print_table(header[:7], rows[:, :7])
    unsettled = (rows[:, COL["settled"]] == 0) & ~bad
    if unsettled.any():
        print(f"note: {int(unsettled.sum())} point(s) have no stable periodic orbit of one or "
              "two revolutions (settled = 0, period = 0; their columns are the unstable "
              "period-1 orbit's): the response there is not periodic, or the orbit search "
              "ran out of iterations")
    doubled = rows[:, COL["period"]] == 2
    if doubled.any():
        print(f"note: {int(doubled.sum())} point(s) settle on a period-2 orbit (period = 2): "
              "their speed ratio is the mean over two crank revolutions")
    hits = rows[:, COL["base_contact_fraction"]] > 0
    where = ", ".join(f"{r:g} rpm {t:g} N m" for r, t in rows[hits, :2])
    if hits.any() and float(p.base_stiffness) > 0:
        print(f"note: {int(hits.sum())} point(s) hit the base (base_contact_fraction > 0): "
              + where)
    elif hits.any():
        print(f"note: {int(hits.sum())} point(s) swing past where the base's travel stops "
              f"would be ({float(p.base_clearance):g} rad beyond the rigid rocker's swing; no "
              "base is modelled, base_stiffness = 0): " + where)
    _resonance_note(p, rpm)
    if args.plot is not None:
        _plot(rows, plot_path(args), p, window=args.plot_window)
    if args.trace:
        _trace(p, args.trace, args.out, motor)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        print(f"bcvt: error: the solver failed at {int(bad.sum())} of {bad.size} points "
              f"(solved = 0, their columns nan; the table holds the others), first at "
              f"{grid_rpm[i]:g} rpm, {grid_torque[i]:g} N m: {messages(s.result)[i]}",
              file=sys.stderr)
        return 3
    return None


def _resonance_note(p, rpm) -> None:
    """Say where the grid crosses a resonance of the housing on its spring, which is
    where the unloaded speed ratio jumps (docs/model.md)."""
    from .. import housing_resonances

    found = housing_resonances(p, rpm)
    if found and rpm.size > 1:
        w_n = float(np.sqrt(p.k_spring / p.J_sprag))
        at = ", ".join(f"{n}x at {r:.0f} rpm" for n, r in found)
        print(f"note: the housing on its spring resonates at {w_n / (2 * np.pi):.1f} Hz "
              f"(sqrt(k_spring / J_sprag)); crank harmonics meet it at {at}: the unloaded "
              "speed ratio peaks near there")


def _plot(rows, path: Path, p, window: bool) -> None:
    from .. import simulate_figure

    fig = simulate_figure(rows[:, 0], rows[:, 1], rows[:, 2], settled=rows[:, COL["settled"]],
                          window_speed_ratio=rows[:, COL["window_speed_ratio"]] if window
                          else None, params=p,
                          base_hit=rows[:, COL["base_contact_fraction"]] > 0,
                          period=rows[:, COL["period"]])
    save_figure(fig, path)
    print(f"figure: {path}")


def _motor_options(args, p) -> dict:
    """The library's motor options from ``--motor``/``--duty``; fills in ``--rpm``
    with the motor's no-load speed at ``--duty`` (the speed found replaces it)."""
    if args.duty is None:
        if args.rpm is None:
            raise BcvtError("give --rpm (crank speeds), or --motor with --duty")
        return {"motor": True} if args.motor else {}
    if not args.motor:
        raise BcvtError("--duty is the motor's PWM duty: give --motor too")
    if args.rpm is not None:
        raise BcvtError("give --rpm (the motor holds that mean speed) or --duty (it runs at "
                        "that duty), not both")
    if args.trace:
        raise BcvtError("--trace needs --rpm (the point's crank speed)")
    from .._model.motor import speed_for

    w = float(speed_for(p, args.duty, 0.0))
    if not w > 0:
        raise BcvtError(f"at --duty {args.duty:g} the motor cannot overcome its own friction "
                        "(motor_no_load_current): raise --duty")
    args.rpm = np.array([w * 30.0 / np.pi])
    return {"motor": True, "duty": args.duty}


def _trace(p, point, out: str | None, motor: dict) -> None:
    from .. import steady_trace, trace_figure

    rpm, tb = point
    if rpm <= 0 or tb < 0:
        raise BcvtError(f"--trace needs rpm > 0 and torque >= 0, got {rpm:g},{tb:g}")
    ts = np.linspace(0.0, 3 * 60.0 / rpm, 1081)
    tr = steady_trace(p, rpm, tb, ts, **motor)
    th2 = np.degrees(np.asarray(tr.th2)[:, 0])
    deg = np.degrees
    table = np.column_stack([
        ts, th2, deg(np.asarray(tr.ths)[:, 0]), deg(np.asarray(tr.tho)),
        np.asarray(tr.link_force)[:, 0], np.asarray(tr.brake_torque),
    ])
    stem = Path(out).with_suffix("") if out else Path("simulate")
    csv = stem.parent / f"{stem.name}_trace.csv"
    write_csv(csv, ["t", "theta2", "theta4", "theta_out", "link_force", "output_torque"], table)

    fig = trace_figure(tr, rpm, tb)
    png = stem.parent / f"{stem.name}_trace.png"
    save_figure(fig, png)
    print(f"trace: {csv}, {png}")
