"""Pseudo-static model (docs/model.md §3) against the seed's numbers and closed forms."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bcvt_jax as bcvt

SEED = bcvt.Params()


def test_seed_speed_ratios():
    r = bcvt.pseudostatic_speed_ratio(SEED, jnp.array([0.0, 2.5]))
    np.testing.assert_allclose(r, [0.05771, 0.04118], atol=1e-4)


def test_closed_form_equals_quasistatic_ratchet_for_one_unit():
    """The general n-unit ratchet stepping (water-filling over the crank turn)
    reproduces the one-unit closed form (swing - delta) / (2 pi)."""
    from bcvt_jax._model.pseudostatic import _ratchet_speed_ratio

    for brake in (0.0, 2.5, 7.0):
        closed = float(bcvt.pseudostatic_speed_ratio(SEED, brake))
        scan = float(_ratchet_speed_ratio(SEED, brake + 0.09, 720))
        assert scan == pytest.approx(closed, rel=1e-5)


def test_speed_ratio_falls_with_torque_and_locks_beyond_the_swing():
    torque = jnp.linspace(0, 12, 25)
    r = np.asarray(bcvt.pseudostatic_speed_ratio(SEED, torque))
    assert np.all(np.diff(r) <= 0)
    lock = float(bcvt.rocker_extremes(SEED).swing) * 24.07 - 0.09  # delta = swing
    assert np.all(r[np.asarray(torque) > lock + 1e-9] == 0)


def test_several_units_share_the_output():
    """Unloaded and stiff, n units drive the output by the upper envelope of
    their rockers: the mean of max_i(k24_i, 0) over the crank turn."""
    stiff = SEED.replace(k_spring=1e7, bearing_tau0=0.0)
    th2 = np.linspace(0, 2 * np.pi, 20000, endpoint=False)
    for n in (2, 4):
        k = np.stack([np.asarray(bcvt.fourbar(SEED, th2 + 2 * np.pi * i / n).k24)
                      for i in range(n)])
        envelope = np.maximum(k.max(0), 0).mean()
        r = float(bcvt.pseudostatic_speed_ratio(stiff.replace(n_units=n), 0.0))
        assert r == pytest.approx(envelope, rel=1e-3)
    loaded = [float(bcvt.pseudostatic_speed_ratio(SEED.replace(n_units=4), t))
              for t in (0.0, 2.5, 5.0)]
    assert loaded[0] > loaded[1] > loaded[2] > 0


def test_tabulated_linear_curve_equals_linear_spring():
    d = np.linspace(0, 0.5, 6)
    tab = SEED.replace(spring_deflection=d, spring_torque=24.07 * d)
    for brake in (0.0, 3.0, 20.0):  # 20 N m: beyond the table, extrapolated
        assert float(bcvt.pseudostatic_speed_ratio(tab, brake)) == pytest.approx(
            float(bcvt.pseudostatic_speed_ratio(SEED, brake)), rel=1e-12)


def test_stiffening_curve_raises_the_ratio_under_load():
    d = np.array([0.0, 0.05, 0.1, 0.2])
    t = np.array([0.0, 24.07 * 0.05, 24.07 * 0.1 + 3.0, 24.07 * 0.2 + 20.0])
    stiffer = SEED.replace(spring_deflection=d, spring_torque=t)
    assert float(bcvt.pseudostatic_speed_ratio(stiffer, 5.0)) > float(
        bcvt.pseudostatic_speed_ratio(SEED, 5.0))


@pytest.mark.parametrize("name", ["r1", "r2", "r3", "r4", "k_spring"])
def test_speed_ratio_gradient_matches_finite_differences(name):
    def ratio(v):
        return bcvt.pseudostatic_speed_ratio(SEED.replace(**{name: v}), 2.5)

    x = float(getattr(SEED, name))
    g = float(jax.grad(ratio)(x))
    h = 1e-6 * x
    fd = float((ratio(x + h) - ratio(x - h)) / (2 * h))
    assert g == pytest.approx(fd, rel=1e-6)


def test_engagement_angle_is_where_the_rocker_has_risen_delta():
    for brake in (0.0, 2.5, 5.0):
        th2e = bcvt.engagement_crank_angle(SEED, brake)
        rise = bcvt.rocker_angle(SEED, th2e) - bcvt.rocker_extremes(SEED).th4_min
        assert float(rise) == pytest.approx((brake + 0.09) / 24.07, abs=1e-10)
    e = bcvt.rocker_extremes(SEED)
    assert float(e.th2_bottom) < float(bcvt.engagement_crank_angle(SEED, 2.5)) < float(e.th2_top)


def test_joint_friction_bounds_the_mechanical_advantage():
    e = bcvt.rocker_extremes(SEED)
    th2 = jnp.linspace(e.th2_bottom + 1e-4, e.th2_top - 1e-4, 2001)
    ma = np.asarray(bcvt.mechanical_advantage(SEED, th2))
    mu = np.asarray(bcvt.fourbar(SEED, th2).mu)
    bound = 0.178 * np.abs(np.sin(mu)) / (2 * 0.0015 * 0.005)
    assert np.all(ma <= bound * (1 + 1e-12)) and np.all(np.isfinite(ma))
    no_friction = np.asarray(bcvt.mechanical_advantage(SEED.replace(joint_friction=0.0), th2))
    np.testing.assert_allclose(no_friction, 1 / np.asarray(bcvt.fourbar(SEED, th2).k24))
    # input torque with friction exceeds the ideal T4 * k24
    t2 = np.asarray(bcvt.input_torque(SEED, th2, 5.0))
    assert np.all(t2 >= 5.0 * np.asarray(bcvt.fourbar(SEED, th2).k24))
