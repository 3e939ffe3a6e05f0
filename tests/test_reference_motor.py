"""Checks of the hard-switching reference's DC-motor drive (tests/reference).

The motor's fit to its torque-speed line, the energy balance from the terminals
to the brake, the infinite-inertia limit against the prescribed crank, and the
idling motor against an output held by the brake.
"""

import math

import numpy as np
import pytest
from reference.hard_switching import motor_constants, simulate_hard

from bcvt_jax import Params

P = Params().to_dict()
W_NL = 2045.0 * math.pi / 30.0  # rad/s, the default no-load speed


def test_motor_constants_fit_the_torque_speed_line():
    c = motor_constants(P)
    assert c.k == pytest.approx(0.05477, abs=5e-5)
    assert c.R == pytest.approx(0.1292, abs=5e-4)
    assert c.T_f == pytest.approx(0.1150, abs=5e-4)

    def torque(w):  # full voltage, T_m = k i - T_f
        return c.k * (12.0 - c.k * w) / c.R - c.T_f

    assert torque(0.0) == pytest.approx(4.97, rel=1e-12)
    assert torque(W_NL) == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("limit", [0.0, 10.0])
def test_energy_balance_with_the_motor(limit):
    # Found: relative residuals ~2e-11; the crank runs up from 350 to ~473 rpm
    # (unlimited). With a 10 A limit the current starts clipped (13.3 A asked)
    # and passes the limit's corner near 423 rpm.
    q = dict(P, motor_current_limit=limit)
    r = simulate_hard(q, 350.0, 2.5, 2.0, t_save=np.linspace(0.0, 2.0, 2001),
                      motor={"duty": 0.31})
    assert np.all(r.w2 > 0.0) and r.w2[0] == pytest.approx(350.0 * math.pi / 30.0)
    assert r.th2[0] == 0.0 and r.crank_angle(2.0) == r.th2[-1]
    c = motor_constants(q)
    current = (0.31 * 12.0 - c.k * r.w2) / c.R
    if limit > 0.0:
        assert current[0] > limit and current[-1] < limit  # the corner is crossed
    for t0 in (0.0, 1.0):
        e = r.energy(t0, 2.0)
        assert e.motor and e.electrical > 0.0 and e.copper > 0.0 and e.brake > 0.0
        assert abs(e.relative_residual) < 1e-6
        # each side on its own: terminals to clevises, clevises to the brake
        transmission = e.brake + e.bearing + e.damping + e.stored_change
        assert abs(e.crank_work - transmission) < 1e-6 * e.crank_work
        assert e.friction == pytest.approx(c.T_f * (r.crank_angle(2.0) - r.crank_angle(t0)),
                                           rel=1e-8)
    # the EnergyBalance of a prescribed crank is unchanged
    e = simulate_hard(P, 350.0, 2.5, 1.0).energy(0.0, 1.0)
    assert not e.motor and e.electrical == 0.0 and abs(e.relative_residual) < 1e-6


def test_infinite_crank_inertia_is_the_prescribed_crank():
    # The prescribed run's mean crank torque over its last 5 turns (settled:
    # 0.21281 N m, ratio 0.0794382) sets the duty (0.23175) that balances it at
    # 350 rpm; with a 1e3 kg m^2 crank the motor run then keeps 350 rpm (found:
    # within 4.4e-7) and gives the same ratio (found: 2.2e-7 apart). Per turn the
    # crank speed changes by ~1e-12 relative once settled, against ~1e-5 for a
    # torque imbalance of twice the mean crank torque (a sign error in T_in).
    w = 350.0 * math.pi / 30.0
    prescribed = simulate_hard(P, 350.0, 2.5, 2.0, t_save=[])
    a = prescribed.revolution_averages(5)
    c = motor_constants(P)
    torque = a.crank_power / w
    duty = ((torque + c.T_f) * c.R / c.k + c.k * w) / 12.0
    r = simulate_hard(dict(P, crank_inertia=1e3), 350.0, 2.5, 2.0,
                      t_save=np.linspace(0.0, 2.0, 2001), motor={"duty": duty})
    b = r.revolution_averages(5)
    assert b.speed_ratio == pytest.approx(a.speed_ratio, rel=1e-5)
    assert np.max(np.abs(r.w2 / w - 1.0)) < 1e-5
    assert b.rpm == pytest.approx(350.0, rel=1e-5)
    assert b.crank_power == pytest.approx(a.crank_power, rel=1e-5)
    turns = r.crank_revolution_times()
    assert np.allclose(turns, prescribed.crank_revolution_times(), rtol=0.0, atol=1e-5)
    assert np.allclose([r.crank_angle(s) for s in turns], 2.0 * math.pi * np.arange(len(turns)),
                       rtol=1e-12, atol=1e-12)
    w_turn = [r.state_at(s)[r._model.m + 1] for s in turns[-6:]]
    assert abs(w_turn[-1] - w_turn[0]) < 1e-9 * w
    assert np.allclose(r.cycle_speed_ratios()[-5:], prescribed.cycle_speed_ratios()[-5:],
                       rtol=1e-5, atol=0.0)


def test_idling_motor_runs_near_its_no_load_speed():
    # 50 N m holds the output (the springs pass at most ~9 N m): the housing
    # locks once below the rocker's lowest angle and the prestressed spring only
    # follows the clevis, its damping the whole transmission loss (found: 1.357 W).
    # The crank settles (time constant J_c R / k**2 = 0.094 s) at 2042.30 rpm,
    # 2.7 rpm under the no-load speed, drawing 2.2196 A (2.1 A no-load).
    # (a light crank, 2e-3 kg m^2, for a short run up)
    r = simulate_hard(dict(P, crank_inertia=2e-3), 300.0, 50.0, 1.5,
                      t_save=np.linspace(0.0, 1.5, 1501), motor={"duty": 1.0})
    assert np.all(r.wo == 0.0) and not any(s.kind == "breakaway" for s in r.switches)
    a = r.revolution_averages(20)
    assert a.t0 > 0.8  # ~9 time constants
    assert 0.97 * 2045.0 < a.rpm < 2045.0
    c = motor_constants(P)
    # the drop: the mean crank torque over the line's slope k**2 / R
    drop = a.crank_power / (a.rpm * math.pi / 30.0) * c.R / c.k**2
    assert a.rpm * math.pi / 30.0 == pytest.approx(W_NL - drop, rel=2e-4)
    assert 2.1 < a.current < 2.1 * 1.1
    assert a.current == pytest.approx(2.1 + a.crank_power / (a.rpm * math.pi / 30.0) / c.k,
                                      rel=5e-3)
    assert a.electrical_power == pytest.approx(12.0 * a.current, rel=1e-9)
    assert abs(r.energy(a.t0, a.t1).relative_residual) < 1e-6
