"""The baseline a Python user would write: the smoothed model in numpy + scipy.

The SAME smoothed-sprag model as ``bcvt_jax._model.dynamics.vector_field`` (docs/model.md
section 2; constant crank speed, unit 0 at crank angle 0 at t = 0), written as
a plain numpy right-hand side and integrated with ``scipy.integrate.solve_ivp``
(LSODA or Radau, finite-difference Jacobian), one operating point after the
other. ``tests/test_baseline_rhs.py`` checks that the right-hand side equals the
JAX one.

State ``y = [ths_0..ths_{n-1}, ws_0..ws_{n-1}, tho, wo]`` [rad, rad/s].

Run ``python benchmarks/baseline_scipy.py`` for the seed grid's speed ratios
after 3 s from rest, with timings.
"""

from __future__ import annotations

import math
import time

import numpy as np
from scipy.integrate import solve_ivp


def _rpm_to_w2(rpm):
    return float(rpm) * 2.0 * math.pi / 60.0


def clevis_np(p: dict, th2):
    """Rigid rocker angle th4 [rad] and k24 = dth4/dth2 [-] at crank angles ``th2``."""
    r1, r2, r3, r4 = p["r1"], p["r2"], p["r3"], p["r4"]
    dx = r2 * np.cos(th2) - r1
    dy = r2 * np.sin(th2)
    s2 = dx * dx + dy * dy
    phi = np.pi + np.arctan2(-dy, -dx)
    th4 = phi - np.arccos((r4 * r4 + s2 - r3 * r3) / (2.0 * r4 * np.sqrt(s2)))
    th3 = np.arctan2(r4 * np.sin(th4) - r2 * np.sin(th2),
                     r1 + r4 * np.cos(th4) - r2 * np.cos(th2))
    k24 = r2 * np.sin(th2 - th3) / (r4 * np.sin(th4 - th3))
    return th4, k24


def _ramp(x, eps):
    return eps * np.logaddexp(0.0, x / eps)


def _spring(p: dict, deflection, rate):
    """Linear spring, or the tabulated odd curve extended linearly; plus damping."""
    d, tq = p.get("spring_deflection"), p.get("spring_torque")
    if d is None:
        elastic = p["k_spring"] * deflection
    else:
        d, tq = np.asarray(d, dtype=float), np.asarray(tq, dtype=float)
        a = np.abs(deflection)
        slope = (tq[-1] - tq[-2]) / (d[-1] - d[-2])
        elastic = np.sign(deflection) * np.where(
            a > d[-1], tq[-1] + slope * (a - d[-1]), np.interp(a, d, tq))
    return elastic + p["c_spring"] * rate


def rhs_numpy(t, y, p: dict, w2: float, n_units: int):
    """dy/dt [rad/s, rad/s^2] of the smoothed model at crank speed ``w2`` [rad/s]."""
    n = n_units
    ths, ws, wo = y[:n], y[n:2 * n], y[2 * n + 1]
    th4k, k24 = clevis_np(p, w2 * t + 2.0 * np.pi * np.arange(n) / n)
    spring = _spring(p, th4k - ths, k24 * w2 - ws)
    clutch = p["kappa_sprag"] * _ramp(ws - wo, p["sprag_eps"])
    ground = p["kappa_ground"] * _ramp(-wo, p["sprag_eps"])
    brake = (p["brake_torque"] * np.tanh(wo / p["w_reg"]) + p.get("load_viscous", 0.0) * wo
             + p.get("load_fan", 0.0) * wo * abs(wo))
    tau = p["bearing_tau0"] + (p["bearing_tau_sat"] - p["bearing_tau0"]) * min(
        abs(wo) / p["bearing_w_sat"], 1.0)
    bearing = tau * np.tanh(wo / p["w_reg"])
    dws = (spring - clutch) / p["J_sprag"]
    dwo = (clutch.sum() - brake - bearing + ground) / (p["J_out"] + p.get("J_load", 0.0))
    return np.concatenate([ws, dws, [wo, dwo]])


def rest_state_np(p: dict, n_units: int):
    """Housings at rest on unloaded springs, output at rest (t = 0)."""
    th4k, _ = clevis_np(p, 2.0 * np.pi * np.arange(n_units) / n_units)
    return np.concatenate([th4k, np.zeros(n_units + 2)])


def simulate_np(params: dict, rpm: float, brake_torque: float, t_end: float,
                rtol: float = 1e-7, atol: float = 1e-6, method: str = "LSODA"):
    """One run from rest to ``t_end`` [s]; the ``solve_ivp`` result (dense output)."""
    p = dict(params, brake_torque=float(brake_torque))
    n = int(p.get("n_units", 1))
    # Radau's finite-difference Jacobian overflows a harmless internal factor on
    # the output-angle column (nothing depends on tho); keep that quiet.
    with np.errstate(over="ignore"):
        sol = solve_ivp(rhs_numpy, (0.0, float(t_end)), rest_state_np(p, n), method=method,
                        rtol=rtol, atol=atol, args=(p, _rpm_to_w2(rpm), n), dense_output=True)
    if sol.status != 0:
        raise RuntimeError(f"solve_ivp ({method}) failed at {rpm:g} rpm, "
                           f"brake {brake_torque:g} N m: {sol.message}")
    return sol


def speed_ratio_np(sol, rpm: float, n_units: int, cycles: int = 1) -> float:
    """Output over crank rotation across the last ``cycles`` whole crank cycles."""
    t1 = sol.t[-1]
    dt = cycles * 60.0 / float(rpm)
    return float((sol.sol(t1)[2 * n_units] - sol.sol(t1 - dt)[2 * n_units])
                 / (_rpm_to_w2(rpm) * dt))


def baseline_grid(params_dict: dict, rpms, torques, t_end: float, rtol: float = 1e-7,
                  atol: float = 1e-6, method: str = "LSODA", cycles: int = 1,
                  progress: bool = False) -> np.ndarray:
    """Speed ratios, shape (len(rpms), len(torques)), after ``t_end`` [s] from rest.

    Each ratio is measured over the last ``cycles`` whole crank cycles of the run
    (``cycles=1``: ``bcvt_jax.simulate``'s ``window_speed_ratio``); the default
    tolerances are the JAX model's.
    """
    n = int(params_dict.get("n_units", 1))
    out = np.empty((len(rpms), len(torques)))
    for i, rpm in enumerate(rpms):
        for j, tb in enumerate(torques):
            sol = simulate_np(params_dict, rpm, tb, t_end, rtol, atol, method)
            out[i, j] = speed_ratio_np(sol, rpm, n, cycles)
            if progress:
                print(f"  {method} {rpm:6.1f} rpm {tb:4.1f} N m: speed ratio {out[i, j]:.5f}",
                      flush=True)
    return out


def main():
    from bcvt_jax import Params

    p = Params().to_dict()
    rpms = np.arange(200.0, 601.0, 50.0)
    torques = [0.0, 2.5, 5.0, 7.0]
    for method in ("LSODA", "Radau"):
        t0 = time.perf_counter()
        grid = baseline_grid(p, rpms, torques, 3.0, method=method, progress=True)
        print(f"{method}: {time.perf_counter() - t0:.1f} s for {grid.size} points")


if __name__ == "__main__":
    main()
