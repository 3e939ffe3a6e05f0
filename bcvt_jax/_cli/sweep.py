"""``bcvt sweep``: speed ratio of many designs x operating points, on every device."""

from __future__ import annotations

import argparse

from . import _common


def add_parser(sub) -> None:
    p = sub.add_parser(
        "sweep",
        help="speed ratio of a grid or table of designs at many operating points",
        description="Evaluate the steady-state speed ratio of many designs at every "
        "operating point (--rpm x --torque), sharded over all visible devices (and over "
        "several hosts with --distributed, see docs/CLUSTER.md). Designs are a cartesian "
        "grid (--grid NAME=LIST, repeated) or a CSV file with one column per parameter "
        "name and one design per row (--params-grid); the other parameters come from "
        "--params. Writes one row per design x point: design, the varied parameters, "
        "rpm, brake_torque, speed_ratio ('nan' where the solver failed), settled (1 for a "
        "stable steady state, 0 where the response is period-2 or unsettled). The figure "
        "draws the speed ratio against one varied parameter, or maps it over two, per "
        "operating point.",
    )
    _common.add_params_option(p)
    designs = p.add_mutually_exclusive_group(required=True)
    designs.add_argument("--grid", action="append", metavar="NAME=LIST",
                         help="one axis of a cartesian grid, e.g. r2=0.025:0.040:0.0025 or "
                         "k_spring=15,20,30 (SI units); repeat for more axes")
    designs.add_argument("--params-grid", metavar="DESIGNS.csv",
                         help="CSV file: header of parameter names (e.g. r2,k_spring), "
                         "one design per row")
    p.add_argument("--rpm", type=_common.number_list, default=None, metavar="LIST",
                   help="crank speeds [rev/min], e.g. 200:600:50 (required for the dynamic "
                   "model; the pseudo-static one has none and writes rpm 0)")
    p.add_argument("--torque", type=_common.number_list, default="0", metavar="LIST",
                   help="brake torques [N m], e.g. 0,2.5,5,7 (default 0)")
    p.add_argument("--model", choices=("dynamic", "pseudostatic"), default="dynamic",
                   help="dynamic steady state (default) or the fast pseudo-static model")
    p.add_argument("--units", type=int, default=None, metavar="N",
                   help="number of sprag units (default: n_units of the parameters)")
    p.add_argument("--chunk-size", type=int, default=None, metavar="N",
                   help="design x point pairs per compiled call (default: sized to the "
                   "devices' memory)")
    p.add_argument("--distributed", action="store_true",
                   help="join a multi-host run (jax.distributed): the cluster is detected "
                   "(SLURM, Open MPI) or given by the three options below or by "
                   "JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES, JAX_PROCESS_ID")
    p.add_argument("--coordinator", metavar="HOST:PORT", help="address of process 0")
    p.add_argument("--num-processes", type=int, metavar="N", help="processes in the run")
    p.add_argument("--process-id", type=int, metavar="I", help="this process, 0..N-1")
    p.add_argument("--out", required=True, metavar="TABLE.csv",
                   help="write the table here (by process 0, whole or not at all)")
    _common.add_figure_options(p)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=run, inputs=("params", "params_grid"))


def _grid_axes(items: list[str]) -> dict:
    axes = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        _common.require(bool(sep) and bool(name),
                        f"--grid {item!r} must look like NAME=LIST, e.g. r2=0.025:0.040:0.0025")
        _common.require(name not in axes, f"--grid {name} is given twice")
        try:
            axes[name] = _common.number_list(text)
        except argparse.ArgumentTypeError as e:
            raise _common.BcvtError(f"--grid {name}: {e}") from None
    return axes


def run(args) -> None:
    import numpy as np

    from .. import grid_designs, init_distributed, read_designs, sweep

    distributed = args.distributed or args.coordinator is not None
    if distributed:  # before anything else touches a device
        init_distributed(args.coordinator, args.num_processes, args.process_id)
    import jax

    from .. import validate

    fig_path = _common.figure_path(args)
    base = _common.params_from_args(args)
    if args.units is not None:
        base = validate(base.replace(n_units=args.units))
    designs = (read_designs(args.params_grid, base) if args.params_grid
               else grid_designs(_grid_axes(args.grid), base))
    torque = np.asarray(args.torque, dtype=float)
    _common.require(torque.size > 0 and np.all(torque >= 0),
                    "--torque must list brake torques >= 0 N m")
    if args.model == "dynamic":
        _common.require(args.rpm is not None, "--rpm is needed with the dynamic model")
    rpm = np.zeros(1) if args.rpm is None else np.asarray(args.rpm, dtype=float)
    _common.require(rpm.size > 0 and (args.model != "dynamic" or np.all(rpm > 0)),
                    "--rpm must list crank speeds > 0 rev/min")
    rr, tt = (a.reshape(-1) for a in np.meshgrid(rpm, torque, indexing="ij"))
    if fig_path is not None and len(designs.names) > 2:
        _common.require(not args.figure, f"--figure draws one or two varied parameters; this "
                        f"sweep varies {len(designs.names)} ({', '.join(designs.names)})")
        fig_path = None  # the default figure is left out: nothing to draw it as
    main = jax.process_index() == 0
    if main:
        print(f"sweep: {designs.size} designs x {rr.size} operating points, {args.model} "
              f"model, {jax.device_count()} devices ({jax.devices()[0].platform}) in "
              f"{jax.process_count()} process(es)")
    result = sweep(designs, rr, tt, model=args.model, chunk_size=args.chunk_size,
                   progress=not args.no_progress)
    if main:
        header, rows = result.table()
        _common.write_csv(args.out, header, rows)
        ok = np.isfinite(result.speed_ratio)
        if result.n_failed:
            print(f"{result.n_failed} of {ok.size} points failed (speed_ratio nan)")
        unsettled = int(np.sum(ok & ~result.settled))
        if unsettled:
            print(f"{unsettled} of {ok.size} points are not a settled steady state "
                  "(settled 0: period-2 or unsettled response)")
        if ok.any():
            print(f"speed ratio {np.min(result.speed_ratio[ok]):.4g} .. "
                  f"{np.max(result.speed_ratio[ok]):.4g}")
        print(f"wrote {args.out}")
        if fig_path is not None:
            from .. import sweep_figure

            _common.save_figure(sweep_figure(result), fig_path)
            print(f"wrote {fig_path}")
