"""``bcvt fit``: identify parameters from rig logs by least squares through the model."""

from __future__ import annotations

import numpy as np

from . import _common


def add_parser(sub) -> None:
    p = sub.add_parser(
        "fit",
        help="fit model parameters (bearing drag, damping, ...) to rig logs",
        description="Fit free parameters of the dynamic model to rig logs (raw DAQ exports or "
        "processed CSV), each simulated at its own operating point, all in one vectorised "
        "solve. Writes the fitted parameter file with [uncertainty] and [fit] tables, only on "
        "success, and a figure of measured vs fitted traces.",
    )
    p.add_argument("logs", nargs="+", metavar="LOG", help="rig logs, raw or processed")
    _common.add_params_option(p)
    p.add_argument("--free", default="bearing_tau0,bearing_tau_sat,c_spring", metavar="NAMES",
                   help="parameters to fit (default bearing_tau0,bearing_tau_sat,c_spring)")
    p.add_argument("--out", required=True, metavar="FITTED.toml", help="fitted parameter file")
    p.add_argument("--window", choices=("steady", "from-rest"), default="steady",
                   help="compare steady cycles with the periodic steady state (default), or "
                   "whole records that start at rest with a run from rest")
    p.add_argument("--starts", type=int, default=1, help="starting points (default 1)")
    p.add_argument("--max-steps", type=int, default=40, help="solver steps (default 40)")
    p.add_argument("--points", type=int, default=100,
                   help="samples per log compared with the model (default 100)")
    _common.add_figure_options(p)
    p.set_defaults(run=run, inputs=("params", "logs"))


def run(args) -> None:
    import matplotlib

    matplotlib.use("Agg")

    from .. import (
        fit,
        fit_figure,
        prepare_logs,
        read_log,
        rig_calibration,
        save_params,
    )
    from .._optimise.freeparams import expand_free, param_value

    start, tables = _common.read_params(args)
    rig = rig_calibration(tables["rig"]) if "rig" in tables else None  # None: warned per raw log
    _common.require(args.starts >= 1, "--starts must be at least 1")
    _common.require(2 <= args.points <= 10_000, f"--points must be 2 .. 10000, got {args.points}")
    _common.require(args.max_steps >= 1, "--max-steps must be at least 1")
    logs = [read_log(path, rig=rig, params=start) for path in args.logs]  # warns of faults
    free = list(expand_free(args.free.split(","), start))
    print(f"fit: {len(free)} free parameter{'s' * (len(free) != 1)} ({', '.join(free)}) on "
          f"{len(logs)} log{'s' * (len(logs) != 1)} ({args.window} window)")
    result = fit(logs, start, free=free, window=args.window, n_points=args.points,
                 n_starts=args.starts, max_steps=args.max_steps)
    fit_table = {
        "logs": [str(p) for p in args.logs], "free": list(result.free),
        "window": args.window, "residual_norm": result.residual_norm,
        "iterations": result.steps, "correlation": result.correlation.tolist(),
        "not_identifiable": list(result.unidentifiable),
    }
    save_params(args.out, result.params, uncertainty=result.stderr, fit=fit_table,
                **({"rig": tables["rig"]} if "rig" in tables else {}))
    print(f"{'parameter':>16} {'start':>12} {'fitted':>12} {'std error':>12}")
    for name in result.free:
        err = result.stderr[name]
        print(f"{name:>16} {float(param_value(start, name)):12.5g} "
              f"{float(param_value(result.params, name)):12.5g} "
              f"{'withheld' if np.isnan(err) else f'{err:.3g}':>12}")
    print(f"residual norm {result.residual_norm:.4g} after {result.steps} iterations")
    corr = np.array2string(result.correlation, precision=2, suppress_small=True)
    print(f"correlation ({', '.join(result.free)}):\n{corr}")
    if result.unidentifiable:
        print(f"warning: the logs cannot determine {', '.join(result.unidentifiable)} "
              "(standard error over 50 % or a near-singular Jacobian); add logs that excite "
              "them (unloaded runs for bearing drag, run-ups from rest for damping) or fix them")
    print(f"wrote {args.out}")
    fig_path = _common.figure_path(args)
    if fig_path:
        data = prepare_logs(logs, window=args.window, n_points=args.points)
        _common.save_figure(fit_figure(data, result.model, fit=result), fig_path)
        print(f"wrote {fig_path}")
