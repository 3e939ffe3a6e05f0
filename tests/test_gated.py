"""``scaled(f, k, x) = k * f(x)`` with ``f`` skipped at ``k = 0`` (the backstop's and
the base's contact torques): the same values and derivatives as the plain product,
first order forward and reverse, second order over a forward inner derivative, at
``k = 0`` and away from it, and ``f`` not run at ``k = 0`` (counted by a callback that
only a taken branch executes)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bcvt_jax._model.dynamics import base_torque
from bcvt_jax._model.gated import scaled
from bcvt_jax._model.params import Params
from bcvt_jax._model.spring import backstop_torque


def _contact(x):
    d, gap = x
    return 0.01 * jax.nn.softplus((d - gap) / 0.01)


def gated(k, d, gap):
    return scaled(_contact, k, (d, gap))


def plain(k, d, gap):
    return k * _contact((d, gap))


D = jnp.array([0.08, 0.1, 0.13])


@pytest.mark.parametrize("k", [0.0, 150.0])
def test_values_and_derivatives_are_those_of_the_product(k):
    args = (jnp.asarray(k), D, jnp.asarray(0.1))
    np.testing.assert_allclose(gated(*args), plain(*args), rtol=1e-15, atol=0)
    for jac in (jax.jacfwd, jax.jacrev):
        for i in range(3):
            np.testing.assert_allclose(jax.jit(jac(gated, i))(*args), jac(plain, i)(*args),
                                       rtol=1e-14, atol=1e-300)
    # the derivative along the stiffness at 0 is the contact's shape, not 0
    assert np.all(np.asarray(jax.jacfwd(gated, 0)(*args)) > 0)
    # second order over a forward-mode inner derivative (the solver's Jacobians along
    # the state, differentiated by the adjoint or the implicit function theorem):
    # d2/dk dd is the shape's slope at k = 0 too
    for outer, inner in ((jax.jacfwd, jax.jacfwd), (jax.jacrev, jax.jacfwd)):
        got = jax.jit(outer(inner(lambda k, d: jnp.sum(gated(k, d, args[2])), (0, 1)),
                            (0, 1)))(*args[:2])
        want = jax.jit(outer(inner(lambda k, d: jnp.sum(plain(k, d, args[2])), (0, 1)),
                             (0, 1)))(*args[:2])
        for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
            np.testing.assert_allclose(g, w, rtol=1e-13, atol=1e-300)


def test_batched_stiffness():
    k = jnp.array([0.0, 150.0])
    got = jax.vmap(gated, (0, None, None))(k, D, 0.1)
    np.testing.assert_array_equal(got, jax.vmap(plain, (0, None, None))(k, D, 0.1))
    grad = jax.vmap(jax.grad(lambda k: jnp.sum(gated(k, D, 0.1))))(k)
    np.testing.assert_allclose(grad, jnp.sum(_contact((D, 0.1))), rtol=1e-14)


def test_the_shape_is_not_evaluated_at_zero():
    calls = []

    def counted(x):
        jax.debug.callback(lambda: calls.append(1))
        return _contact(x)

    run = jax.jit(lambda k, d: scaled(counted, k, (d, jnp.asarray(0.1))))
    jax.block_until_ready(run(0.0, D))
    assert calls == []
    jax.block_until_ready(run(150.0, D))
    assert calls == [1]
    # nor along the state at k = 0 (the solver's Jacobian), only along k
    jax.block_until_ready(jax.jit(jax.jacfwd(run, 1))(0.0, D))
    assert calls == [1]
    jax.block_until_ready(jax.jit(jax.jacfwd(run, 0))(0.0, D))
    assert len(calls) > 1


def test_the_contact_laws_through_the_gate():
    """The backstop and the base equal their closed forms, with and without."""
    d = jnp.linspace(-0.2, 0.3, 11)
    for k in (0.0, 150.0):
        p = Params(backstop_stiffness=k, base_stiffness=k)
        w = float(p.backstop_width)
        want = k * w * np.log1p(np.exp((np.asarray(d) - float(p.backstop_gap)) / w))
        np.testing.assert_allclose(backstop_torque(p, d), want, rtol=1e-12, atol=1e-300)
        assert np.all(np.asarray(base_torque(p, d)) == 0) == (k == 0)


@pytest.mark.slow
def test_settled_ratio_derivative_along_a_stiffness_from_zero():
    """A fit or design that frees the backstop from 0 sees its effect: the settled
    ratio's derivative along ``backstop_stiffness`` at 0 (the seed deflects past the
    backstop's gap at 5 N m) against central differences. Without the stiffness's
    share of the steps' Jacobians it was 80 % off."""
    import equinox as eqx

    import bcvt_jax as bcvt

    def ratio(k):
        p = eqx.tree_at(lambda q: q.backstop_stiffness, bcvt.Params(), jnp.asarray(k, float))
        return bcvt.steady_speed_ratio(p, 300.0, 5.0, rtol=1e-10, atol=1e-10)

    h = 0.05
    fd = (float(ratio(h)) - float(ratio(-h))) / (2 * h)
    got = float(jax.grad(ratio)(0.0))
    assert fd < 0
    assert abs(got / fd - 1) < 2e-3
