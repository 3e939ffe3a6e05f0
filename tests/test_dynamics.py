"""Force laws and vector field of the dynamic model (no ODE solves: fast)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bcvt_jax as bcvt
from bcvt_jax import Params, fourbar, rocker_angle, spring_torque
from bcvt_jax._model.dynamics import (
    bearing_drag,
    clevis,
    make_drive,
    output_load,
    ramp,
    rest_state,
    torques,
    unit_phases,
    vector_field,
    vector_field_with_work,
)


def test_ramp_is_a_soft_max():
    eps = 1e-3
    x = np.array([-1.0, -0.05, 0.0, 0.05, 1.0])
    r = np.asarray(ramp(x, eps))
    np.testing.assert_allclose(r[[0, 1]], 0.0, atol=1e-20)  # overrunning: nothing
    np.testing.assert_allclose(r[[3, 4]], x[[3, 4]], rtol=1e-12)  # engaged: linear
    assert r[2] == pytest.approx(eps * np.log(2.0))  # the rounded corner
    assert np.all(np.isfinite(np.asarray(jax.vmap(jax.grad(lambda v: ramp(v, eps)))(x))))


def test_bearing_drag_follows_the_seed_table():
    p = Params()
    w = np.array([1.0, 4.0, 8.0, 20.0])
    got = np.asarray(bearing_drag(p, w))
    want = [0.09 + (0.1787 - 0.09) * 1 / 8, 0.09 + (0.1787 - 0.09) * 0.5, 0.1787, 0.1787]
    np.testing.assert_allclose(got, want, rtol=1e-9)
    np.testing.assert_allclose(np.asarray(bearing_drag(p, -w)), -np.asarray(want), rtol=1e-9)
    assert float(bearing_drag(p, 0.0)) == 0.0  # regularised Coulomb: no torque at rest
    assert float(output_load(p.replace(brake_torque=5.0), 2.0)) == pytest.approx(5.0)
    assert float(output_load(p.replace(brake_torque=5.0), -2.0)) == pytest.approx(-5.0)


def test_output_load_adds_viscous_and_fan_terms():
    p = Params(brake_torque=1.5, load_viscous=0.02, load_fan=3e-4)
    for w in (-30.0, 0.5, 12.0):
        want = 1.5 * np.tanh(w / 1e-3) + 0.02 * w + 3e-4 * w * abs(w)
        assert float(output_load(p, w)) == pytest.approx(want, rel=1e-12)
    assert float(output_load(p.replace(brake_torque=0.0), 0.0)) == 0.0


def test_tabulated_spring_is_odd_and_extends_linearly():
    p = Params(spring_deflection=[0.0, 0.1, 0.3], spring_torque=[0.0, 2.0, 9.0])
    d = np.array([0.05, 0.2, 0.5])
    got = np.asarray(spring_torque(p, d, 0.0))
    np.testing.assert_allclose(got, [1.0, 5.5, 9.0 + 35.0 * 0.2], rtol=1e-12)
    np.testing.assert_allclose(np.asarray(spring_torque(p, -d, 0.0)), -got, rtol=1e-12)
    lin = Params()
    assert float(spring_torque(lin, 0.1, 2.0)) == pytest.approx(2.407 + 2 * 0.00175)


def test_a_table_over_both_sides_is_used_as_given():
    # softer bent away from the backstop: 1 N m at -0.1 rad, then 3 N m/rad past -0.2
    p = Params(spring_deflection=[-0.2, -0.1, 0.0, 0.1, 0.3],
               spring_torque=[-1.5, -1.0, 0.0, 2.0, 9.0])
    d = np.array([-0.5, -0.15, -0.05, 0.05, 0.2, 0.5])
    want = [-1.5 - 5.0 * 0.3, -1.25, -0.5, 1.0, 5.5, 9.0 + 35.0 * 0.2]
    np.testing.assert_allclose(np.asarray(spring_torque(p, d, 0.0)), want, rtol=1e-12)
    # a one-sided table is the same curve as its mirror image written out
    one = Params(spring_deflection=[0.0, 0.1, 0.3], spring_torque=[0.0, 2.0, 9.0])
    both = Params(spring_deflection=[-0.3, -0.1, 0.0, 0.1, 0.3],
                  spring_torque=[-9.0, -2.0, 0.0, 2.0, 9.0])
    np.testing.assert_allclose(np.asarray(spring_torque(both, d, 0.0)),
                               np.asarray(spring_torque(one, d, 0.0)), rtol=1e-12)
    with pytest.raises(bcvt.ParameterError, match="through 0 rad at 0 N m"):
        bcvt.validate(Params(spring_deflection=[-0.2, 0.1], spring_torque=[-1.0, 1.0]))


def test_crank_ripple_speed_is_the_derivative_of_its_angle():
    d = make_drive(300.0, ripple=0.03, order=2.0, phase=0.4)
    t = jnp.linspace(0.0, 0.5, 7)
    th2, w = jax.vmap(d.crank)(t)
    dth2 = jax.vmap(jax.grad(lambda s: d.crank(s)[0]))(t)
    np.testing.assert_allclose(np.asarray(w), np.asarray(dth2), rtol=1e-12)
    w2 = 300 * 2 * np.pi / 60
    assert float(jnp.max(w) / w2) == pytest.approx(1.03, rel=1e-3)
    T = 60 / 300.0  # whole revolutions stay periodic for a whole-number order
    assert float(d.crank(T)[0]) == pytest.approx(0.4 + 2 * np.pi, abs=1e-12)


def test_clevis_follows_the_rigid_linkage_with_unit_phases():
    p = Params(n_units=4)
    d = make_drive(450.0)
    t = 0.013
    th4k, w4k = clevis(p, d, t)
    th2 = d.w2 * t + np.arange(4) * np.pi / 2
    np.testing.assert_allclose(np.asarray(th4k), np.asarray(rocker_angle(p, th2)), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(w4k), np.asarray(fourbar(p, th2).k24) * float(d.w2),
                               rtol=1e-12)
    np.testing.assert_allclose(np.asarray(unit_phases(4)), np.arange(4) * np.pi / 2)


def test_vector_field_balances_torques_by_hand():
    p = Params(n_units=2, brake_torque=3.0)
    d = make_drive(350.0)
    t = 0.021
    th4k, w4k = clevis(p, d, t)
    ths = np.asarray(th4k) - np.array([0.05, -0.02])
    ws = np.array([2.0, -1.0])
    wo = 1.999  # unit 0 drives (slip 1 mrad/s), unit 1 overruns
    y = jnp.concatenate([jnp.asarray(ths), jnp.asarray(ws), jnp.array([0.3, wo])])
    dy = np.asarray(vector_field(t, y, (p, d)))
    k, c, kap = 24.07, 0.00175, float(p.kappa_sprag)
    spring = k * np.array([0.05, -0.02]) + c * (np.asarray(w4k) - ws)
    eps = float(p.sprag_eps)
    clutch = np.array([kap * eps * np.log1p(np.exp(1e-3 / eps)), 0.0])  # slip 1 mrad/s
    tau = 0.09 + (0.1787 - 0.09) * wo / 8.0
    np.testing.assert_allclose(dy[:2], ws)
    np.testing.assert_allclose(dy[2:4], (spring - clutch) / 0.004371, rtol=1e-6)
    assert dy[4] == wo
    assert dy[5] == pytest.approx((clutch.sum() - 3.0 - tau) / 0.00161289, rel=1e-6)
    tq = torques(p, d, t, y)
    assert float(tq.ground) < 1e-12  # output turning forward: grounded clutch idle


def test_rest_state_is_unloaded_and_still():
    p = Params(n_units=3)
    d = make_drive(200.0, phase=0.3)
    y0 = np.asarray(rest_state(p, d))
    np.testing.assert_allclose(y0[:3], np.asarray(clevis(p, d, 0.0)[0]))
    np.testing.assert_array_equal(y0[3:], 0.0)
    tq = torques(p, d, 0.0, jnp.asarray(y0))
    # only the clevis speed loads the springs (through damping) at t = 0
    np.testing.assert_allclose(np.asarray(tq.spring), 0.00175 * np.asarray(clevis(p, d, 0.0)[1]))


@pytest.mark.parametrize("units", [1, 3])
def test_the_work_rates_close_the_energy_balance(units):
    """The rates of the work integrals (crank, load, dissipated) against the stored
    energy's rate, written here from the state: at any state, with any load,
    ``P_crank - P_load - P_lost = d/dt (kinetic + spring energy)`` (linear spring, no
    base), so a missing or mis-signed loss shows."""
    p = Params(n_units=units, brake_torque=2.5, load_viscous=0.01, J_load=1e-3)
    drive = make_drive(350.0)
    rng = np.random.default_rng(units)
    for _ in range(5):
        y = rest_state(p, drive) + jnp.asarray(rng.normal(size=2 * units + 2))
        y = y.at[2 * units + 1].set(rng.choice([-0.3, 0.0, 2.0]) + 0.1 * rng.normal())
        t = float(rng.uniform(0.0, 0.2))
        rates = np.asarray(vector_field_with_work(t, jnp.concatenate([y, jnp.zeros(3)]),
                                                  (p, drive)))
        n = y.size
        dy, (p_crank, p_load, p_lost) = rates[:n], rates[n:]
        np.testing.assert_allclose(dy, np.asarray(vector_field(t, y, (p, drive))), rtol=1e-14)
        ths, ws, wo = np.asarray(y[:units]), np.asarray(y[units:2 * units]), float(y[-1])
        th4k, w4k = (np.asarray(a) for a in clevis(p, drive, t))
        stored = (float(p.J_sprag) * ws @ dy[units:2 * units]
                  + float(p.J_out + p.J_load) * wo * dy[-1]
                  + float(p.k_spring) * (th4k - ths) @ (w4k - ws))
        assert p_crank - p_load - p_lost == pytest.approx(stored, rel=1e-10, abs=1e-10)
        assert p_lost > 0
