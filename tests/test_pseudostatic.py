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


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _free_body(p, th2, output_torque, mu_k, r_pin):
    """Statics of the massless four-bar in numpy, written from the free-body
    diagrams (no package code): the crank torque that holds ``output_torque``
    on the rocker at crank angles ``th2``, with a friction moment
    ``mu_k r_pin |R|`` at each coupler joint (A, B) opposing that joint's
    relative rotation, R the joint's reaction; the ground pivots O2, O4 are
    frictionless, as in the package.

    Returns the crank torque with and without friction, the reaction magnitude
    without friction, the angular speeds of coupler and rocker per unit crank
    speed, and the power the joints dissipate per unit crank speed.
    """
    r1, r2, r3, r4 = (float(getattr(p, n)) for n in ("r1", "r2", "r3", "r4"))
    a = np.stack([r2 * np.cos(th2), r2 * np.sin(th2)], -1)  # crank pin A
    d = np.array([r1, 0.0]) - a
    length = np.linalg.norm(d, axis=-1)
    u = d / length[..., None]
    n = np.stack([-u[..., 1], u[..., 0]], -1)
    along = (r3**2 - r4**2 + length**2) / (2 * length)
    # clevis B: circles about A (radius r3) and O4 (r4) meet, B above the line A-O4
    b = a + along[..., None] * u + np.sqrt(r3**2 - along**2)[..., None] * n
    e, f = b - a, b - np.array([r1, 0.0])  # A->B, O4->B
    # velocity loop per unit crank speed: v_A + w3 z x e = w4 z x f
    v_a = np.stack([-a[..., 1], a[..., 0]], -1)
    w3 = -np.sum(v_a * f, -1) / _cross(e, f)
    w4 = -np.sum(v_a * e, -1) / _cross(e, f)
    s_a, s_b = np.sign(w3 - 1.0), np.sign(w3 - w4)  # coupler relative to crank, rocker

    def solve(mu):
        reaction = np.zeros_like(th2)
        for _ in range(30):  # |R| enters the friction moments: fixed point, mu r / r3 ~ 1e-4
            m_a = -mu * r_pin * reaction * s_a  # friction moments on the coupler at A, B
            m_b = -mu * r_pin * reaction * s_b
            # coupler (F at B, -F at A): e x F + m_a + m_b = 0
            # rocker (-F at B, load -T4, -m_b): f x (-F) - m_b - T4 = 0
            rhs = np.stack([-(m_a + m_b), output_torque + m_b], -1)
            mat = np.stack([np.stack([-e[..., 1], e[..., 0]], -1),
                            np.stack([f[..., 1], -f[..., 0]], -1)], -2)
            force = np.linalg.solve(mat, rhs[..., None])[..., 0]
            reaction = np.linalg.norm(force, axis=-1)
        # crank (the coupler pushes F on it at A, and -m_a): T2 + a x F - m_a = 0
        return -_cross(a, force) + m_a, reaction

    t2, reaction = solve(mu_k)
    t2_ideal, reaction_ideal = solve(0.0)
    dissipated = mu_k * r_pin * reaction * (np.abs(w3 - 1.0) + np.abs(w4 - w3))
    return t2, t2_ideal, reaction_ideal, w3, w4, dissipated


# The seed's links and one with coupler != rocker (an r3 <-> r4 mix-up shows).
LINKAGES = [SEED, SEED.replace(r3=0.20, r4=0.16)]


@pytest.mark.parametrize("links", LINKAGES, ids=["seed", "r3!=r4"])
def test_joint_friction_against_a_free_body_solution(links):
    """``input_torque`` against the statics of the linkage solved here from its
    free-body diagrams, at crank angles over the whole forward stroke (to 1e-3 rad
    of both toggles, where friction is most of the crank torque), three output
    torques and two friction levels (the seed's, and 33x it).

    The package's joint friction is the seed's lumped form (docs/model.md
    section 3, seed eqs. 8-9): ``T2 = T4 k24 + 2 mu_k r_pin |F3|``, each coupler
    joint charging ``mu_k r_pin |F3|`` of crank torque, ``F3`` the frictionless
    coupler force. Checked here: the frictionless crank torque (the free body's
    own, not ``k24``), and the friction increment against ``2 mu_k r_pin |R|`` with
    the free body's reaction. Resolution: 1e-11 of the friction increment, so a
    friction term 1.02x or 10x off, or one without the 1/|sin mu| of the
    reaction, fails by orders of magnitude."""
    e = bcvt.rocker_extremes(links)
    th2 = np.linspace(float(e.th2_bottom) + 1e-3, float(e.th2_top) - 1e-3, 41)
    for mu_k in (0.0015, 0.05):
        p = links.replace(joint_friction=mu_k)
        for torque in (0.5, 2.5, 7.0):
            t2, t2_ideal, reaction, _, w4, dissipated = _free_body(p, th2, torque, mu_k, 0.005)
            # the free body is consistent: crank power = rocker power + joint losses
            # (measured 9e-17 of T4, the velocities being the free body's own; 10x)
            np.testing.assert_allclose(t2, torque * w4 + dissipated, rtol=0, atol=1e-15 * torque)
            assert np.all(w4 > 0)  # the forward stroke
            ideal = np.asarray(bcvt.input_torque(p.replace(joint_friction=0.0), th2, torque))
            # measured 3.8e-13 relative; 8x
            np.testing.assert_allclose(ideal, t2_ideal, rtol=3e-12)
            increment = np.asarray(bcvt.input_torque(p, th2, torque)) - t2_ideal
            # measured 9.5e-13 relative (the difference of two crank torques up to
            # 1e3 times the increment); 10x
            np.testing.assert_allclose(increment, 2 * mu_k * 0.005 * reaction, rtol=1e-11)
    # on the return stroke (the free body's rocker turns back) the clutch overruns
    full = np.linspace(0.0, 2 * np.pi, 721)
    back = _free_body(links, full, 1.0, 0.0, 0.005)[4] < -1e-6
    assert back.sum() > 300
    np.testing.assert_array_equal(np.asarray(bcvt.input_torque(links, full[back], 5.0)), 0.0)


@pytest.mark.xfail(strict=True, reason=(
    "known model gap: the seed's lumped joint friction (2 mu_k r_pin |F3|) charges "
    "each coupler joint at the crank's full speed; the joints turn at |w2 - w3| and "
    "|w3 - w4|, and the lumped form is 1.46-2.28x the free body's friction torque "
    "on the seed linkage"))
def test_joint_friction_dissipates_what_the_free_body_does():
    """Power balance: the crank torque's friction part times the crank speed is
    what the two coupler joints dissipate, ``mu_k r_pin |R| |w_rel|`` each. If the
    model is changed to this, the measured agreement is 5e-5 (the reaction's own
    change under friction, mu_k r_pin / r3); 10x."""
    e = bcvt.rocker_extremes(SEED)
    th2 = np.linspace(float(e.th2_bottom) + 1e-3, float(e.th2_top) - 1e-3, 41)
    t2, t2_ideal, _, _, _, _ = _free_body(SEED, th2, 5.0, 0.0015, 0.005)
    increment = np.asarray(bcvt.input_torque(SEED, th2, 5.0)) - t2_ideal
    np.testing.assert_allclose(increment, t2 - t2_ideal, rtol=5e-4)
