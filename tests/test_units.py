"""Several sprag units on one shaft: the step's block elimination against the
dense solve (two and four units against the event-driven reference, settled and
transient over the seed grid: tests/test_reference_grid.py)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bcvt_jax as bcvt
from bcvt_jax._model.dynamics import rest_state
from bcvt_jax._solve import solve as solve_mod
from bcvt_jax._solve.rodas import Rodas4

TIGHT = solve_mod.Options(rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("units", [3, 4])
def test_block_elimination_takes_the_dense_solves_steps(units, monkeypatch):
    """Two revolutions from rest at tight tolerances, loaded and unloaded: the
    block solve changes the arithmetic, not the method, so the states agree with
    the dense LU's to rounding amplified by the run (measured: 4e-10 relative)."""
    p = bcvt.Params(n_units=units)

    def run(rpm, torque):
        pp, drive = solve_mod.operating_point(p, rpm, torque)
        t1 = 2 * solve_mod.period(drive)
        ys, _ = solve_mod.solve(pp, drive, rest_state(pp, drive), t1, t1[None], TIGHT)
        return ys[-1]

    points = (jnp.array([250.0, 450.0]), jnp.array([0.0, 5.0]))
    block = np.asarray(jax.jit(jax.vmap(run))(*points))
    monkeypatch.setattr(solve_mod, "solver", lambda p: Rodas4())
    dense = np.asarray(jax.jit(jax.vmap(run))(*points))
    np.testing.assert_allclose(block, dense, rtol=2e-9, atol=1e-12)

