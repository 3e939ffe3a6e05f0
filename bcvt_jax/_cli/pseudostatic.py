"""``bcvt pseudostatic``: speed ratio vs output torque without inertia (table + figure)."""

from __future__ import annotations

import numpy as np

from . import _common


def add_parser(sub) -> None:
    p = sub.add_parser(
        "pseudostatic",
        help="pseudo-static speed ratio vs brake torque",
        description="Pseudo-static (slow-speed) speed ratio of the transmission vs brake "
        "torque, with the clutch engagement crank angle (the seed's fig. 41). The table "
        "(rpm,brake_torque,speed_ratio,engagement_angle_deg) is a target curve for "
        "bcvt design as it stands: the ratio does not depend on speed, and the rpm column "
        "says at which crank speeds the target is to hold.",
    )
    _common.add_params_option(p)
    p.add_argument("--torque", type=_common.number_list, default="0:7:0.5",
                   metavar="LIST", help="brake torques [N m], e.g. 0:7:0.5 or 0,2.5,5,7")
    p.add_argument("--rpm", type=_common.number_list, default="60", metavar="LIST",
                   help="crank speeds [rev/min] written in the rpm column, one block of rows "
                        "each (default 60, the seed's slow calibration run)")
    p.add_argument("--units", type=int, default=None, metavar="N",
                   help="number of sprag units (default: n_units of the parameters)")
    _common.add_output_options(p, "speed ratio")
    p.set_defaults(run=run, inputs=("params",))


def run(args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import jax.numpy as jnp

    from .. import engagement_crank_angle, pseudostatic_figure, pseudostatic_speed_ratio, validate

    params = _common.params_from_args(args)
    if args.units is not None:
        params = validate(params.replace(n_units=args.units))
    torque = np.asarray(args.torque, dtype=float)
    _common.require(torque.size > 0 and np.all(torque >= 0),
                    "--torque must list brake torques >= 0 N m")
    rpm = np.asarray(args.rpm, dtype=float)
    _common.require(rpm.size > 0 and np.all(rpm > 0), "--rpm must list crank speeds > 0 rpm")
    ratio = np.asarray(pseudostatic_speed_ratio(params, jnp.asarray(torque)))
    engage = np.degrees(np.asarray(engagement_crank_angle(params, jnp.asarray(torque))))
    header = ["rpm", "brake_torque", "speed_ratio", "engagement_angle_deg"]
    rows = np.vstack([np.column_stack([np.full_like(torque, r), torque, ratio, engage])
                      for r in rpm])
    if args.out:
        _common.write_csv(args.out, header, rows)
        print(f"wrote {args.out}")
    _common.print_table(header, rows)
    fig_path = _common.figure_path(args)
    if fig_path:
        _common.save_figure(pseudostatic_figure(torque, ratio), fig_path)
        print(f"wrote {fig_path}")
