"""Several sprag units on one shaft: the step's block elimination against the
dense solve, and the settled ratio against the event-driven reference."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from reference.hard_switching import simulate_hard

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


def test_four_units_settle_where_the_reference_does():
    """Loaded, four units at 90 degrees: the settled ratio within 0.1 % of the
    event-driven ideal-clutch reference after 20 s (settled to 1e-5 there)."""
    p = bcvt.Params(n_units=4)
    got = np.asarray(bcvt.steady_speed_ratio(p, 300.0, 2.5))
    ref = simulate_hard(p.to_dict(), 300.0, 2.5, 20.0, n_units=4, rtol=1e-8, atol=1e-10)
    late = ref.cycle_speed_ratios()[-20:]
    assert np.ptp(late) < 1e-5
    assert float(got) == pytest.approx(late.mean(), rel=1e-3)
