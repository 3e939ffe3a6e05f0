"""Objectives from the dynamic model's settled cycle: efficiency, bearing load and
output ripple, their forward-mode gradients, and a design that raises efficiency."""

import closed_forms as cf
import jax
import jax.numpy as jnp
import numpy as np
from reference.differences import derivative_and_differences

import bcvt_jax as bcvt
from bcvt_jax import Options
from bcvt_jax._optimise.design import Constraints, Target, model_speed_ratio
from bcvt_jax._optimise.freeparams import free_set
from bcvt_jax._optimise.objectives import (
    bearing_load_max,
    efficiency,
    output_ripple,
    settled_cycles,
)

SEED = bcvt.Params()
KNOWN = SEED.replace(r2=0.032 * 1.2, k_spring=24.07 * 1.3)


def _points(rpm, torque):
    return Target(rpm=jnp.asarray(rpm, float), brake_torque=jnp.asarray(torque, float),
                  speed_ratio=jnp.zeros(len(rpm)))


def test_gradients_of_the_cycle_objectives_match_central_differences():
    """Two units (so that the output ripple is that of overlapping strokes), one
    point, three free values: the forward-mode Jacobian of efficiency, peak bearing
    load and output ripple against central differences combined by Richardson
    extrapolation, tight solver tolerances."""
    tight = Options(rtol=1e-9, atol=1e-8, newton_tol=1e-13)
    start = KNOWN.replace(n_units=2)
    pts = _points([300.0], [5.0])
    fs = free_set(("r2", "r4", "k_spring"), start, Constraints().bounds())

    def objectives(y):
        p = fs.to_params(start, y)
        c = settled_cycles(p, pts, tight)
        return jnp.stack([efficiency(p, pts, c), bearing_load_max(p, pts, c),
                          output_ripple(p, pts, c)])

    y = fs.to_y(start)
    jac, fd = derivative_and_differences(jax.jacfwd(objectives), objectives, y,
                                         np.full(y.size, 2e-3))
    err = np.abs(jac - fd) / np.abs(fd).max(axis=1, keepdims=True)
    print("relative error of each objective's gradient (of its largest entry):",
          err.max(axis=1))
    assert np.all(err < 1e-3), err
