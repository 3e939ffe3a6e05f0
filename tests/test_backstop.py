"""The beam's backstop: its contact law, the spring's inverse with it, and the
settled ratio's gradient through it is in tests/test_base.py, with the base's (the
dynamic model against the event-driven reference with the backstop:
tests/test_reference_grid.py)."""

import jax
import jax.numpy as jnp
import numpy as np

from bcvt_jax import Params, pseudostatic_speed_ratio
from bcvt_jax._model.spring import spring_deflection, spring_torque

BACKSTOP = dict(backstop_stiffness=150.0, backstop_gap=0.1, backstop_width=0.005)


def test_backstop_is_one_sided_and_stiffens_by_its_stiffness():
    """Away from the backstop (negative deflection, or well short of the gap) the
    spring is the beam alone; well past the gap its rate is k_spring +
    backstop_stiffness; and the torque is smooth and rising across the gap."""
    p, beam = Params(**BACKSTOP), Params()
    slope = jax.vmap(jax.grad(lambda d: spring_torque(p, d)))
    d = jnp.array([-0.3, -0.05, 0.0, 0.1 - 20 * 0.005, 0.1 + 20 * 0.005, 0.4])
    np.testing.assert_allclose(slope(d)[:4], 24.07, rtol=1e-7)
    np.testing.assert_allclose(slope(d)[4:], 24.07 + 150.0, rtol=1e-7)
    np.testing.assert_allclose(spring_torque(p, d[:2]), spring_torque(beam, d[:2]), rtol=1e-12)
    fine = jnp.linspace(0.05, 0.15, 2001)
    assert np.all(np.diff(np.asarray(slope(fine))) >= 0)  # convex: no corner, no dip


def test_inverse_with_the_backstop():
    """spring_deflection inverts the spring with its backstop, linear or tabulated
    beam, over the torques of the seed's range; the pseudo-static ratio follows:
    with the backstop the spring deflects less, so the ratio falls less."""
    torque = jnp.linspace(0.0, 10.0, 41)
    curve = dict(spring_deflection=[0.0, 0.05, 0.2], spring_torque=[0.0, 1.2, 3.0])
    for p in (Params(**BACKSTOP), Params(**BACKSTOP, **curve)):
        np.testing.assert_allclose(spring_torque(p, spring_deflection(p, torque)), torque,
                                   rtol=1e-12, atol=1e-12)
    stiff = np.asarray(pseudostatic_speed_ratio(Params(**BACKSTOP), 7.0))
    soft = np.asarray(pseudostatic_speed_ratio(Params(), 7.0))
    assert stiff > soft
