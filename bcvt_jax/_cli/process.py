"""``bcvt process RAW --out cycles.csv``: a raw (or processed) rig log to clean cycle traces."""

from __future__ import annotations

import argparse

from .. import load_rig, read_log, write_processed
from . import _common
from ._common import add_output_options, add_params_option, figure_path, require, save_figure


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "process", help="decode a raw rig log into per-cycle traces",
        description="Decode a raw DAQ export (or re-read a processed log) into whole crank "
                    "cycles resampled to N points per revolution: crank, housing and output "
                    "angles [deg], link force [N], output torque [N m] and speeds [rad/s], "
                    "with the operating point (rpm, brake torque) read from the data. "
                    "Calibration comes from the [rig] table of --params.",
    )
    p.add_argument("log", metavar="RAW", help="raw DAQ export (.txt) or processed log (.csv)")
    add_params_option(p)
    add_output_options(p, "processed cycles")
    p.add_argument("--points-per-rev", type=int, default=500, metavar="N",
                   help="instants per crank cycle (default 500)")
    p.add_argument("--lowpass", type=float, default=20.0, metavar="X",
                   help="FFT low-pass of force and torque at X times the crank frequency "
                        "(default 20; 0 = off)")
    p.add_argument("--savgol-window", type=int, default=25, metavar="N",
                   help="points of the local polynomial for speeds (odd, default 25)")
    p.add_argument("--rpm", type=float, default=None,
                   help="override the crank speed read from the log [rev/min]")
    p.add_argument("--brake-torque", type=float, default=None,
                   help="override the brake torque read from the log [N m]")
    p.set_defaults(run=run, inputs=("params", "log"))


def run(args: argparse.Namespace) -> None:
    require(8 <= args.points_per_rev <= 100_000, "--points-per-rev must be 8 .. 100000")
    require(args.savgol_window >= 5 and args.savgol_window % 2 == 1,
            "--savgol-window must be an odd number of at least 5")
    require(args.lowpass >= 0, "--lowpass must be 0 (off) or positive")
    params, rig = load_rig(args.params)
    params = _common.apply_sets(params, args)
    print(f"reading {args.log} ...", flush=True)
    log = read_log(args.log, rig=rig, params=params, points_per_rev=args.points_per_rev,
                   lowpass=args.lowpass or None, savgol_window=args.savgol_window,
                   rpm=args.rpm, brake_torque=args.brake_torque)  # warns of faults worked around
    print(f"{log.n_cycles} whole crank cycles, {log.points_per_rev} points each; "
          f"{log.rpm:.2f} rpm, brake torque {log.brake_torque:.3f} N m, "
          f"speed ratio {log.speed_ratio:.4f}")
    if args.out:
        write_processed(args.out, log)
        print(f"wrote {args.out}")
    fig_path = figure_path(args)
    if fig_path is not None:
        import matplotlib.pyplot as plt

        from .. import plot_cycles

        fig = plot_cycles(log)
        save_figure(fig, fig_path)
        plt.close(fig)
        print(f"wrote {fig_path}")
