"""Design study: recover a known design from its own speed-ratio curve with the
dynamic model, starting from the seed (the issue's acceptance case).

    python optimize/design_study.py [--out out/design.toml]

The known design has a 20 % longer crank and a 30 % stiffer spring than the
seed; its steady-state speed ratios at 200-400 rpm x 2.5-7 N m are the
target. Also the design benchmark: prints wall time and iterations.
"""

import argparse
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import matplotlib
import numpy as np

matplotlib.use("Agg")

import bcvt_jax as bcvt  # noqa: E402
from bcvt_jax import model_speed_ratio, save_figure, write_csv  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/design.toml")
    ap.add_argument("--starts", type=int, default=2)
    args = ap.parse_args()
    seed = bcvt.Params()
    known = seed.replace(r2=0.032 * 1.2, k_spring=24.07 * 1.3)
    rpm, torque = (a.ravel() for a in np.meshgrid([200.0, 300.0, 400.0], [2.5, 5.0, 7.0]))
    points = bcvt.Target(rpm=jnp.asarray(rpm), brake_torque=jnp.asarray(torque),
                         speed_ratio=jnp.zeros(rpm.size))
    ratio = jax.jit(lambda p: model_speed_ratio(p, points, "dynamic"))(known)
    target = bcvt.Target(rpm=points.rpm, brake_torque=points.brake_torque, speed_ratio=ratio)
    out = Path(args.out)
    write_csv(out.with_name("design_target.csv"), ["rpm", "brake_torque", "speed_ratio"],
              np.column_stack([rpm, torque, np.asarray(ratio)]))
    t0 = time.perf_counter()
    r = bcvt.design(target, seed, model="dynamic", n_starts=args.starts, max_steps=30)
    wall = time.perf_counter() - t0
    for k in ("r1", "r2", "r3", "r4", "k_spring"):
        print(f"{k:>9}: seed {float(getattr(seed, k)):8.4f}  design "
              f"{float(getattr(r.params, k)):8.4f}  known {float(getattr(known, k)):8.4f}")
    print(f"RMS error {100 * r.rms_error:.2f} % of the target's range; all constraints hold: "
          f"{r.feasible}; binding: {', '.join(r.binding) or 'none'}")
    print(f"benchmark: 5 free parameters, {rpm.size} target points, {args.starts} starts: "
          f"{wall:.1f} s wall, {r.steps} iterations (compile included)")
    bcvt.save_params(out, r.params, design={"rms_error_of_range": r.rms_error,
                                            "steps": r.steps})
    save_figure(bcvt.design_figure(target, r.achieved, r.params, seed), out.with_suffix(".png"))
    print(f"wrote {out} and its figure")


if __name__ == "__main__":
    main()
