"""Synthetic-log generator: sensor effects against their definitions."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import bcvt_jax._cli as cli
from bcvt_jax import ParameterError, mean_positive_k24
from bcvt_jax._model.params import Params
from bcvt_jax._rig.process import process_traces, read_log
from bcvt_jax._rig.read import RigCalibration, RigLogWarning, decode_raw, quadrature_counts
from bcvt_jax._rig.synth import make_traces, raw_from_traces, rigid_traces

RIG = RigCalibration(crank_index_angle=40.0, sprag_index_angle=130.0)


@pytest.fixture(scope="module")
def synth():
    p = Params().replace(brake_torque=7.0)
    tr = make_traces(p, 450.0, cycles=2, rate=111_000.0, model="rigid")
    return p, tr, raw_from_traces(tr, rig=RIG, seed=11)


def test_encoder_channels_and_index_pulses(synth):
    _, tr, raw = synth
    cpr = RIG.cycles_per_rev
    for col in (1, 3, 4, 5, 6):  # square waves at +-5 V with a little noise
        assert np.all(np.abs(np.abs(raw[:, col]) - 5.0) < 0.5)
    # x4 counts of the output channels follow the true angle: floor(4 cycles)
    counts, bad = quadrature_counts(raw[:, 3], raw[:, 4])
    assert len(bad) == 0
    x4 = np.floor(4 * (tr.tho * cpr / (2 * np.pi)))
    assert np.max(np.abs((x4 - x4[0]) - counts)) <= 1
    # crank counter steps exactly where th2 passes the crank index angle
    steps = np.flatnonzero(np.diff(raw[:, 9])) + 1
    turns = np.floor((tr.th2 - np.deg2rad(RIG.crank_index_angle)) / (2 * np.pi))
    assert steps.tolist() == (np.flatnonzero(np.diff(turns)) + 1).tolist() and len(steps) == 2
    # sprag index below -2 V only within half a count of the sprag index angle
    pulse = raw[:, 7] < -2.0
    assert pulse.any()
    off = np.rad2deg(tr.ths[pulse]) - RIG.sprag_index_angle
    assert np.max(np.abs(off)) <= 0.5 * 360 / (4 * cpr) + 1e-9


def test_strain_gauge_snr_matches_seed(synth):
    """The gauge noise reproduces the seed's published signal-to-noise ratios (the
    seed's worst torque measurement, 6.7 dB, and its link force, -6.3 dB, fig. 77;
    docs/formats.md, synth): 20 log10 of the ratio of standard deviations, in
    N m and N after the bridge factors. The generator takes these numbers as its
    defaults, so this checks that it turns them into noise of that size: it fails if
    the noise is scaled as a power ratio (10 log10) or misses a bridge factor."""
    p, tr, raw = synth
    noise_t = raw[:, 8] * RIG.torque_per_volt - tr.output_torque
    noise_f = raw[:, 2] * RIG.link_force_per_volt - tr.link_force
    snr_t = 20 * np.log10(np.std(tr.output_torque) / np.std(noise_t))
    snr_f = 20 * np.log10(np.std(tr.link_force) / np.std(noise_f))
    assert snr_t == pytest.approx(6.7, abs=0.1)
    assert snr_f == pytest.approx(-6.3, abs=0.1)


def test_gauge_noise_is_unbiased_and_independent_of_the_signal(synth):
    """Processing a synthetic log recovers its noise-free operating point: the brake
    torque read from the log (as fit and compare read it) and the mean link force
    agree with the same log processed with the true gauge signals in place of the
    recorded ones (7 N m while the output turns) within 4 standard errors of the
    mean, computed from the noise level and the samples averaged. And the
    noise is the same while the output is held (no torque) as while it turns
    (7 N m): added to the signal, not proportional to it (the seed: the noise level
    was the same at every speed and load).

    The standard errors hold: over 20 noise seeds the differences scatter by 0.89
    and 0.98 of them. Measured here (seed 11): -0.90 and 0.21 standard errors of
    0.014 N m and 0.24 N; the noise's size held/turning within 0.03 and 0.24 of
    the standard error of its log (0.008). So a bias of 0.06 N m (0.8 % of the
    brake torque), a torque signal scaled 1 % wrong, or a noise level 3 % different
    under load fails."""
    p, tr, raw = synth
    clean = raw.copy()  # the same log with the true bridge voltages
    clean[:, 2] = tr.link_force / RIG.link_force_per_volt
    clean[:, 8] = tr.output_torque / RIG.torque_per_volt
    noisy_log = process_traces(decode_raw(raw, rig=RIG, params=p))
    clean_log = process_traces(decode_raw(clean, rig=RIG, params=p))
    noise_t = raw[:, 8] * RIG.torque_per_volt - tr.output_torque
    noise_f = raw[:, 2] * RIG.link_force_per_volt - tr.link_force
    per_instant = len(tr.t) / (tr.t[-1] - tr.t[0]) * 60.0 / clean_log.rpm / 500  # samples
    turning = clean_log.omega_out > 0.25 * np.max(clean_log.omega_out)  # where it is read
    se_t = np.std(noise_t) / np.sqrt(turning.sum() * per_instant)
    assert abs(noisy_log.brake_torque - clean_log.brake_torque) < 4 * se_t
    se_f = np.std(noise_f) / np.sqrt(len(clean_log.t) * per_instant)
    assert abs(np.mean(noisy_log.link_force) - np.mean(clean_log.link_force)) < 4 * se_f
    held = tr.output_torque == 0
    assert 0.2 < held.mean() < 0.8
    for noise in (noise_t, noise_f):
        a, b = noise[held], noise[~held]
        se = np.sqrt(1 / (2 * a.size) + 1 / (2 * b.size))  # of the log of a sample std
        assert abs(np.log(np.std(a) / np.std(b))) < 4 * se


def test_rigid_traces_speed_ratio_is_kinematic():
    p = Params()
    tr = rigid_traces(p, 300.0, duration=0.2, rate=50_000.0)
    turns = (tr.th2[-1] - tr.th2[0]) / (2 * np.pi)
    assert turns == pytest.approx(1.0, rel=1e-3)
    ratio = (tr.tho[-1] - tr.tho[0]) / (tr.th2[-1] - tr.th2[0])
    assert ratio == pytest.approx(float(mean_positive_k24(p)), rel=2e-3)


def test_too_low_rate_refused_and_glitches_counted():
    p = Params()
    with pytest.raises(ParameterError, match="sample rate .* too low"):
        raw_from_traces(rigid_traces(p, 600.0, duration=0.12, rate=15_000.0))
    tr = make_traces(p, 300.0, cycles=1, rate=40_000.0, model="rigid")
    raw = raw_from_traces(tr, glitches=4, seed=5)
    with pytest.warns(RigLogWarning, match="output-shaft encoder: 8 illegal quadrature"):
        decode_raw(raw, params=p)


def test_cli_synth_writes_raw_and_processed(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(cli, "SUBCOMMANDS", ("process", "synth"))
    code = cli.main(["synth", "--model", "rigid", "--rpm", "250,350", "--torque", "5",
                     "--cycles", "2",
                     "--rate", "40000", "--ripple", "0.03", "--out-dir", str(tmp_path)])
    assert code == 0
    out = capsys.readouterr().out
    assert "[2/2] 350 rpm, 5 N m" in out
    raw = tmp_path / "raw_250rpm_5Nm.txt"
    assert "SYNTHETIC" in raw.read_text().splitlines()[0]
    with warnings.catch_warnings():
        warnings.simplefilter("error", RigLogWarning)
        log = read_log(raw, rig=RigCalibration())  # synth's calibration: the defaults
        csv = read_log(tmp_path / "cycles_250rpm_5Nm.csv")
    assert log.n_cycles == csv.n_cycles == 2
    assert log.rpm == pytest.approx(250.0, rel=0.01)
    assert log.brake_torque == pytest.approx(5.0, rel=0.01)
    assert cli.main(["synth", "--rpm", "300", "--cycles", "0"]) == 2
    assert capsys.readouterr().err.strip() == "bcvt: error: --cycles must be 1 .. 10000, got 0"
