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


@pytest.mark.parametrize("units", [2, 4])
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
    monkeypatch.setattr(solve_mod, "solver", lambda *args: Rodas4())
    dense = np.asarray(jax.jit(jax.vmap(run))(*points))
    np.testing.assert_allclose(block, dense, rtol=2e-9, atol=1e-12)




@pytest.mark.slow
@pytest.mark.parametrize("units", [1, 4])
def test_settled_grid_block_elimination_equals_dense(units):
    """The settled seed grid (36 points): from each point's orbit, one revolution
    at the default tolerances with the dense LU, its accepted steps recorded; the
    same steps replayed with the block solve and with the dense one give the same
    end state and output advance to 1e-10 relative (measured 9e-13 at one unit, 5e-13
    at four). (Two adaptive runs differ by
    up to 2.3e-7, the tolerance: an accept/reject decision or a step size moved
    by the last bit moves the result by a local error.)"""
    from bcvt_jax._solve.integrate import Config, _diffeqsolve
    from bcvt_jax._solve.linear import Arrowhead
    from bcvt_jax._solve.orbit import settle

    p = bcvt.Params(n_units=units)
    o = solve_mod.Options()
    rpm, torque = (a.ravel() for a in np.meshgrid(np.arange(200.0, 601.0, 50.0),
                                                   [0.0, 2.5, 5.0, 7.0], indexing="ij"))
    dense, block = (Config(solve_mod._TERM, s, o.rtol, o.atol, o.max_steps, 2000)
                    for s in (Rodas4(), Rodas4(linear=Arrowhead(p.n_units))))

    def replay(cfg, args, y0, step_t, n):
        def body(k, y):
            t0 = jnp.where(k == 0, 0.0, step_t[k - 1])
            y1 = cfg.solver.step(cfg.term, t0, step_t[k], y, args, None, False)[0]
            return jnp.where(k < n, y1, y)
        return jax.lax.fori_loop(0, step_t.size, body, y0)

    def point(r, b):
        pp, drive = solve_mod.operating_point(p, r, b)
        _, y0, ratio, result = settle(pp, drive, o)
        T = solve_mod.period(drive)
        sol, bad = _diffeqsolve(dense, (pp, drive), y0, T, (T[None],), 1e-5 * T, steps=True)
        step_t = jnp.where(jnp.isfinite(sol.ts[-1]), sol.ts[-1], T)
        n = sol.stats["num_accepted_steps"]
        ends = [replay(cfg, (pp, drive), y0, step_t, n) for cfg in (block, dense)]
        return sol.ys[0][-1], *ends, ratio, ~bad & (result == bcvt.RESULTS.successful)

    adaptive, by_block, by_dense, ratio, ok = jax.jit(jax.vmap(point))(rpm, torque)
    assert np.all(ok)
    scale = 1 + np.abs(np.asarray(by_dense))
    np.testing.assert_allclose(by_dense, adaptive, rtol=0, atol=1e-12)  # the replay is the run
    rel = np.max(np.abs(np.asarray(by_block) - by_dense) / scale)
    print(f"{units} units: block against dense, largest relative difference {rel:.1e}")
    assert rel < 1e-10
    # the settled ratio, from the package's own adaptive run: within its tolerance
    advance = np.asarray(by_block)[:, 2 * units] / (2 * np.pi)  # the output's angle [rev]
    np.testing.assert_allclose(advance, ratio, rtol=1e-6)
