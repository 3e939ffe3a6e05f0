"""The DC motor drive (docs/model.md section 2): its law in closed form, the
settled motor-driven orbit against the event-driven reference (its own motor code,
tests/reference/hard_switching.py), the infinite-inertia limit, idling, the energy
balance at the crank and gradients through the motor against central differences."""

import csv
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from reference.hard_switching import motor_constants as reference_constants
from reference.hard_switching import simulate_hard

import bcvt_jax as bcvt
from bcvt_jax._model.motor import motor_constants, motor_current, motor_torque

P = bcvt.Params()
#: a motor with a fifth of the torque and a fifth of the speed: the rig point at
#: 350 rpm / 2.5 N m would need a duty above 1
WEAK = P.replace(motor_stall_torque=1.0, motor_no_load_speed=40.0)
#: a crank too heavy for its speed to move over a revolution
HEAVY = P.replace(crank_inertia=100.0)


def test_motor_law_is_the_full_voltage_line():
    k, r, t_f = (float(v) for v in motor_constants(P))
    ref = reference_constants(P.to_dict())
    assert (k, r, t_f) == pytest.approx((ref.k, ref.R, ref.T_f), rel=1e-12)
    w_nl = 2045.0 * np.pi / 30.0
    for w in (1.0, 50.0, 150.0, w_nl):  # T = Ts (1 - w / wnl) at full duty, any speed > 0
        assert float(motor_torque(P, 1.0, w)) == pytest.approx(4.97 * (1 - w / w_nl), abs=1e-9)
    # half duty: half the voltage, the same slope
    assert float(motor_torque(P, 0.5, 50.0)) == pytest.approx(
        k * (6.0 - k * 50.0) / r - t_f, rel=1e-12)
    # a 10 A limit caps the stall current (46 A asked) and leaves 5 A alone
    q = P.replace(motor_current_limit=10.0)
    assert float(motor_current(q, 0.5, 0.0)) == pytest.approx(10.0, rel=1e-3)
    w5 = (6.0 - 5.0 * r) / k
    assert float(motor_current(q, 0.5, w5)) == pytest.approx(5.0, rel=1e-6)


def reference_on_orbit(s, brake_torque, t_end):
    """The reference started on the package's motor orbit ``s`` at the duty it found:
    its means over the last five crank revolutions."""
    y0 = np.asarray(s.cycle.ths)[0], np.asarray(s.cycle.ws)[0], float(s.cycle.wo[0])
    w2 = float(s.cycle.crank_speed[0])
    hard = simulate_hard(P.to_dict(), w2 * 30 / np.pi, brake_torque, t_end, t_save=[],
                         start=(*y0, w2), motor={"duty": float(s.duty)})
    return hard.revolution_averages(5)


@pytest.fixture(scope="module")
def rig_point():
    """The seed rig with its motor at 350 rpm / 2.5 N m."""
    return bcvt.simulate(P, 350.0, 2.5, duration=0.2, n_samples=2, motor=True)


@pytest.mark.slow
def test_motor_orbit_against_reference(rig_point):
    s = rig_point
    assert float(s.period) == 1 and float(s.crank_rpm) == pytest.approx(350.0, rel=1e-7)
    # the seed measured the crank speed within +-3 % here (Figure 74); crank_inertia is set
    # from that, so this pins the ripple's magnitude and its computation, not a prediction
    assert float(s.crank_speed_ripple) == pytest.approx(0.030, abs=0.002)
    # the reference, started on the package's orbit at the duty it found, stays there
    avg = reference_on_orbit(s, 2.5, 1.2)
    # found: 349.998 rpm over five turns, the ratio 1.5e-4 and the mean current 1.7e-5 apart
    assert avg.rpm == pytest.approx(350.0, rel=5e-5)
    assert avg.speed_ratio == pytest.approx(float(s.speed_ratio), rel=1e-3)
    assert avg.current == pytest.approx(float(s.motor_current_mean), rel=2e-4)
    # energy at the crank: over the orbit the motor's work is the springs' (no kinetic
    # energy left over): the crank equation and the linkage's torque agree (found: 7.5e-8)
    motor_power = np.mean(np.asarray(s.cycle.motor_torque * s.cycle.crank_speed)[:-1])
    assert motor_power == pytest.approx(float(s.input_power), rel=1e-6)
    _, r, t_f = (float(v) for v in motor_constants(P))
    w = np.asarray(s.cycle.crank_speed)[:-1]
    i = np.asarray(motor_current(P, s.duty, w))
    losses = np.mean(i**2 * r) + t_f * np.mean(w)
    assert float(s.electrical_power) == pytest.approx(motor_power + losses, rel=1e-9)


@pytest.mark.slow
def test_motor_at_high_speed_against_reference():
    # 600 rpm / 2.5 N m: near the housing's resonance the ratio is four times the rig
    # point's, and the crank torque swings harder; the reference started on the orbit
    s = bcvt.simulate(P, 600.0, 2.5, duration=0.2, n_samples=2, motor=True)
    avg = reference_on_orbit(s, 2.5, 2.0)
    # found: 599.99991 rpm; ratio 0.322300 against 0.322319 (6e-5)
    assert avg.rpm == pytest.approx(600.0, rel=5e-5)
    assert avg.speed_ratio == pytest.approx(float(s.speed_ratio), rel=1e-3)


def test_a_motor_too_weak_for_the_point_is_a_failed_point():
    with pytest.raises(bcvt.SolverError, match="350 rpm, brake 2.5 N m: the motor cannot "
                                               "turn the crank this fast"):
        bcvt.steady_speed_ratio(WEAK, 350.0, 2.5, motor=True)
    assert np.isnan(float(bcvt.steady_speed_ratio(WEAK, 350.0, 2.5, motor=True, throw=False)))
    with pytest.raises(bcvt.ParameterError, match="cannot overcome its own friction"):
        bcvt.simulate(P, 300.0, 0.0, motor=True, duty=0.01)


def test_infinite_crank_inertia_is_the_prescribed_drive():
    # found: 7e-7 apart
    assert float(bcvt.steady_speed_ratio(HEAVY, 350.0, 2.5, motor=True)) == pytest.approx(
        float(bcvt.steady_speed_ratio(P, 350.0, 2.5)), rel=1e-5)


@pytest.mark.slow
def test_motor_simulation_at_infinite_inertia_and_too_weak():
    s = bcvt.simulate(HEAVY, 350.0, 2.5, duration=0.2, n_samples=2, motor=True)
    fixed = bcvt.simulate(P, 350.0, 2.5, duration=0.2, n_samples=2)
    # found: 7e-7 apart, ripple 3e-6
    assert float(s.speed_ratio) == pytest.approx(float(fixed.speed_ratio), rel=1e-5)
    assert float(s.crank_speed_ripple) < 1e-5
    assert float(s.input_power) == pytest.approx(float(fixed.input_power), rel=1e-4)
    s = bcvt.simulate(WEAK, 350.0, 2.5, duration=0.2, n_samples=2, motor=True, throw=False)
    assert s.result == bcvt.RESULTS.motor_saturated and float(s.duty) > 1


@pytest.mark.slow
def test_idling_motor_races_to_no_load_speed():
    # brake far beyond what the springs pass: the output stays locked, the crank turns
    s = bcvt.simulate(P, 2000.0, 50.0, duration=0.2, n_samples=2, motor=True, duty=1.0)
    # the reference from the no-load speed (time constant J_c R / k^2 = 0.44 s)
    hard = simulate_hard(P.to_dict(), 2045.0, 50.0, 2.5, t_save=[], motor={"duty": 1.0})
    avg = hard.revolution_averages(20)
    # found: 2042.370 rpm against the reference's 2042.359, 2.6 rpm under no load
    assert float(s.crank_rpm) == pytest.approx(avg.rpm, rel=5e-5)
    assert 2000.0 < float(s.crank_rpm) < 2045.0
    assert abs(float(s.speed_ratio)) < 1e-5
    assert float(s.motor_current_mean) == pytest.approx(avg.current, rel=1e-3)  # 2.1e-4
    assert 2.1 < float(s.motor_current_mean) < 2.4


@pytest.mark.slow
def test_settled_ratio_gradient_through_the_motor():
    # tight tolerances: at the defaults the ratio's noise (~3e-9) spoils the differences
    def ratio(j):
        return bcvt.steady_speed_ratio(P.replace(crank_inertia=j), 350.0, 2.5, motor=True,
                                       rtol=1e-9, atol=1e-9)

    j, h = 1e-2, 2e-4
    grad = float(jax.grad(ratio)(jnp.asarray(j)))
    d = [(float(ratio(j + s)) - float(ratio(j - s))) / (2 * s) for s in (h, 2 * h)]
    fd = (4 * d[0] - d[1]) / 3
    # found: 5.6e-5 apart (6.4e-5 at h = 1e-4, 6.9e-5 at 5e-4); the ratio rises 0.5 % from
    # a crank of 1e-2 kg m^2 to an infinite one
    assert grad == pytest.approx(fd, rel=3e-4)


@pytest.mark.slow
def test_cli_motor_columns_and_errors(tmp_path):
    def bcvt_cli(*args):
        return subprocess.run([sys.executable, "-m", "bcvt_jax", *args], capture_output=True,
                              text=True)

    r = bcvt_cli("simulate", "--duty", "0.5", "--rpm", "300")
    assert r.returncode == 2 and "--motor" in r.stderr and "Traceback" not in r.stderr
    r = bcvt_cli("simulate", "--motor", "--duty", "0.5", "--rpm", "300")
    assert r.returncode == 2 and "not both" in r.stderr
    r = bcvt_cli("simulate", "--motor", "--duty", "1.5")
    assert r.returncode == 2 and "(0, 1]" in r.stderr
    r = bcvt_cli("simulate", "--motor", "--duty", "0.01")
    assert r.returncode == 2 and "own friction" in r.stderr
    out = tmp_path / "m.csv"
    r = bcvt_cli("simulate", "--motor", "--rpm", "350", "--torque", "2.5", "--out", str(out))
    assert r.returncode == 0, r.stderr
    row = next(csv.DictReader(out.open()))
    assert float(row["crank_rpm"]) == pytest.approx(350.0, rel=1e-6)
    assert 0 < float(row["duty"]) < 1 and row["solved"] == "1"
    assert float(row["overall_efficiency"]) < float(row["efficiency"])
