"""``bcvt continuation``: the periodic orbit followed along the crank speed or the brake
torque, through folds; its bifurcations (table + figure)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import _common

HEADER = ["branch", "period", "rpm", "brake_torque", "speed_ratio", "multiplier", "stable"]


def add_parser(sub) -> None:
    p = sub.add_parser(
        "continuation",
        help="follow the settled orbit along rpm (or brake torque): folds, coexisting "
             "orbits, period doublings",
        description="Follow the periodic orbit of the dynamic model along the crank speed "
        "(--rpm START:END at one --torque) or along the brake torque (--torque START:END "
        "at one --rpm) by pseudo-arclength continuation, through folds where the "
        "response curve turns back and orbits coexist (the rig's 'jumps': which one it "
        "shows depends on its history). Stability from the Floquet multipliers; folds, "
        "period doublings (the period-2 branch is followed too) and tori are located "
        "and listed. Writes the branch table (" + ",".join(HEADER) + "; stable 1/0), "
        "the bifurcations next to it as *_bifurcations.csv "
        "(kind,rpm,brake_torque,speed_ratio,branch), and a figure.",
    )
    _common.add_params_option(p)
    p.add_argument("--rpm", required=True, metavar="START:END or RPM",
                   help="crank speed range to follow [rev/min], e.g. 200:600, or one speed "
                        "with a --torque range")
    p.add_argument("--torque", default="0", metavar="T or START:END",
                   help="brake torque [N m] (default 0), or its range at one --rpm")
    p.add_argument("--units", type=int, default=None, metavar="N",
                   help="number of sprag units (default: n_units of the parameters)")
    p.add_argument("--max-points", type=int, default=400,
                   help="most orbits along one branch (default 400)")
    _common.add_output_options(p, "branch")
    p.set_defaults(run=run, inputs=("params",))


def _span(text: str, option: str):
    try:
        values = [float(v) for v in text.split(":")]
    except ValueError:
        raise _common.BcvtError(f"{option} {text!r}: give a number or START:END") from None
    _common.require(len(values) in (1, 2) and all(np.isfinite(values)),
                    f"{option} {text!r}: give a number or START:END")
    return values


def run(args) -> None:
    import matplotlib

    matplotlib.use("Agg")

    from .. import atomic_write, continuation_figure, continue_orbits, validate

    params = _common.params_from_args(args)
    if args.units is not None:
        params = validate(params.replace(n_units=args.units))
    rpm, torque = _span(args.rpm, "--rpm"), _span(args.torque, "--torque")
    _common.require((len(rpm) == 2) != (len(torque) == 2),
                    "give a range (START:END) to exactly one of --rpm and --torque")
    _common.require(min(rpm) > 0, "--rpm must be positive")
    _common.require(min(torque) >= 0, "--torque must not be negative")
    _common.require(args.max_points >= 2, "--max-points must be at least 2")
    along = "rpm" if len(rpm) == 2 else "brake_torque"
    c = continue_orbits(params, rpm if along == "rpm" else rpm[0],
                        torque[0] if along == "rpm" else torque, along=along,
                        max_points=args.max_points)
    rows = np.vstack([np.column_stack([np.full(b.rpm.size, k), np.full(b.rpm.size, b.period),
                                       b.rpm, b.brake_torque, b.speed_ratio, b.multiplier,
                                       b.stable.astype(float)])
                      for k, b in enumerate(c.branches)])
    for k, b in enumerate(c.branches):
        print(f"branch {k}: period {b.period}, {b.rpm.size} orbits, "
              f"{int(b.stable.sum())} stable; ended: {b.ended}")
    for e in c.bifurcations:
        print(f"{e.kind.replace('_', ' ')} at {e.rpm:.5g} rpm, {e.brake_torque:.5g} N m, "
              f"speed ratio {e.speed_ratio:.5g} (branch {e.branch})")
    if not c.bifurcations:
        print("no bifurcation: one orbit at every point of the range, stable where marked")
    if args.out:
        _common.write_csv(args.out, HEADER, rows)
        events = Path(args.out).with_name(Path(args.out).stem + "_bifurcations.csv")
        lines = ["kind,rpm,brake_torque,speed_ratio,branch"] + [
            f"{e.kind},{e.rpm:.10g},{e.brake_torque:.10g},{e.speed_ratio:.10g},{e.branch}"
            for e in c.bifurcations]
        atomic_write(events, "\n".join(lines) + "\n")
        print(f"wrote {args.out} and {events}")
    fig_path = _common.figure_path(args)
    if fig_path:
        units = f", {params.n_units} units" if params.n_units > 1 else ""
        what = "the crank speed" if along == "rpm" else "the brake torque"
        fig = continuation_figure(c, title=f"Periodic orbits along {what}{units}")
        _common.save_figure(fig, fig_path)
        print(f"wrote {fig_path}")
