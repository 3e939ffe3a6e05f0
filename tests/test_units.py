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


@pytest.mark.parametrize("units", [pytest.param(2, marks=pytest.mark.slow), 4])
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
    # the replay is the run, to rounding (measured 3e-13 relative on one CPU: XLA fuses
    # the loop's arithmetic differently from the adaptive solver's)
    np.testing.assert_allclose(by_dense, adaptive, rtol=1e-12, atol=1e-12)
    rel = np.max(np.abs(np.asarray(by_block) - by_dense) / scale)
    print(f"{units} units: block against dense, largest relative difference {rel:.1e}")
    assert rel < 1e-10
    # the settled ratio, from the package's own adaptive run: within its tolerance
    advance = np.asarray(by_block)[:, 2 * units] / (2 * np.pi)  # the output's angle [rev]
    np.testing.assert_allclose(advance, ratio, rtol=1e-6)


def test_a_turn_of_one_units_pitch_relabels_the_units():
    """The symmetry the orbit search uses (``cycle_map`` over ``1 / n`` revolution,
    the units relabelled): with three units, three maps over a third of a
    revolution are one revolution's map, from states off the orbit, at 450 rpm
    loaded and at 250 rpm unloaded (tight tolerances; measured 6e-11 and 2e-10
    relative). Handing unit i's state to unit i - 1 instead, or not relabelling,
    misses by more than 1."""
    from bcvt_jax._solve.orbit import cycle_map

    p = bcvt.Params(n_units=3)
    fn = jax.jit(lambda z, r, b, revs: cycle_map(z, *solve_mod.operating_point(p, r, b), TIGHT,
                                                 revolutions=revs)[0])
    for rpm, torque, z in ((450.0, 5.0, [0.1, -0.05, 0.2, 3.0, -2.0, 1.0, 4.0]),
                           (250.0, 0.0, [0.0, 0.02, -0.03, 0.5, 0.0, -0.5, 1.0])):
        z = jnp.asarray(z)
        thirds = z
        for _ in range(3):
            thirds = fn(thirds, rpm, torque, 1.0 / 3.0)
        whole = fn(z, rpm, torque, 1.0)
        rel = np.max(np.abs(np.asarray(thirds - whole)) / (1 + np.abs(np.asarray(whole))))
        print(f"{rpm} rpm / {torque} N m: three thirds against one revolution {rel:.1e}")
        assert rel < 1e-7


def _settled(units, rpm, torque, motor=False):
    """Jitted ``(orbit, speed ratio, d ratio / d k_spring)`` at one point, traced
    afresh (not the package's cached programs)."""
    from bcvt_jax._solve.orbit import settle

    o = solve_mod.Options(motor=motor)

    def ratio(k):
        p, drive = solve_mod.operating_point(bcvt.Params(n_units=units, k_spring=k), rpm, torque,
                                             motor=motor)
        orb, _, r, _ = settle(p, drive, o)
        return r, orb

    if motor:
        return jax.jit(lambda k: (*ratio(k)[::-1], jnp.nan))(25.0)
    (r, orb), g = jax.jit(jax.value_and_grad(ratio, has_aux=True))(25.0)
    return orb, r, g


@pytest.mark.slow
@pytest.mark.parametrize("motor", [False, True], ids=["prescribed", "motor"])
def test_symmetric_orbit_is_the_revolution_maps(motor, monkeypatch):
    """Three units, 450 rpm / 5 N m: the orbit found on the map over a third of a
    revolution (the units relabelled) is the one found on the whole revolution's
    map (the search as it was before the symmetry was used): the state, the
    largest multiplier (from the third's matrix cubed), the speed ratio and, with
    the prescribed drive, its derivative in k_spring by the implicit function
    theorem on either map. Measured: state 2e-8 and 4e-8 relative (prescribed,
    motor), multiplier 1e-7 and 5e-8, ratio 3e-10 and 2e-9, derivative 6e-6."""
    from bcvt_jax._solve import orbit as orbit_mod

    sym = _settled(3, 450.0, 5.0, motor)
    monkeypatch.setattr(orbit_mod, "symmetric", lambda p, d: jnp.asarray(False))
    whole = _settled(3, 450.0, 5.0, motor)
    assert float(sym[0].span) == pytest.approx(1 / 3) and float(whole[0].span) == 1.0
    x, x1 = np.asarray(sym[0].x), np.asarray(whole[0].x)
    dx = np.max(np.abs(x - x1) / (1 + np.abs(x1)))
    dm = abs(float(sym[0].multiplier) - float(whole[0].multiplier))
    dr = abs(float(sym[1]) / float(whole[1]) - 1)
    dg = abs(float(sym[2]) / float(whole[2]) - 1) if not motor else 0.0
    print(f"state {dx:.1e}, multiplier {dm:.1e}, ratio {dr:.1e}, derivative {dg:.1e}")
    assert dx < 1e-4 and dm < 1e-4 and dr < 1e-6 and dg < 1e-4


@pytest.mark.slow
def test_no_stable_symmetric_orbit_searches_the_whole_revolution(monkeypatch):
    """Where the map over ``1 / n`` revolution gives no stable orbit, the search
    starts again on the whole revolution's: here the symmetric orbit is made to
    look unstable (its Floquet matrix doubled), and the search returns the orbit of
    the revolution map, stable, with more exact Jacobians (three units)."""
    from bcvt_jax._solve import orbit as orbit_mod

    sym = _settled(3, 450.0, 5.0)
    true = orbit_mod.period_matrix
    monkeypatch.setattr(orbit_mod, "period_matrix", lambda p, d, z, jac, span: jnp.where(
        span < 1, 2.0, 1.0) * true(p, d, z, jac, span))
    after = _settled(3, 450.0, 5.0)
    assert float(after[0].span) == 1.0 and int(after[0].revolutions) == 1
    assert int(after[0].newton_steps) > int(sym[0].newton_steps)
    assert float(after[0].multiplier) == pytest.approx(float(sym[0].multiplier), abs=1e-4)
    assert float(after[1]) == pytest.approx(float(sym[1]), rel=1e-6)
