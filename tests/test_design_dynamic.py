"""Design optimisation with the dynamic model (steady-state orbits)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from reference.differences import derivative_and_differences

import bcvt_jax as bcvt
from bcvt_jax import Options
from bcvt_jax._optimise.design import (
    Constraints,
    Target,
    _Problem,
    _residuals_and_ratio,
    design,
    model_speed_ratio,
)
from bcvt_jax._optimise.freeparams import free_set

SEED = bcvt.Params()
KNOWN = SEED.replace(r2=0.032 * 1.2, k_spring=24.07 * 1.3)
FREE = ("r1", "r2", "r3", "r4", "k_spring")


def _target(p, rpm, torque, options=Options()):
    pts = Target(rpm=jnp.asarray(rpm, float), brake_torque=jnp.asarray(torque, float),
                 speed_ratio=jnp.zeros(len(rpm)))
    return Target(rpm=pts.rpm, brake_torque=pts.brake_torque,
                  speed_ratio=model_speed_ratio(p, pts, "dynamic", options))


def test_dynamic_objective_jacobian_matches_finite_differences():
    """Forward-mode Jacobian of the design residuals (implicit-function tangents
    of the periodic orbits) against central differences combined by Richardson
    extrapolation, tight solver tolerances."""
    tight = Options(rtol=1e-9, atol=1e-8, newton_tol=1e-13)
    target = _target(KNOWN, [250.0, 350.0], [2.5, 5.0], tight)
    fs = free_set(FREE, SEED, Constraints().bounds())
    pb = _Problem(fs=fs, start=SEED, target=target, y_start=fs.to_y(SEED),
                  weight=jnp.asarray(1e4), scale=jnp.asarray(0.03), constraints=Constraints(),
                  model="dynamic", options=tight)
    y = fs.to_y(SEED)
    err = lambda v: _residuals_and_ratio(v, pb)[0][:2]  # noqa: E731  (the speed-ratio part)
    jac, fd = derivative_and_differences(jax.jacfwd(err), err, y, np.full(y.size, 5e-3))
    big = np.abs(fd) > 1e-3 * np.abs(fd).max()
    np.testing.assert_allclose(jac[big], fd[big], rtol=1e-4)


@pytest.mark.slow
def test_recovers_a_known_design_with_the_dynamic_model():
    """The issue's acceptance case: target from a known design (crank +20 %,
    spring +30 %) at 200-400 rpm x 2.5-7 N m, started from the seed."""
    rpm, torque = (a.ravel() for a in np.meshgrid([200.0, 300.0, 400.0], [2.5, 5.0, 7.0]))
    target = _target(KNOWN, rpm, torque)
    r = design(target, SEED, model="dynamic", n_starts=2, max_steps=30, progress=False)
    assert r.feasible and all(v >= 0 for v in r.margins.values())
    assert r.rms_error < 0.02
