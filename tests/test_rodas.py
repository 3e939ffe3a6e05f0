"""The Rosenbrock solver on its own: order on a stiff linear problem with a
closed-form solution, dense output, the unrolled pivoted LU, and the step's
block elimination over sprag units against a dense solve."""

import diffrax as dfx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcvt_jax import Params
from bcvt_jax._model.dynamics import (
    WORK_INTEGRALS,
    make_drive,
    rest_state,
    vector_field,
    vector_field_with_work,
)
from bcvt_jax._solve import linear
from bcvt_jax._solve.linear import Arrowhead, Dense, WithIntegrals, lu_factor, lu_solve
from bcvt_jax._solve.rodas import Rodas4

# y' = A y + g(t): eigenvalues -1 and -1e4 (stiff), forced; exact solution known
_A = jnp.array([[-1.0, 0.0], [1e4 - 1.0, -1e4]])


def _exact(t):
    return jnp.stack([jnp.cos(t), jnp.cos(t)])


def _forcing(t):
    # chosen so that y = (cos t, cos t) solves y' = A y + g
    return -jnp.stack([jnp.sin(t), jnp.sin(t)]) - _A @ _exact(t)


def _vf(t, y, args):
    return _A @ y + _forcing(t)


def _solve(n_steps, ts):
    # the step as an array and one step limit: one compiled solve for every step count
    sol = dfx.diffeqsolve(
        dfx.ODETerm(_vf), Rodas4(), 0.0, 2.0, jnp.asarray(2.0 / n_steps), jnp.array([1.0, 1.0]),
        saveat=dfx.SaveAt(ts=ts), stepsize_controller=dfx.ConstantStepSize(), max_steps=100,
    )
    return sol.ys


def test_fourth_order_on_a_stiff_linear_problem():
    ts = jnp.array([2.0])
    errs = [float(jnp.max(jnp.abs(_solve(n, ts)[-1] - _exact(2.0)))) for n in (20, 40, 80)]
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    # stiffly accurate and L-stable: full order despite h * 1e4 >> 1
    assert np.all(orders > 3.6), (errs, orders)
    assert errs[-1] < 1e-7


def test_dense_output_between_steps_is_accurate():
    ts = jnp.linspace(0.013, 1.987, 37)  # never on a step boundary
    ys = _solve(80, ts)
    assert float(jnp.max(jnp.abs(ys - jax.vmap(_exact)(ts)))) < 1e-6


def test_adaptive_steps_meet_the_tolerance():
    sol = dfx.diffeqsolve(
        dfx.ODETerm(_vf), Rodas4(), 0.0, 2.0, 1e-3, jnp.array([1.0, 1.0]),
        saveat=dfx.SaveAt(t1=True),
        stepsize_controller=dfx.PIDController(rtol=1e-8, atol=1e-8),
    )
    assert float(jnp.max(jnp.abs(sol.ys[-1] - _exact(2.0)))) < 1e-6
    assert int(sol.stats["num_steps"]) < 400


@pytest.mark.parametrize("n", [1, 2, 4, 6])
def test_unrolled_lu_solves_like_numpy(n):
    rng = np.random.default_rng(n)
    a = rng.normal(size=(50, n, n))
    if n > 1:
        a[:10, 0, 0] = 0.0  # needs a row exchange
        a[10:20] = np.triu(a[10:20])[:, ::-1]  # anti-triangular: pivots on every column
    b = rng.normal(size=(50, n))
    x = jax.vmap(lambda m, r: lu_solve(lu_factor(m), r))(jnp.asarray(a), jnp.asarray(b))
    want = np.linalg.solve(a, b[..., None])[..., 0]
    np.testing.assert_allclose(np.asarray(x), want, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("n", [4, 6, 8, 10])
def test_step_solve_is_the_same_on_both_sides_of_the_unroll_limit(n, monkeypatch):
    """The dense step solve (unrolled up to UNROLL_MAX states, LAPACK beyond)
    gives the same answer either way, so the limit changes speed, not results."""
    rng = np.random.default_rng(n)
    a = jnp.asarray(rng.normal(size=(20, n, n)) + 3 * np.eye(n))
    b = jnp.asarray(rng.normal(size=(20, n)))
    got = {}
    for limit in (0, 100):  # LAPACK everywhere, unrolled everywhere
        monkeypatch.setattr(linear, "UNROLL_MAX", limit)
        got[limit] = np.asarray(jax.vmap(lambda m, r: Dense().solver(-m, 0.0)(r))(a, b))
    np.testing.assert_allclose(got[0], got[100], rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(got[0], np.linalg.solve(a, b[..., None])[..., 0], rtol=1e-10)


@pytest.mark.parametrize("units, border", [(1, 2), (3, 2), (4, 2), (8, 3), (32, 2)])
def test_block_jacobian_and_elimination_equal_a_dense_solve(units, border):
    """Random arrowhead matrices M (2 x 2 unit blocks, coupled through the border),
    well and badly scaled: the pieces read off ``y -> M y`` by the colored passes
    solve ``(s I - M) x = b`` as numpy's pivoted LU does."""
    rng = np.random.default_rng(units)
    n = 2 * units + border
    mask = np.zeros((n, n), bool)
    for i in range(units):
        idx = [i, units + i]
        mask[np.ix_(idx, idx)] = True
    mask[2 * units:, :] = mask[:, 2 * units:] = True
    m = rng.normal(size=(20, n, n)) * mask - 4 * np.eye(n)
    m[10:] *= np.logspace(-6, 6, n)[None, :]  # columns over twelve decades
    b = rng.normal(size=(20, n))
    s = 1e3
    arrow = Arrowhead(units, border)

    def solve(mat, rhs):
        return arrow.solver(arrow.jacobian(lambda y: mat @ y, rhs), s)(rhs)

    x = jax.vmap(solve)(jnp.asarray(m), jnp.asarray(b))
    want = np.linalg.solve(s * np.eye(n) - m, b[..., None])[..., 0]
    np.testing.assert_allclose(np.asarray(x), want, rtol=1e-10, atol=0)


@pytest.mark.parametrize("units", [1, 3, 4])
def test_the_model_jacobian_is_an_arrowhead(units):
    """The block Jacobian reads only the pattern's entries: the model must have no
    others (units couple only through the output shaft), at any state; there the
    block step solve equals the dense one."""
    p = Params(n_units=units, brake_torque=2.5)
    drive = make_drive(350.0)
    rng = np.random.default_rng(units)
    f = lambda v: vector_field(0.37, v, (p, drive))  # noqa: E731
    arrow = Arrowhead(units)
    # compiled once for the five states (op by op, each took seconds)
    jacobian = jax.jit(jax.jacfwd(f))
    solves = jax.jit(lambda y, r: [m.solver(m.jacobian(f, y), 4e3)(r) for m in (arrow, Dense())])
    for _ in range(5):
        y = rest_state(p, drive) + jnp.asarray(rng.normal(size=2 * units + 2))
        jac = np.asarray(jacobian(y))
        outside = jac.copy()
        for i in range(units):
            outside[np.ix_([i, units + i], [i, units + i])] = 0.0
        outside[2 * units:, :] = outside[:, 2 * units:] = 0.0
        assert np.all(outside == 0.0)
        r = jnp.asarray(rng.normal(size=jac.shape[0]))
        got, want = solves(y, r)
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-12, atol=0)


@pytest.mark.parametrize("units", [1, 3])
def test_the_work_integrals_solve_by_substitution(units):
    """With the work integrals appended to the state (crank, load, dissipated), the model's
    Jacobian has no entries in their columns (nothing depends on them), and the
    step solve that substitutes them after the state's own equals numpy's solve of
    the whole (s I - J) to rounding, at random states."""
    p = Params(n_units=units, brake_torque=2.5)
    drive = make_drive(350.0)
    rng = np.random.default_rng(units)
    f = lambda v: vector_field_with_work(0.37, v, (p, drive))  # noqa: E731
    inner = Dense() if units == 1 else Arrowhead(units)
    k = WORK_INTEGRALS
    linear = WithIntegrals(inner, k)
    jacobian = jax.jit(jax.jacfwd(f))
    solve = jax.jit(lambda y, r: linear.solver(linear.jacobian(f, y), 4e3)(r))
    for _ in range(3):
        y = jnp.concatenate([rest_state(p, drive) + jnp.asarray(rng.normal(size=2 * units + 2)),
                             jnp.asarray(rng.normal(size=k))])
        jac = np.asarray(jacobian(y))
        assert np.all(jac[:, -k:] == 0.0)
        assert np.all(np.abs(jac[-k:, :-k]).sum(axis=1) > 0)  # the powers depend on the state
        r = rng.normal(size=y.size)
        got = solve(y, jnp.asarray(r))
        want = np.linalg.solve(4e3 * np.eye(y.size) - jac, r)
        np.testing.assert_allclose(np.asarray(got), want, rtol=1e-12, atol=0)
