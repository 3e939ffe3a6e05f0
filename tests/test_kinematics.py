"""Four-bar kinematics against the closed forms and the seed's numbers (docs/model.md §1)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import bcvt_jax as bcvt

SEED = bcvt.Params()


def test_seed_table_of_model_md():
    e = bcvt.rocker_extremes(SEED)
    assert np.degrees(float(e.th4_min)) == pytest.approx(119.40, abs=0.05)
    assert np.degrees(float(e.th4_max)) == pytest.approx(140.39, abs=0.05)
    assert np.degrees(float(e.swing)) == pytest.approx(20.99, abs=0.05)
    assert np.degrees(float(e.th2_bottom)) == pytest.approx(47.6, abs=0.05)
    assert np.degrees(float(e.th2_top)) == pytest.approx(231.0, abs=0.05)
    assert float(bcvt.mean_positive_k24(SEED)) == pytest.approx(0.0583, abs=1e-4)
    assert bcvt.grashof_class(SEED) == "Grashof crank-rocker"


def test_extremes_agree_with_a_dense_scan_of_the_position_solution():
    th2 = np.linspace(0, 2 * np.pi, 200001)
    th4 = np.asarray(bcvt.rocker_angle(SEED, th2))
    e = bcvt.rocker_extremes(SEED)
    assert th4.min() == pytest.approx(float(e.th4_min), abs=1e-9)
    assert th4.max() == pytest.approx(float(e.th4_max), abs=1e-9)
    assert th2[th4.argmin()] == pytest.approx(float(e.th2_bottom), abs=1e-4)
    assert th2[th4.argmax()] == pytest.approx(float(e.th2_top), abs=1e-4)
    # at the toggles crank and coupler are aligned: k24 = 0
    k = bcvt.fourbar(SEED, jnp.array([e.th2_bottom, e.th2_top])).k24
    np.testing.assert_allclose(k, 0.0, atol=1e-10)


def crank_rockers():
    """Random Grashof crank-rockers: crank shortest, S + L < P + Q with margin."""
    def build(r1, r3, r4, frac):
        others = [r1, r3, r4]
        lo, hi = min(others), max(others)
        # r2 < lo and r2 + hi < (sum of others - hi): the Grashof crank condition
        bound = min(lo, sum(others) - 2 * hi)
        return None if bound <= 0.01 else (r1, frac * bound, r3, r4)

    return st.builds(
        build,
        st.floats(0.1, 0.4), st.floats(0.1, 0.4), st.floats(0.1, 0.4), st.floats(0.1, 0.9),
    ).filter(lambda x: x is not None)


@settings(max_examples=60, deadline=None)
@given(crank_rockers(), st.floats(0, 2 * np.pi))
def test_loop_closure_and_k24_on_random_linkages(links, th2):
    r1, r2, r3, r4 = links
    p = bcvt.Params(r1=r1, r2=r2, r3=r3, r4=r4)
    bcvt.check_linkage(p)
    assert bcvt.grashof_class(p) == "Grashof crank-rocker"
    for branch in (1, -1):
        fb = bcvt.fourbar(p, th2, branch)
        f1, f2 = bcvt.loop_closure_residual(p, fb.th2, fb.th3, fb.th4)
        assert abs(float(f1)) < 1e-12 and abs(float(f2)) < 1e-12
        dth4 = jax.grad(lambda t: bcvt.rocker_angle(p, t, branch))(th2)
        assert float(fb.k24) == pytest.approx(float(dth4), rel=1e-9, abs=1e-12)
        dth3 = jax.grad(lambda t: bcvt.coupler_angle(p, t, bcvt.rocker_angle(p, t, branch)))(th2)
        assert float(fb.k23) == pytest.approx(float(dth3), rel=1e-9, abs=1e-12)


def _central(f, x, h):
    return (f(x + h) - f(x - h)) / (2 * h)


@pytest.mark.parametrize("name", ["r1", "r2", "r3", "r4"])
def test_swing_gradient_matches_finite_differences(name):
    def swing(v):
        return bcvt.rocker_extremes(SEED.replace(**{name: v})).swing

    x = float(getattr(SEED, name))
    g = float(jax.grad(swing)(x))
    fd = float(_central(swing, x, 1e-6 * x))
    assert g == pytest.approx(fd, rel=1e-6)


def test_transmission_angle_is_the_coupler_rocker_angle():
    th2 = np.radians(np.arange(0, 360, 7.0))
    fb = bcvt.fourbar(SEED, th2)
    # from the joint positions: angle between A->B and O4->B
    _, a, b, o4 = (np.array(pt) for pt in bcvt.joint_positions(SEED, th2))
    u, v = b - a, b - o4
    cos = (u * v).sum(0) / np.linalg.norm(u, axis=0) / np.linalg.norm(v, axis=0)
    np.testing.assert_allclose(np.asarray(fb.mu), np.arccos(cos), atol=1e-10)
    assert 60 < np.degrees(fb.mu).min() and np.degrees(fb.mu).max() < 100


@pytest.mark.parametrize(
    "links, cls",
    [
        ((0.229, 0.032, 0.178, 0.178), "Grashof crank-rocker"),
        ((0.05, 0.2, 0.18, 0.17), "Grashof double-crank (drag link)"),
        ((0.2, 0.2, 0.2, 0.2), "change-point"),
        ((0.4, 0.25, 0.2, 0.15), "non-Grashof triple-rocker"),
    ],
)
def test_grashof_classes(links, cls):
    r1, r2, r3, r4 = links
    p = bcvt.Params(r1=r1, r2=r2, r3=r3, r4=r4)
    assert bcvt.grashof_class(p) == cls
    if cls != "Grashof crank-rocker":
        with pytest.raises(bcvt.LinkageError):
            bcvt.check_linkage(p)
