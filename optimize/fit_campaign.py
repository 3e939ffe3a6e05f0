"""Identification study: fit bearing drag and spring damping to the shipped
SYNTHETIC campaign (data/logs), and compare with the true values that made it.

    python optimize/fit_campaign.py [--logs 12] [--out out/fitted.toml]

Also the identification benchmark: prints wall time, iterations and time per
iteration (3 parameters on 12 logs by default).
"""

import argparse
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import bcvt_jax as bcvt  # noqa: E402
from bcvt_jax import fit, prepare_logs

ROOT = Path(__file__).parents[1]
POINTS = [(r, t) for r in (200, 300, 400, 500) for t in ("0", "2.5", "5")]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", type=int, default=12, help="how many campaign logs (max 12)")
    ap.add_argument("--out", default="out/fitted.toml")
    args = ap.parse_args()
    files = [ROOT / f"data/logs/processed/cycles_{r}rpm_{t}Nm.csv" for r, t in POINTS][:args.logs]
    logs = [bcvt.read_log(f) for f in files]
    true, _ = bcvt.read_parameter_file(ROOT / "data/logs/true_params.toml")
    start = bcvt.Params()  # the seed defaults
    t0 = time.perf_counter()
    r = fit(logs, start, n_points=60, max_steps=25)
    wall = time.perf_counter() - t0
    heads = ("seed", "fitted", "std err", "true")
    print(f"{'parameter':>16} " + " ".join(f"{h:>10}" for h in heads) + f" {'error':>8}")
    for k in r.free:
        got, want = float(getattr(r.params, k)), float(getattr(true, k))
        print(f"{k:>16} {float(getattr(start, k)):10.5g} {got:10.5g} {r.stderr[k]:10.3g} "
              f"{want:10.5g} {100 * (got / want - 1):+7.1f}%")
    print(f"not identifiable: {', '.join(r.unidentifiable) or 'none'}")
    print(f"benchmark: {len(r.free)} parameters, {len(logs)} logs: {wall:.1f} s wall, "
          f"{r.steps} iterations, {wall / max(r.steps, 1):.1f} s per iteration (compile included)")
    bcvt.save_params(args.out, r.params, uncertainty=r.stderr,
                     fit={"logs": [str(f) for f in files], "iterations": r.steps,
                          "residual_norm": r.residual_norm})
    data = prepare_logs(logs, n_points=60)
    from bcvt_jax import save_figure

    save_figure(bcvt.fit_figure(data, r.model, fit=r), Path(args.out).with_suffix(".png"))
    print(f"wrote {args.out} and its figure")


if __name__ == "__main__":
    main()
