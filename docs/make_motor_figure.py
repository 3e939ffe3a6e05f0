"""Draws docs/motor.png and docs/motor.csv: the seed rig driven by its DC motor at
350 rpm / 2.5 N m (crank-speed ripple, current, efficiency) and idling (full duty,
the output locked by a 50 N m brake). Run: python docs/make_motor_figure.py"""

import csv
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402

import bcvt_jax as bcvt  # noqa: E402

here = Path(__file__).parent
p = bcvt.Params()
rig = bcvt.simulate(p, 350.0, 2.5, duration=0.2, n_samples=2, motor=True)
idle = bcvt.simulate(p, 2045.0, 50.0, duration=0.2, n_samples=2, motor=True, duty=1.0)
start = bcvt.run_trace(p, 2045.0, 50.0, np.linspace(0.0, 3.0, 601), motor=True, duty=1.0)
bcvt.save_figure(bcvt.motor_figure(p, rig, start), here / "motor.png")
names = ["crank_rpm", "brake_torque", "duty", "speed_ratio", "crank_speed_ripple",
         "motor_current_mean", "motor_current_max", "electrical_power", "input_power",
         "output_power", "motor_efficiency", "efficiency", "overall_efficiency"]
with open(here / "motor.csv", "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["case"] + names)
    for case, s in (("rig 350 rpm / 2.5 N m", rig), ("idling, duty 1, brake 50 N m", idle)):
        w.writerow([case] + [f"{float(getattr(s, n)):.6g}" for n in names])
print((here / "motor.csv").read_text())
