"""``bcvt kinematics``: the rigid linkage over one crank turn (table + figure)."""

from __future__ import annotations

import numpy as np

from . import _common


def add_parser(sub) -> None:
    p = sub.add_parser(
        "kinematics",
        help="rocker angle, k24 and transmission angle vs crank angle",
        description="Rigid four-bar kinematics over one crank turn, one row per degree: "
        "coupler and rocker angles, instantaneous speed ratio k24 = dth4/dth2 and "
        "transmission angle (the seed's figs. 29, 30, 33).",
    )
    _common.add_params_option(p)
    _common.add_output_options(p, "kinematics")
    p.set_defaults(run=run, inputs=("params",))


def run(args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    from .. import fourbar, grashof_class, kinematics_figure, rocker_extremes

    params = _common.params_from_args(args)
    th2_deg = np.arange(0.0, 360.0, 1.0)
    fb = fourbar(params, np.radians(th2_deg))
    rows = np.column_stack([
        th2_deg, np.degrees(fb.th3), np.degrees(fb.th4), fb.k24, np.degrees(fb.mu),
    ])
    header = ["theta2_deg", "theta3_deg", "theta4_deg", "k24", "transmission_angle_deg"]
    ext = rocker_extremes(params)
    print(f"{grashof_class(params)}: rocker {np.degrees(float(ext.th4_min)):.2f} .. "
          f"{np.degrees(float(ext.th4_max)):.2f} deg (swing {np.degrees(float(ext.swing)):.2f}"
          f" deg); bottom at th2 = {np.degrees(float(ext.th2_bottom)):.1f} deg, top at "
          f"{np.degrees(float(ext.th2_top)):.1f} deg; transmission angle "
          f"{np.degrees(float(fb.mu.min())):.1f} .. {np.degrees(float(fb.mu.max())):.1f} deg")
    if args.out:
        _common.write_csv(args.out, header, rows)
        print(f"wrote {args.out}")
    else:
        _common.print_table(header, rows[::15])
    fig_path = _common.figure_path(args)
    if fig_path:
        _common.save_figure(kinematics_figure(params, th2_deg), fig_path)
        print(f"wrote {fig_path}")
