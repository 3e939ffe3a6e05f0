"""``bcvt synth``: synthetic raw rig logs (and their processed logs) from the model."""

from __future__ import annotations

import argparse
import itertools
import math
from pathlib import Path

from .. import (
    FORCE_SNR_DB,
    SEED_RATE,
    TORQUE_SNR_DB,
    decode_raw,
    load_rig,
    make_traces,
    process_traces,
    raw_from_traces,
    write_processed,
    write_raw,
)
from . import _common
from ._common import add_params_option, number_list, require


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "synth", help="generate synthetic raw rig logs (SYNTHETIC data)",
        description="Simulate operating points and write the raw DAQ export the rig would "
                    "record (encoder square waves, index pulses, electrical and strain-gauge "
                    "noise), plus the processed log of each. Files are named "
                    "raw_<rpm>rpm_<torque>Nm.txt and cycles_<rpm>rpm_<torque>Nm.csv.",
    )
    add_params_option(p)
    p.add_argument("--rpm", type=number_list, required=True,
                   help="crank speeds [rev/min], e.g. 300 or 200:600:50")
    p.add_argument("--torque", type=number_list, default=None,
                   help="brake torques [N m], e.g. 0,2.5,5,7 (default: brake_torque of --params)")
    p.add_argument("--cycles", type=int, default=3, help="crank cycles recorded (default 3)")
    p.add_argument("--rate", type=float, default=SEED_RATE,
                   help=f"DAQ sample rate [Hz] (default {SEED_RATE:.0f})")
    p.add_argument("--ripple", type=float, default=0.0,
                   help="relative crank-speed ripple, once per turn (e.g. 0.03 for +-3 %%)")
    p.add_argument("--model", choices=("dynamic", "rigid"), default="dynamic",
                   help="dynamic: the dynamic model on its periodic steady state (default); "
                        "rigid: rigid spring, ideal clutch (pseudo-static)")
    p.add_argument("--torque-snr", type=float, default=TORQUE_SNR_DB,
                   help=f"torque gauge signal-to-noise ratio [dB] (default {TORQUE_SNR_DB})")
    p.add_argument("--force-snr", type=float, default=FORCE_SNR_DB,
                   help=f"link gauge signal-to-noise ratio [dB] (default {FORCE_SNR_DB})")
    p.add_argument("--glitches", type=int, default=0,
                   help="one-sample spikes on the output encoder (each: 2 illegal transitions)")
    p.add_argument("--seed", type=int, default=0, help="random seed of the noise")
    p.add_argument("--out-dir", default=".", metavar="DIR", help="folder for the files")
    p.add_argument("--no-processed", action="store_true", help="write the raw logs only")
    p.set_defaults(run=run, inputs=("params",))


#: Most DAQ samples one synthetic log may hold (about 1.5 GB of text).
MAX_SAMPLES = 20_000_000


def run(args: argparse.Namespace) -> None:
    require(1 <= args.cycles <= 10_000, f"--cycles must be 1 .. 10000, got {args.cycles}")
    require(math.isfinite(args.rate) and args.rate > 0, "--rate must be a positive number")
    require(args.glitches >= 0, "--glitches must not be negative")
    require(all(r > 0 for r in args.rpm), "--rpm values must be positive")
    samples = args.rate * args.cycles * 60.0 / min(args.rpm)
    require(samples <= MAX_SAMPLES,
            f"--rate {args.rate:g} Hz over {args.cycles} cycles at {min(args.rpm):g} rpm makes "
            f"{samples:.3g} samples; at most {MAX_SAMPLES:.0e} (lower --rate or --cycles)")
    params, rig = load_rig(args.params)
    params = _common.apply_sets(params, args)
    torques = [float(params.brake_torque)] if args.torque is None else list(args.torque)
    require(all(t >= 0 for t in torques), "--torque values must not be negative")
    out = Path(args.out_dir)
    points = list(itertools.product(args.rpm, torques))
    for i, (rpm, torque) in enumerate(points):
        p = params.replace(brake_torque=torque)
        tr = make_traces(p, rpm, cycles=args.cycles, rate=args.rate, ripple=args.ripple,
                         model=args.model)
        raw = raw_from_traces(tr, rig=rig, torque_snr_db=args.torque_snr,
                              force_snr_db=args.force_snr, glitches=args.glitches,
                              seed=args.seed + i)
        stem = f"{rpm:g}rpm_{torque:g}Nm"
        raw_path = out / f"raw_{stem}.txt"
        write_raw(raw_path, raw, title=f"BCVT rig DAQ export -- SYNTHETIC ({args.model} model, "
                                       f"{rpm:g} rpm, {torque:g} N m, seed {args.seed + i})")
        line = f"[{i + 1}/{len(points)}] {rpm:g} rpm, {torque:g} N m: {raw_path}"
        if not args.no_processed:
            log = process_traces(decode_raw(raw, rig=rig, params=p, name=raw_path.name),
                                 name=raw_path.name)
            write_processed(out / f"cycles_{stem}.csv", log)
            line += f", cycles_{stem}.csv (speed ratio {log.speed_ratio:.4f})"
        print(line, flush=True)
