"""Draws docs/bcvt.png, the README's picture: the seed linkage over a crank turn
and its pseudo-static torque-speed-ratio curve. Run: python docs/make_readme_figure.py"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import bcvt_jax as bcvt  # noqa: E402

p = bcvt.Params()
fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4))
for i, th2 in enumerate(np.arange(0, 360, 30)):
    bcvt.draw_linkage(ax0, p, th2, color=plt.cm.twilight(i / 12), alpha=0.7)
ext = bcvt.rocker_extremes(p)
for th2 in (ext.th2_bottom, ext.th2_top):
    bcvt.draw_linkage(ax0, p, np.degrees(float(th2)), color="C3")
ax0.set_title("seed linkage every 30 deg of crank; red: toggle positions")
torque = np.arange(0, 7.01, 0.25)
for n in (1, 2, 4):
    ax1.plot(torque, bcvt.pseudostatic_speed_ratio(p.replace(n_units=n), torque),
             label=f"{n} unit{'s' if n > 1 else ''}")
ax1.set_xlabel("brake torque [N m]")
ax1.set_ylabel("speed ratio (output / crank)")
ax1.set_title("pseudo-static speed ratio")
ax1.grid(alpha=0.3)
ax1.legend()
fig.tight_layout()
fig.savefig(Path(__file__).with_name("bcvt.png"), dpi=90)
