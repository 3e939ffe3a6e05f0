"""The scipy baseline (benchmarks/baseline_scipy.py) integrates the same vector
field as the JAX model: its numpy right-hand side equals
``bcvt_jax._model.dynamics.vector_field`` at random states, and its scipy solve
agrees with the package's own integrator."""

import importlib.util
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import bcvt_jax as bcvt
from bcvt_jax import Params

_spec = importlib.util.spec_from_file_location(
    "baseline_scipy", Path(__file__).parents[1] / "benchmarks" / "baseline_scipy.py")
baseline = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(baseline)


def _random_states(rng, p, n, count):
    """Around the clevis, with speeds on and off every smoothed corner (clutch
    ramps of width sprag_eps, brake/bearing tanh of width w_reg)."""
    eps, reg = p["sprag_eps"], p["w_reg"]
    ths = baseline.rest_state_np(p, n)[:n] + rng.normal(0.0, 0.2, (count, n))
    wo = rng.choice([3 * eps, 3 * reg, 6.0], count) * rng.normal(0.0, 1.0, count)
    wo[wo > 3 * reg] += 3.0
    ws = wo[:, None] + rng.choice([3 * eps, 10.0], (count, n)) * rng.normal(0.0, 1.0, (count, n))
    tho = rng.normal(0.0, 10.0, count)
    return np.concatenate([ths, ws, tho[:, None], wo[:, None]], axis=1)


@pytest.mark.parametrize("n_units, curve, loads", [(1, False, False), (4, False, True),
                                                   (1, True, False)])
def test_numpy_rhs_equals_jax_vector_field(n_units, curve, loads):
    import bcvt_jax._model.dynamics as dynamics
    rng = np.random.default_rng(7 + n_units)
    params = Params(n_units=n_units, brake_torque=3.3)
    if loads:  # a viscous and a fan load, and the driven machine's inertia
        params = params.replace(load_viscous=0.02, load_fan=3e-4, J_load=0.002)
    if curve:
        params = params.replace(spring_deflection=[0.0, 0.1, 0.3], spring_torque=[0.0, 2.0, 9.0])
    p = params.to_dict()
    for rpm in (200.0, 575.0):
        drive = dynamics.make_drive(rpm)
        w2 = rpm * 2 * np.pi / 60
        ys = _random_states(rng, p, n_units, 60)
        ts = rng.uniform(0.0, 2.0, len(ys))
        for t, y in zip(ts, ys):
            want = np.asarray(dynamics.vector_field(t, y, (params, drive)))
            got = baseline.rhs_numpy(t, y, p, w2, n_units)
            np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-6)  # terms reach 1e7 rad/s^2
    # and the same initial state
    np.testing.assert_allclose(baseline.rest_state_np(p, n_units),
                               np.asarray(dynamics.rest_state(params, dynamics.make_drive(300.0))),
                               rtol=0, atol=1e-14)


def test_baseline_grid_against_the_jax_solver():
    """The baseline (scipy's LSODA) and ``bcvt_jax.simulate`` (the package's Rodas4,
    its step control and dense output) integrate the same field (the test above)
    from rest; the speed ratio over the last whole crank cycle of the run,
    ``window_speed_ratio``, against ``baseline_grid``'s over the same cycle.

    Tight tolerances on both, so what is left is the integrators' error: measured
    8.7e-9 and 3.2e-9 relative (unloaded, 5 N m); 10x. For scale: k_spring 0.1 %
    stiffer moves these ratios 1.5e-3 and 3.4e-4."""
    p = Params()
    rpm, cycles = 450.0, 3
    t_end = cycles * 60.0 / rpm
    base = baseline.baseline_grid(p.to_dict(), rpms=[rpm], torques=[0.0, 5.0], t_end=t_end,
                                  rtol=1e-10, atol=1e-10, method="LSODA")[0]
    assert base[1] < base[0]  # the load lowers the ratio
    # a hair past the third cycle's end, so that its window is that cycle
    sim = bcvt.simulate(p, rpm, jnp.array([0.0, 5.0]), duration=t_end * (1 + 1e-9),
                        n_samples=2, steady=False, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(np.asarray(sim.window_speed_ratio), base, rtol=1e-7)
