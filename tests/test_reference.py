"""Checks of the event-driven hard-switching reference itself (tests/reference).

Against the docs/model.md kinematics table, the pseudo-static closed form in the
low-speed limit, the energy balance, the ideal-clutch invariants and the
docs/model.md section 2 numbers.
"""

import math

import numpy as np
import pytest
from reference.hard_switching import rigid_clevis, simulate_hard

from bcvt_jax import Params

P = Params().to_dict()


def _pseudo_static(brake):
    """(swing - delta) / (2 pi), delta = (brake + bearing_tau0) / k_spring
    (docs/model.md section 3)."""
    th4, _ = rigid_clevis(P, 60.0, np.linspace(0.0, 1.0, 20001))
    swing = np.ptp(th4)
    return (swing - (brake + P["bearing_tau0"]) / P["k_spring"]) / (2.0 * math.pi)


def test_kinematics_match_model_table():
    t = np.linspace(0.0, 1.0, 20001)  # one crank turn at 60 rpm
    th4, w4 = rigid_clevis(P, 60.0, t)
    assert math.degrees(th4.min()) == pytest.approx(119.40, abs=0.005)
    assert math.degrees(th4.max()) == pytest.approx(140.39, abs=0.005)
    assert t[np.argmin(th4)] * 360.0 == pytest.approx(47.6, abs=0.05)
    assert t[np.argmax(th4)] * 360.0 == pytest.approx(231.0, abs=0.05)
    # rocker speed against a central difference, mean forward coefficient 0.0583
    h = 1e-6
    for s in (0.1, 0.37, 0.8):
        fd = (rigid_clevis(P, 60.0, s + h)[0] - rigid_clevis(P, 60.0, s - h)[0]) / (2 * h)
        assert rigid_clevis(P, 60.0, s)[1] == pytest.approx(fd, rel=1e-7)
    k24 = w4[:-1] / (2.0 * math.pi)
    assert np.mean(np.maximum(k24, 0.0)) == pytest.approx(0.0583, abs=5e-5)
    assert _pseudo_static(0.0) == pytest.approx(0.05771, abs=5e-6)
    assert _pseudo_static(2.5) == pytest.approx(0.04118, abs=5e-6)


@pytest.mark.parametrize(
    "rpm, brake, rel",
    [(60, 0.0, 0.02), (60, 2.5, 0.02), (30, 0.0, 0.02), (30, 2.5, 0.02),
     (15, 0.0, 0.003), (15, 2.5, 0.005)],
)
def test_low_speed_limit_is_pseudo_static(rpm, brake, rel):
    # Found: +1.5 % / +0.6 % at 60 rpm, +0.6 % / +1.7 % at 30 rpm, +0.09 % /
    # +0.27 % at 15 rpm (brake 0 / 2.5 N m): the dynamic error shrinks toward 0.
    r = simulate_hard(P, rpm, brake, 4 * 60.0 / rpm)
    ratios = r.cycle_speed_ratios()
    assert abs(ratios[-1] - ratios[-2]) < 1e-3 * ratios[-1]  # past the transient
    assert ratios[-1] == pytest.approx(_pseudo_static(brake), rel=rel)


def _check_invariants(r):
    assert np.all(r.wo >= 0.0)  # grounded one-way clutch
    assert np.all(r.ws <= r.wo[:, None] + 1e-9)  # a housing never overtakes the output
    kinds = {s.kind for s in r.switches}
    assert {"engage", "release"} <= kinds
    times = [s.t for s in r.switches]
    assert times == sorted(times)
    for s in r.switches:
        assert 0.0 <= s.crank_deg < 360.0


@pytest.mark.parametrize("rpm, brake, n_units", [(350, 0.0, 1), (600, 7.0, 1), (300, 2.5, 4)])
def test_energy_balance_and_invariants(rpm, brake, n_units):
    r = simulate_hard(P, rpm, brake, 1.5, n_units=n_units, t_save=np.linspace(0, 1.5, 3001))
    _check_invariants(r)
    e = r.energy(0.5, 1.5)
    assert e.crank_work > 0.0 and e.damping > 0.0 and e.bearing > 0.0
    assert (e.brake > 0.0) == (brake > 0.0)
    assert abs(e.relative_residual) < 1e-6
    # from rest: the energy put in so far is stored or dissipated
    e0 = r.energy(0.0, 1.5)
    assert abs(e0.relative_residual) < 1e-6
    if brake > 0.0:  # brake work is torque times output rotation
        d = r.output_angle(1.5) - r.output_angle(0.5)
        assert e.brake == pytest.approx(brake * d, rel=1e-8)


def test_tolerance_convergence():
    coarse = simulate_hard(P, 450, 2.5, 1.0, rtol=1e-7, atol=1e-9)
    fine = simulate_hard(P, 450, 2.5, 1.0)
    assert coarse.output_angle(1.0) == pytest.approx(fine.output_angle(1.0), rel=1e-5)
    assert len(coarse.switches) == len(fine.switches)
    for a, b in zip(coarse.switches, fine.switches):
        assert (a.kind, a.unit) == (b.kind, b.unit)
        assert a.t == pytest.approx(b.t, abs=1e-6)


def test_four_units_low_speed_follow_the_fastest():
    # Unloaded and slow, the output follows the upper envelope of the four
    # rigid rocker speeds, less the deflection delta = bearing_tau0 / k_spring
    # each newly engaged spring takes up before it carries the load (found:
    # 0.16016 against 0.16010).
    rpm = 20.0
    r = simulate_hard(P, rpm, 0.0, 2 * 60.0 / rpm, n_units=4)
    t = np.linspace(0.0, 60.0 / rpm, 8001)[:-1]
    w4 = rigid_clevis(P, rpm, t[:, None], n_units=4)[1]
    envelope = np.mean(np.maximum(w4.max(axis=1), 0.0)) / (rpm * 2.0 * math.pi / 60.0)
    delta = P["bearing_tau0"] / P["k_spring"]
    expected = envelope - 4 * delta / (2.0 * math.pi)
    assert r.cycle_speed_ratios()[-1] == pytest.approx(expected, rel=2e-3)
    last = [s.unit for s in r.switches if s.kind == "engage" and s.t > r.period]
    assert sorted(last) == [0, 1, 2, 3]  # once each per turn, led by the one ahead in phase
    assert all((b - a) % 4 == 3 for a, b in zip(last, last[1:]))


def test_two_engagements_at_200_rpm_only_in_the_transient():
    # docs/model.md section 2: with the seed defaults a second engagement per cycle
    # shows in the run-up only (found: cycles 0, 2 and 5 of 0 N m), one at steady state.
    r = simulate_hard(P, 200, 0.0, 3.0)
    cycle = [int(s.t // r.period) for s in r.switches if s.kind == "engage"]
    per_cycle = np.bincount(cycle, minlength=10)[:10]
    assert per_cycle[:6].max() == 2
    assert np.all(per_cycle[6:] == 1)


def test_model_md_after_three_seconds():
    # docs/model.md section 2: 0.045 (600 rpm, 7 N m) and 0.30 (350 rpm, 0 N m)
    # "after 3 s": reproduced as the mean over the second half of a 3 s run
    # from rest (0.0453 and 0.3018 here; the last crank cycle gives 0.0493 and
    # 0.3197, the still-rising transient).
    r = simulate_hard(P, 600, 7.0, 3.0)
    assert r.speed_ratio(1.5, 3.0) == pytest.approx(0.045, abs=1e-3)
    r = simulate_hard(P, 350, 0.0, 3.0)
    assert r.speed_ratio(1.5, 3.0) == pytest.approx(0.30, abs=5e-3)


@pytest.mark.slow
@pytest.mark.parametrize("rpm, brake, t_end, expected", [(600, 7.0, 14.0, 0.055),
                                                          (350, 0.0, 24.0, 0.37)])
def test_model_md_steady_state(rpm, brake, t_end, expected):
    # 0.05489 (600 rpm, 7 N m, after ~120 cycles) and 0.3690 (350 rpm, 0 N m,
    # after ~170 cycles) with long runs.
    r = simulate_hard(P, rpm, brake, t_end)
    ratios = r.cycle_speed_ratios()
    assert abs(ratios[-1] - ratios[-11]) < 3e-3 * ratios[-1]  # settled
    assert ratios[-1] == pytest.approx(expected, abs=1e-3 if expected < 0.1 else 5e-3)
