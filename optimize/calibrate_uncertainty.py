"""Calibration study of the fit's standard errors: are they the spread they claim?

    python optimize/calibrate_uncertainty.py [--campaigns 30] [--seed 0]
        [--out out/uncertainty_calibration.csv]

Builds ``--campaigns`` SYNTHETIC campaigns from known true parameters (the seed
with bearing_tau0 = 0.12, bearing_tau_sat = 0.20, c_spring = 0.0024, as in
tests/test_identify.py), six logs each at the operating points of that file,
made as its ``_log`` makes them (make_traces -> raw_from_traces -> decode_raw ->
process_traces). The noise-free traces do not depend on the noise, so they are
computed once per operating point; each campaign draws only fresh noise
(``raw_from_traces`` seeds ``seed + 1000 * campaign + log``). Every campaign is
fitted from the seed parameters with the same options (the default free
parameters, 50 points, 15 steps), so one compiled program serves them all.

For each parameter it reports the fraction of campaigns whose true value lies
within 1 and within 2 reported standard errors of the fitted value (68 % and
95 % if the errors are calibrated), the mean and spread of the standardised
error z = (fitted - true) / stderr, and the ratio of the empirical spread of
the fitted values to the mean reported standard error (1 if calibrated). The
table is printed and written as CSV (``--out``); one progress line per campaign.
With 30 campaigns a coverage has a binomial standard error of about 9 % (1 SE)
and 4 % (2 SE). The standard errors come from a jackknife over the six logs
(clusters), which has about G - 1 = 5 degrees of freedom: calibrated, z follows
Student's t with 5 degrees of freedom rather than the normal, and the coverages
to expect are 64 % and 90 % (also printed), its standard deviation 1.29.

Only part of the measurement error is drawn afresh: the crank and housing
encoders have fixed phases (their quantisation, like the processing, is the
same in every campaign); the output encoder's phase and the gauge noise (the
loaded logs' brake torque) are redrawn. The jackknife estimates the whole error,
so the campaigns' spread may fall short of it, and a fixed error shows as a
mean z away from 0.
"""

import argparse
import csv
import math
import time
import warnings
from pathlib import Path

import numpy as np
from scipy import stats

import bcvt_jax as bcvt
from bcvt_jax._optimise.identify import DEFAULT_FREE, fit
from bcvt_jax._rig.process import process_traces
from bcvt_jax._rig.read import RigCalibration, decode_raw
from bcvt_jax._rig.synth import make_traces, raw_from_traces

SEED = bcvt.Params()
TRUE = SEED.replace(bearing_tau0=0.12, bearing_tau_sat=0.20, c_spring=0.0024)
RIG = RigCalibration()
#: the operating points of tests/test_identify.py (rpm, brake torque N m)
POINTS = [(200, 0.0), (300, 0.0), (400, 0.0), (500, 0.0), (300, 2.5), (400, 5.0)]
N_POINTS, MAX_STEPS = 50, 15


def traces(p, rpm, torque):
    """The noise-free dynamic traces of one log (as tests/test_identify.py ``_log``)."""
    p = p.replace(brake_torque=torque)
    rate = 8 * RIG.cycles_per_rev * rpm / 60.0  # 8 samples per encoder cycle
    return p, make_traces(p, rpm, cycles=3, rate=rate)


def log_from(p, tr, rpm, torque, seed):
    """One processed log of the traces ``tr`` with the noise of ``seed``."""
    import dataclasses

    raw = raw_from_traces(tr, rig=RIG, seed=seed)
    name = f"synthetic_{rpm:g}rpm_{torque:g}Nm"
    log = process_traces(decode_raw(raw, rig=RIG, params=p, name=name), name=name)
    return dataclasses.replace(log, source=name)


def summarise(fitted, errors, true, dof=len(POINTS) - 1):
    """Rows of the calibration table from fitted values and stderrs (campaigns x
    params), with the coverages Student's t with ``dof`` degrees of freedom gives."""
    t1, t2 = (float(2 * stats.t.cdf(q, dof) - 1) for q in (1, 2))
    rows = []
    for j, k in enumerate(DEFAULT_FREE):
        x, e = fitted[:, j], errors[:, j]
        z = (x - true[j]) / e
        rows.append({
            "parameter": k, "true": true[j], "campaigns": len(x),
            "mean_fitted": x.mean(), "mean_stderr": e.mean(),
            "cover_1se": np.mean(np.abs(z) <= 1), "cover_2se": np.mean(np.abs(z) <= 2),
            "t_cover_1se": t1, "t_cover_2se": t2,
            "mean_z": z.mean(), "std_z": z.std(ddof=1), "max_abs_z": np.abs(z).max(),
            "spread_over_stderr": x.std(ddof=1) / e.mean(),
            "bias_over_spread": (x.mean() - true[j]) / x.std(ddof=1),
        })
    return rows


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--campaigns", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0, help="base seed of the noise")
    ap.add_argument("--out", default="out/uncertainty_calibration.csv")
    args = ap.parse_args()
    t0 = time.perf_counter()
    base = [traces(TRUE, rpm, t) for rpm, t in POINTS]
    print(f"traces of {len(POINTS)} operating points: {time.perf_counter() - t0:.1f} s",
          flush=True)
    true = np.array([float(getattr(TRUE, k)) for k in DEFAULT_FREE])
    fitted, errors = [], []
    for c in range(args.campaigns):
        logs = [log_from(p, tr, rpm, t, args.seed + 1000 * c + i)
                for i, ((p, tr), (rpm, t)) in enumerate(zip(base, POINTS))]
        with warnings.catch_warnings():  # a strong correlation: kept in r.warnings
            warnings.simplefilter("ignore", bcvt.FitWarning)
            r = fit(logs, SEED, free=DEFAULT_FREE, n_points=N_POINTS, max_steps=MAX_STEPS,
                    progress=False)
        x = np.array([float(getattr(r.params, k)) for k in DEFAULT_FREE])
        e = np.array([r.stderr[k] for k in DEFAULT_FREE])
        fitted.append(x)
        errors.append(e)
        z = " ".join(f"{k}={v:.5g}±{s:.2g} (z {(v - t) / s:+.2f})"
                     for k, v, s, t in zip(DEFAULT_FREE, x, e, true))
        print(f"campaign {c + 1:3d}/{args.campaigns}  {time.perf_counter() - t0:7.1f} s  "
              f"{r.steps:2d} steps  {z}{'  (' + '; '.join(r.warnings) + ')' if r.warnings else ''}",
              flush=True)
    rows = summarise(np.array(fitted), np.array(errors), true)
    wall = time.perf_counter() - t0
    print(f"\n{'parameter':>16} {'true':>9} {'within 1 SE':>12} {'within 2 SE':>12} "
          f"{'mean z':>8} {'std z':>7} {'spread/SE':>10}")
    for row in rows:
        print(f"{row['parameter']:>16} {row['true']:9.4g} {100 * row['cover_1se']:10.0f} % "
              f"{100 * row['cover_2se']:10.0f} % {row['mean_z']:+8.2f} {row['std_z']:7.2f} "
              f"{row['spread_over_stderr']:10.2f}")
    n = args.campaigns
    t1, t2 = rows[0]["t_cover_1se"], rows[0]["t_cover_2se"]
    print(f"targets 68 % and 95 % (normal), {100 * t1:.0f} % and {100 * t2:.0f} % (Student t, "
          f"{len(POINTS) - 1} degrees of freedom: {len(POINTS)} logs); binomial SE at {n} "
          f"campaigns {100 * math.sqrt(t1 * (1 - t1) / n):.0f} % and "
          f"{100 * math.sqrt(t2 * (1 - t2) / n):.0f} %")
    print(f"{n} campaigns, {wall:.0f} s wall ({wall / n:.1f} s per campaign)")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        for row in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
