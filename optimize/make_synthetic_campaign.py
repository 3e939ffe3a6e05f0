"""Make the SYNTHETIC rig campaign in data/logs/ (seed grid, known true parameters).

    PYTHONPATH=$PWD python optimize/make_synthetic_campaign.py [--model dynamic] [--seed 2012]

Every operating point of the seed's grid (200-600 rpm in 50 rpm steps, brake
0, 2.5, 5, 7 N m) is simulated at steady state with the TRUE parameters
below, turned into the raw DAQ export the rig would record (bcvt_jax._rig.synth:
encoder square waves, index pulses, electrical and strain-gauge noise at the
seed's SNR) and processed like a real log (bcvt_jax._rig.process). To keep
data/ small the sample rate is reduced to 8 samples per crank-encoder cycle
(8192 samples per crank turn: 27.3 kHz at 200 rpm ... 81.9 kHz at 600 rpm,
still above the rate the encoders need), and raw files are kept for a subset
of points only; every point has its processed log.
"""

from __future__ import annotations

import argparse
import datetime
from pathlib import Path

import numpy as np

import bcvt_jax  # noqa: F401  (float64)
from bcvt_jax import (
    Params,
    RigCalibration,
    SolverError,
    atomic_write,
    decode_raw,
    make_traces,
    periodic_state,
    process_traces,
    raw_from_traces,
    save_params,
    write_processed,
    write_raw,
)

TRUE_PARAMS = dict(bearing_tau0=0.11, bearing_tau_sat=0.21, c_spring=0.0025)
# The seed's own index offsets (dbp.m: th2 - 211.19 deg, th4 + 126.966 deg).
RIG = RigCalibration(crank_index_angle=211.19, sprag_index_angle=126.966)
RPMS = np.arange(200.0, 601.0, 50.0)
TORQUES = (0.0, 2.5, 5.0, 7.0)
RAW_KEPT = ((200.0, 0.0), (200.0, 5.0), (400.0, 0.0), (400.0, 2.5), (550.0, 0.0), (600.0, 7.0))
CYCLES = 3
SAMPLES_PER_ENCODER_CYCLE = 8


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", choices=("rigid", "dynamic"), default="dynamic")
    ap.add_argument("--seed", type=int, default=2012)
    ap.add_argument("--out", default="data/logs")
    args = ap.parse_args()
    out = Path(args.out)
    p_true = Params().replace(**TRUE_PARAMS)
    points = [(r, t) for t in TORQUES for r in RPMS]
    table, skipped = [], []
    for i, (rpm, torque) in enumerate(points):
        p = p_true.replace(brake_torque=torque)
        rate = SAMPLES_PER_ENCODER_CYCLE * RIG.cycles_per_rev * rpm / 60.0
        try:
            tr = make_traces(p, rpm, cycles=CYCLES, rate=rate, model=args.model)
        except SolverError as e:  # recorded in true_params.toml, not hidden
            skipped.append((rpm, torque, str(e)))
            print(f"[{i + 1}/{len(points)}] {rpm:g} rpm {torque:g} N m: SKIPPED ({e})")
            continue
        # Largest Floquet multiplier of the orbit: >= 1 means the rig would not
        # settle on it (period-2 or unsettled response).
        mult = (float(periodic_state(p_true, rpm, torque).multiplier)
                if args.model == "dynamic" else float("nan"))
        raw = raw_from_traces(tr, rig=RIG, seed=args.seed + i)
        stem = f"{rpm:g}rpm_{torque:g}Nm"
        name = f"raw_{stem}.txt"
        log = process_traces(decode_raw(raw, rig=RIG, params=p, name=name), name=name)
        write_processed(out / "processed" / f"cycles_{stem}.csv", log)
        table.append((rpm, torque, log.speed_ratio, log.rpm, log.brake_torque, mult,
                      len(log.warnings),
                      f"processed/cycles_{stem}.csv",
                      f"raw/{name}" if (rpm, torque) in RAW_KEPT else ""))
        if (rpm, torque) in RAW_KEPT:
            write_raw(out / "raw" / name, raw,
                      title=f"BCVT rig DAQ export -- SYNTHETIC ({args.model} model, {rpm:g} rpm, "
                            f"{torque:g} N m, noise seed {args.seed + i}, {rate:.0f} Hz)")
        print(f"[{i + 1}/{len(points)}] {stem}: speed ratio {log.speed_ratio:.4f}, "
              f"read back {log.rpm:.2f} rpm, {log.brake_torque:.3f} N m"
              + f", multiplier {mult:.3f}"
              + "".join(f"\n    warning: {w}" for w in log.warnings), flush=True)
    save_params(
        out / "true_params.toml", p_true, rig=RIG.to_dict(),
        synthetic={
            "note": "SYNTHETIC campaign: these are the TRUE parameters that made data/logs",
            "script": "optimize/make_synthetic_campaign.py",
            "command": f"python optimize/make_synthetic_campaign.py --model {args.model} "
                       f"--seed {args.seed}",
            "model": args.model, "seed": args.seed, "cycles": CYCLES,
            "samples_per_encoder_cycle": SAMPLES_PER_ENCODER_CYCLE,
            "differs_from_seed": sorted(TRUE_PARAMS),
            "made": datetime.date.today().isoformat(),
            "skipped": [f"{r:g} rpm {t:g} N m: {why}" for r, t, why in skipped],
        },
    )
    # The operating points as read back from the logs (docs/formats.md target-curve columns first).
    atomic_write(out / "campaign.csv", "rpm,brake_torque,speed_ratio,rpm_read,brake_torque_read,"
                 "multiplier,warnings,processed,raw\n" + "".join(
                     f"{r:g},{t:g},{sr:.6f},{rr:.4f},{tt:.4f},{mu:.4f},{nw},{pf},{rf}\n"
                     for r, t, sr, rr, tt, mu, nw, pf, rf in table))


if __name__ == "__main__":
    main()
