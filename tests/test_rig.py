"""Rig logs: decoding, processing, round trip against the model, faults."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

import bcvt_jax._cli as cli
from bcvt_jax import LogFormatError, ParameterError
from bcvt_jax._model.params import Params
from bcvt_jax._rig.process import (
    process_traces,
    read_log,
    write_processed,
)
from bcvt_jax._rig.read import (
    RigCalibration,
    RigLogWarning,
    decode_raw,
    load_rig,
    quadrature_counts,
    rig_calibration,
)
from bcvt_jax._rig.signal import fft_lowpass, savgol_derivative
from bcvt_jax._rig.synth import make_traces, raw_from_traces

ROOT = Path(__file__).resolve().parents[1]
LOGS = ROOT / "data" / "logs"
DATA_RAW = LOGS / "raw" / "raw_400rpm_2.5Nm.txt"
QUAD_COUNT = 360.0 / 4096  # deg, one x4 quadrature count
CRANK_COUNT = 360.0 / 2048  # deg, one edge of the single-channel crank encoder


def wrap_deg(x):
    return (np.asarray(x) + 180.0) % 360.0 - 180.0


# --- calibration table ---------------------------------------------------------------


def test_rig_table_defaults_and_checks(tmp_path):
    assert rig_calibration(None) == RigCalibration()
    assert RigCalibration().sprag_index_angle == 127.0
    assert rig_calibration({"crank_index_angle": 10}).crank_index_angle == 10.0
    with pytest.raises(ParameterError, match="unknown key 'crank_index'"):
        rig_calibration({"crank_index": 1.0})
    with pytest.raises(ParameterError, match="'torque_per_volt' must be a number"):
        rig_calibration({"torque_per_volt": "77"})
    with pytest.raises(ParameterError, match="'cycles_per_rev' must be a positive whole"):
        rig_calibration({"cycles_per_rev": 10.5})
    f = tmp_path / "p.toml"
    f.write_text("[params]\nk_spring = 30.0\n[rig]\nsprag_index_angle = 125.0\n")
    p, rig = load_rig(f)
    assert float(p.k_spring) == 30.0 and rig.sprag_index_angle == 125.0
    f.write_text("[rig]\nlink_force_per_volt = 0\n")
    with pytest.raises(ParameterError, match="p.toml: .*'link_force_per_volt' must not be zero"):
        load_rig(f)


# --- numerical pieces against closed forms --------------------------------------------


def test_quadrature_decoding_direction_and_illegal():
    # Forward: A leads B (A rises while B is low): states 10, 11, 01, 00, ...
    a = np.array([5, 5, -5, -5, 5, 5, -5, -5, 5], float)
    b = np.array([-5, 5, 5, -5, -5, 5, 5, -5, -5], float)
    counts, bad = quadrature_counts(a, b)
    assert counts.tolist() == list(range(9)) and len(bad) == 0
    counts, bad = quadrature_counts(a[::-1], b[::-1])
    assert counts.tolist() == list(range(0, -9, -1))
    a2, b2 = np.repeat(a, 3), np.repeat(b, 3)  # each state held for 3 samples
    a2[4], b2[4] = -a2[4], -b2[4]  # both flip for one sample: a glitch
    counts, bad = quadrature_counts(a2, b2)
    assert bad.tolist() == [4, 5] and counts[-1] == 8


def test_savgol_derivative_exact_on_cubics_and_lowpass():
    x = np.linspace(-1.0, 2.0, 200)
    h = x[1] - x[0]
    y = 1.0 - 2.0 * x + 0.5 * x**2 - 0.3 * x**3
    d = savgol_derivative(y, 25, 3) / h
    np.testing.assert_allclose(d, -2.0 + x - 0.9 * x**2, atol=1e-9)  # ends included
    n, cycles = 500, 4
    k = np.arange(n * cycles) / n * 2 * np.pi
    slow, fast = np.sin(3 * k), 0.5 * np.sin(40 * k)
    np.testing.assert_allclose(fft_lowpass(slow + fast, cycles, 20), slow, atol=1e-12)


# --- round trip: model -> raw file -> processed ---------------------------------------


@pytest.fixture(scope="module", params=["rigid", "dynamic"])
def round_trip(request):
    """Model traces at 300 rpm +-3 % crank-speed ripple, 2.5 N m, 111 kHz, 3 cycles:
    the rigid kinematics with an ideal clutch, and the dynamic model's steady state."""
    p = Params().replace(brake_torque=2.5)
    rig = RigCalibration(crank_index_angle=211.19, sprag_index_angle=126.966)
    tr = make_traces(p, 300.0, cycles=3, rate=111_000.0, ripple=0.03, model=request.param)
    raw = raw_from_traces(tr, rig=rig, seed=3)
    log = process_traces(decode_raw(raw, rig=rig, params=p))
    return p, rig, tr, raw, log


def test_round_trip_angles_within_one_count(round_trip):
    _, _, tr, _, log = round_trip
    assert log.n_cycles == 3 and log.points_per_rev == 500
    model = {k: np.interp(log.t, tr.t, getattr(tr, k)) for k in ("th2", "ths", "tho")}
    assert np.max(np.abs(wrap_deg(np.rad2deg(log.theta2 - model["th2"])))) < CRANK_COUNT
    assert np.max(np.abs(np.rad2deg(log.theta4 - model["ths"]))) < QUAD_COUNT
    assert np.max(np.abs(np.rad2deg(log.theta_out - model["tho"]))) < QUAD_COUNT
    # cycles start at crank angle 0 (mod 360)
    assert np.max(np.abs(wrap_deg(np.rad2deg(log.cycle("theta2")[:, 0])))) < CRANK_COUNT


def test_round_trip_speeds_and_operating_point(round_trip):
    p, _, tr, _, log = round_trip
    w2 = np.interp(log.t, tr.t, np.gradient(tr.th2, tr.t))
    w4 = np.interp(log.t, tr.t, np.gradient(tr.ths, tr.t))
    wo = np.interp(log.t, tr.t, np.gradient(tr.tho, tr.t))
    # Stated tolerances: crank speed within 0.5 %; housing and output speeds
    # within 2 % rms of their peak, 7 % at worst (where the shaft reverses or
    # the ideal clutch engages, 0.088 deg counts come far apart in time).
    assert np.max(np.abs(log.omega2 - w2)) < 0.005 * np.max(w2)
    for est, true in ((log.omega4, w4), (log.omega_out, wo)):
        assert np.max(np.abs(est - true)) < 0.07 * np.max(np.abs(true))
        assert np.sqrt(np.mean((est - true) ** 2)) < 0.02 * np.max(np.abs(true))
    assert log.rpm == pytest.approx(300.0, rel=0.01)
    assert log.brake_torque == pytest.approx(2.5, rel=0.01)
    true_ratio = (np.interp(log.t[-1], tr.t, tr.tho) - np.interp(log.t[0], tr.t, tr.tho)) / (
        np.interp(log.t[-1], tr.t, tr.th2) - np.interp(log.t[0], tr.t, tr.th2))
    assert log.speed_ratio == pytest.approx(true_ratio, rel=0.01)


def test_round_trip_through_files(round_trip, tmp_path):
    p, rig, tr, raw, log = round_trip
    from bcvt_jax._rig.synth import write_raw

    raw_path = tmp_path / "raw.txt"
    write_raw(raw_path, raw)
    from_file = read_log(raw_path, rig=rig, params=p)
    # the file rounds times to 0.1 us: the angles move by well under 1 % of a count
    np.testing.assert_allclose(from_file.theta4, log.theta4, atol=1e-5)
    assert from_file.brake_torque == pytest.approx(log.brake_torque, rel=1e-3)
    out = tmp_path / "cycles.csv"
    write_processed(out, from_file)
    assert out.read_text().splitlines()[0].startswith(
        "t,theta2,theta4,theta_out,link_force,output_torque")
    again = read_log(out)
    assert again.n_cycles == 3 and again.points_per_rev == 500
    np.testing.assert_allclose(again.theta_out, from_file.theta_out, atol=1e-6)
    np.testing.assert_allclose(again.omega4, from_file.omega4, rtol=1e-5, atol=1e-5)
    assert again.rpm == pytest.approx(from_file.rpm, rel=1e-6)
    assert again.brake_torque == pytest.approx(from_file.brake_torque, rel=0.01)
    override = read_log(out, rpm=301.0, brake_torque=2.0)
    assert (override.rpm, override.brake_torque) == (301.0, 2.0)


# --- faults injected into a real file of data/ ----------------------------------------


@pytest.fixture(scope="module")
def data_lines():
    text = DATA_RAW.read_text()
    lines = text.splitlines()
    first = next(i for i, ln in enumerate(lines) if ln[:1].isdigit())
    return lines, first


@pytest.fixture(scope="module")
def data_rig():
    return load_rig(LOGS / "true_params.toml")


def _write(tmp_path, header, rows, end="\n", name="faulty.txt"):
    path = tmp_path / name
    path.write_text("\n".join(header + rows) + end)
    return path


def _read(path, data_rig, **kw):
    p, rig = data_rig
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RigLogWarning)
        log = read_log(path, rig=rig, params=p, **kw)
    msgs = [str(w.message) for w in caught if issubclass(w.category, RigLogWarning)]
    assert msgs == list(log.warnings)
    return log, msgs


def _cells(rows):
    return [r.split("\t") for r in rows]


def _join(cells):
    return ["\t".join(c) for c in cells]


def test_clean_data_file_has_no_warnings(data_lines, data_rig, tmp_path):
    log, msgs = _read(DATA_RAW, data_rig)
    assert msgs == [] and log.n_cycles == 3
    assert log.rpm == pytest.approx(400.0, rel=1e-3)
    assert log.brake_torque == pytest.approx(2.5, rel=0.01)


def test_windows_line_ends_and_blank_lines_are_fine(data_lines, data_rig, tmp_path):
    lines, h = data_lines
    clean, _ = _read(DATA_RAW, data_rig)
    rows = list(lines[h:])
    rows.insert(5000, "")
    path = tmp_path / "crlf.txt"
    path.write_bytes(("\r\n".join(lines[:h] + rows) + "\r\n\r\n").encode())
    log, msgs = _read(path, data_rig)
    assert msgs == []
    np.testing.assert_array_equal(log.theta4, clean.theta4)


def test_glitches_are_counted_and_processed(data_lines, data_rig, tmp_path):
    lines, h = data_lines
    cells = _cells(lines[h:])
    for i in _quiet_rows(cells, (3, 4), (1000, 5000, 9000)):  # flip both channels once
        for col in (3, 4):
            cells[i][col] = f"{-float(cells[i][col]):.2f}"
    log, msgs = _read(_write(tmp_path, lines[:h], _join(cells)), data_rig)
    assert len(msgs) == 1
    assert "output-shaft encoder: 6 illegal quadrature transitions" in msgs[0]
    assert log.n_cycles == 3


def test_too_many_illegal_transitions_refused(data_lines, data_rig, tmp_path):
    lines, h = data_lines
    cells = _cells(lines[h:])
    for i in _quiet_rows(cells, (5, 6), range(100, len(cells) - 100, 400)):
        for col in (5, 6):
            cells[i][col] = f"{-float(cells[i][col]):.2f}"
    with pytest.raises(LogFormatError, match="sprag-housing encoder has .* illegal"):
        _read(_write(tmp_path, lines[:h], _join(cells)), data_rig)


def _quiet_rows(cells, cols, near):
    """Rows at or after each of ``near`` whose encoder state equals both neighbours'
    (so flipping both channels there makes exactly two illegal transitions)."""
    state = [tuple(float(r[c]) > 0 for c in cols) for r in cells]
    out = []
    for i in near:
        while not state[i - 1] == state[i] == state[i + 1]:
            i += 1
        out.append(i)
    return out


def _counter_steps(cells):
    c = np.array([int(r[9]) for r in cells])
    return c, np.flatnonzero(np.diff(c)) + 1


def test_missing_crank_index_pulse_warned(data_lines, data_rig, tmp_path):
    lines, h = data_lines
    cells = _cells(lines[h:])
    c, steps = _counter_steps(cells)
    assert len(steps) >= 3
    for i in range(steps[1], len(cells)):  # the second pulse never counted
        cells[i][9] = str(c[i] - 1)
    log, msgs = _read(_write(tmp_path, lines[:h], _join(cells)), data_rig)
    assert any("crank index pulse missing 1 times" in m for m in msgs)
    assert log.n_cycles == 3


def test_a_counter_step_off_the_turn_count_is_rejected(data_lines, data_rig, tmp_path):
    """A spurious count half way round is not taken for an index pulse: the crank
    angle stays zeroed where the counter agrees with the encoder's turns."""
    lines, h = data_lines
    clean, _ = _read(DATA_RAW, data_rig)
    cells = _cells(lines[h:])
    c, steps = _counter_steps(cells)
    mid = (steps[0] + steps[1]) // 2
    for i in range(mid, len(cells)):
        cells[i][9] = str(c[i] + 1)
    log, msgs = _read(_write(tmp_path, lines[:h], _join(cells)), data_rig)
    assert any("1 crank index counter steps away from the crank position" in m for m in msgs)
    assert log.n_cycles == 3
    np.testing.assert_allclose(log.theta2, clean.theta2, atol=1e-12)


def test_index_counter_spikes_are_rejected_and_counted(data_lines, data_rig, tmp_path):
    """A one-sample spike on the counter before the first pulse used to zero the
    crank there (141 degrees off, a cycle lost)."""
    lines, h = data_lines
    clean, _ = _read(DATA_RAW, data_rig)
    cells = _cells(lines[h:])
    c, steps = _counter_steps(cells)
    for i in (steps[0] // 2, (steps[0] + steps[1]) // 2):
        cells[i][9] = str(c[i] + 1)
    cells[steps[1] + 100][9] = "9999"
    log, msgs = _read(_write(tmp_path, lines[:h], _join(cells)), data_rig)
    assert any("3 spikes on the crank index counter (column 10) rejected" in m for m in msgs)
    assert log.n_cycles == 3
    np.testing.assert_allclose(log.theta2, clean.theta2, atol=1e-12)


def test_no_crank_index_refused(data_lines, data_rig, tmp_path):
    lines, h = data_lines
    cells = _cells(lines[h:])
    for r in cells:
        r[9] = "0"
    with pytest.raises(LogFormatError, match="crank index counter .* never steps"):
        _read(_write(tmp_path, lines[:h], _join(cells)), data_rig)


def test_no_sprag_index_zeroed_by_kinematics(data_lines, data_rig, tmp_path):
    lines, h = data_lines
    clean, _ = _read(DATA_RAW, data_rig)
    cells = _cells(lines[h:])
    for r in cells:
        r[7] = "5.00"
    log, msgs = _read(_write(tmp_path, lines[:h], _join(cells)), data_rig)
    assert len(msgs) == 1 and "sprag index pulse (column 8) never occurs" in msgs[0]
    # Matched on the backward swings (clutch overrunning): within two counts here.
    assert np.max(np.abs(np.rad2deg(log.theta4 - clean.theta4))) < 2 * QUAD_COUNT


def test_irregular_sprag_index_warned(data_lines, data_rig, tmp_path):
    lines, h = data_lines
    cells = _cells(lines[h:])
    idx = np.array([float(r[7]) for r in cells])
    first = int(np.argmax(idx < -2))
    k = first + 2000
    while float(cells[k][7]) < -2 or float(cells[k - 1][7]) < -2:
        k += 1
    cells[k][7] = "-5.00"  # a spurious pulse far from the index position
    _, msgs = _read(_write(tmp_path, lines[:h], _join(cells)), data_rig)
    assert any("sprag index pulses seen at other positions" in m for m in msgs)


def test_nan_and_short_rows(data_lines, data_rig, tmp_path):
    lines, h = data_lines
    cells = _cells(lines[h:])
    for i in (300, 301, 7000):
        cells[i][2] = "NaN"
    log, msgs = _read(_write(tmp_path, lines[:h], _join(cells)), data_rig)
    assert msgs == [f"faulty.txt: 3 rows with NaN or infinite values dropped "
                    f"(lines {h + 301}, {h + 302}, {h + 7001})"]
    rows = list(lines[h:])
    rows[500] = "\t".join(rows[500].split("\t")[:7])
    rows[600] = rows[600] + "\tx"
    _, msgs = _read(_write(tmp_path, lines[:h], rows), data_rig)
    assert msgs == [f"faulty.txt: 2 short or non-numeric rows dropped (lines {h + 501}, "
                    f"{h + 601})"]
    cells = _cells(lines[h:])
    for r in cells[::50]:
        r[2] = "nan"
    with pytest.raises(LogFormatError, match="rows hold NaN .* unusable"):
        _read(_write(tmp_path, lines[:h], _join(cells)), data_rig)


def test_wrong_column_count_refused(data_lines, data_rig, tmp_path):
    lines, h = data_lines
    rows = ["\t".join(r.split("\t")[:9]) for r in lines[h:]]
    with pytest.raises(LogFormatError, match="rows have 9 columns, a raw rig log has 10"):
        _read(_write(tmp_path, lines[:h], rows), data_rig)


def test_cut_off_mid_row_warned(data_lines, data_rig, tmp_path):
    lines, h = data_lines
    rows = list(lines[h:])
    rows[-1] = rows[-1][: len(rows[-1]) // 2]
    log, msgs = _read(_write(tmp_path, lines[:h], rows, end=""), data_rig)
    assert msgs == [f"faulty.txt: file ends mid-row (line {h + len(rows)}, cut off during "
                    "export?); that incomplete row was dropped"]
    assert log.n_cycles == 3


def test_time_not_increasing_and_empty_refused(data_lines, data_rig, tmp_path):
    lines, h = data_lines
    rows = list(lines[h:])
    rows[100], rows[101] = rows[101], rows[100]
    with pytest.raises(LogFormatError, match=f"time .* does not increase at line {h + 102};"):
        _read(_write(tmp_path, lines[:h], rows), data_rig)
    with pytest.raises(LogFormatError, match="no numeric data rows"):
        _read(_write(tmp_path, lines[:h], []), data_rig)
    with pytest.raises(LogFormatError, match="no whole crank cycle"):
        _read(_write(tmp_path, lines[:h], lines[h:h + 8000]), data_rig)  # 0.98 turn


def _processed(tmp_path, name, header, rows):
    path = tmp_path / name
    path.write_text("\n".join([header, *rows]) + "\n")
    return path


def test_processed_log_faults(tmp_path):
    src = (LOGS / "processed" / "cycles_300rpm_2.5Nm.csv").read_text().splitlines()
    head, rows = src[0], src[1:]
    bad = tmp_path / "p.csv"
    bad.write_text("\n".join([src[0].replace("theta4", "th4")] + src[1:]) + "\n")
    with pytest.raises(LogFormatError, match="lacks column.*theta4"):
        read_log(bad)
    bad.write_text(src[0] + "\n")
    with pytest.raises(LogFormatError, match="header but no data rows"):
        read_log(bad)
    bad.write_text("\n".join(src[:1000] + [src[1000].replace(",", ",nan,", 1)]) + "\n")
    with pytest.raises(LogFormatError, match="line 1001 has 11 values, the header names 10"):
        read_log(bad)
    bad.write_text("\n".join([head] + [r + ",0" for r in rows]) + "\n")  # every row
    with pytest.raises(LogFormatError, match="rows have 11 values, header names 10 columns"):
        read_log(bad)
    cells = src[1000].split(",")
    cells[2] = "nan"  # one NaN value in its place: the NaN check, not the column count
    bad.write_text("\n".join(src[:1000] + [",".join(cells)] + src[1001:]) + "\n")
    with pytest.raises(LogFormatError, match="NaN or infinite theta4 in line 1001"):
        read_log(bad)
    bad.write_text("\n".join(src[:10] + [src[10].replace(",", ",x", 1)]) + "\n")
    with pytest.raises(LogFormatError, match="line 11: 'x.*' is not a number"):
        read_log(bad)
    bad.write_bytes("\n".join(src[:10]).encode() + b"\n# r\xe9glage\n")
    with pytest.raises(LogFormatError, match="not UTF-8"):
        read_log(bad)
    table = np.loadtxt(LOGS / "processed" / "cycles_300rpm_2.5Nm.csv", delimiter=",",
                       skiprows=1)

    def variant(name, change):
        t = table.copy()
        change(t)
        path = tmp_path / name
        np.savetxt(path, t, delimiter=",", header=head, comments="", fmt="%.10g")
        return path

    def radians(t):
        t[:, 1:4] = np.deg2rad(t[:, 1:4])

    def constant(t):
        t[:, 1:] = t[0, 1:]

    def still_housing(t):
        t[:, 2] = 120.0

    def nan_torque(t):
        t[:, 5] = np.nan

    for name, change, words in [
        ("radians.csv", radians, "3.00 turns in radians: the processed log holds degrees"),
        ("constant.csv", constant, "theta2 is constant"),
        ("still.csv", still_housing, "theta4 is constant"),
        ("nan.csv", nan_torque, "column 'output_torque' holds no numbers"),
    ]:
        with pytest.raises(LogFormatError, match=words):
            read_log(variant(name, change))
    with pytest.raises(LogFormatError, match="spans 71.28 degrees: no whole crank cycle"):
        read_log(_processed(tmp_path, "fifth.csv", head, rows[:100]))  # a fifth of a turn


def test_processed_log_of_any_sampling_is_read_as_whole_cycles(tmp_path, data_rig):
    """The contract is "any number of whole crank cycles": a closing sample, other
    sampling rates and partial cycles at either end are read; their whole cycles
    give the same operating point and speed ratio as the log itself."""
    path = LOGS / "processed" / "cycles_300rpm_2.5Nm.csv"
    src = path.read_text().splitlines()
    head, rows = src[0], src[1:]
    log = read_log(path)
    assert (log.n_cycles, log.points_per_rev) == (3, 500)
    # the closing sample: the first instant of the next cycle, 1501 rows
    last, prev = (np.array(r.split(","), float) for r in (rows[-1], rows[-2]))
    closing = last + (last - prev)
    closing[1] = 360.0 * round(closing[1] / 360.0)
    closed, msgs = _read(_processed(tmp_path, "closed.csv", head,
                                    [*rows, ",".join(f"{x:.10g}" for x in closing)]), data_rig)
    assert msgs == [] and (closed.n_cycles, closed.points_per_rev) == (3, 500)
    np.testing.assert_array_equal(closed.theta_out, log.theta_out)
    for name, part, n_cycles, k, warned in [
        ("every3.csv", rows[::3], 3, 500, None),  # 166.7 rows a cycle: resampled
        ("every2.csv", rows[::2], 3, 250, None),  # 250 rows a cycle: kept
        ("tail.csv", rows[:1400], 2, 500, "partial last cycle (0.80 turn recorded)"),
        ("head.csv", rows[100:], 2, 500, "partial first cycle (0.80 turn recorded)"),
    ]:
        got, msgs = _read(_processed(tmp_path, name, head, part), data_rig)
        assert (got.n_cycles, got.points_per_rev) == (n_cycles, k), name
        assert [warned in m for m in msgs] == ([True] if warned else []), (name, msgs)
        assert got.rpm == pytest.approx(log.rpm, rel=1e-6), name
        assert got.brake_torque == pytest.approx(log.brake_torque, abs=5e-3), name
        assert got.speed_ratio == pytest.approx(log.speed_ratio, rel=2e-3), name
    # the cycle column is not trusted for the layout
    cycles = np.loadtxt(path, delimiter=",", skiprows=1)
    cycles[:, 9] = 1e15
    odd = tmp_path / "cycle.csv"
    np.savetxt(odd, cycles, delimiter=",", header=head, comments="", fmt="%.10g")
    assert read_log(odd).n_cycles == 3


def test_cli_process_messages(data_lines, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(cli, "SUBCOMMANDS", ("process", "synth"))
    lines, h = data_lines
    params = ["--params", str(LOGS / "true_params.toml")]
    cells = _cells(lines[h:])
    (i,) = _quiet_rows(cells, (3, 4), [4000])
    cells[i][3], cells[i][4] = (f"{-float(cells[i][c]):.2f}" for c in (3, 4))
    path = _write(tmp_path, lines[:h], _join(cells))
    out = tmp_path / "cycles.csv"
    assert cli.main(["process", str(path), "--out", str(out), *params]) == 0
    cap = capsys.readouterr()
    assert "bcvt: warning: faulty.txt: output-shaft encoder: 2 illegal" in cap.err
    assert "3 whole crank cycles" in cap.out and "400.00 rpm" in cap.out
    assert out.exists() and out.with_suffix(".png").stat().st_size > 10_000
    rows = ["\t".join(r.split("\t")[:9]) for r in lines[h:]]
    bad = _write(tmp_path, lines[:h], rows, name="short.txt")
    out2 = tmp_path / "never.csv"
    assert cli.main(["process", str(bad), "--out", str(out2), *params]) == 2
    err = capsys.readouterr().err
    assert err.startswith("bcvt: error: short.txt: rows have 9 columns")
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not out2.exists()
    assert cli.main(["process", str(tmp_path / "missing.txt")]) == 2
    assert "not found" in capsys.readouterr().err


def _flip_many(cells):
    for i in _quiet_rows(cells, (5, 6), range(100, len(cells) - 100, 400)):
        cells[i][5], cells[i][6] = (f"{-float(cells[i][c]):.2f}" for c in (5, 6))
    return _join(cells)


REFUSED = {
    "nine columns": (lambda cells: _join([r[:9] for r in cells]), "rows have 9 columns"),
    "no crank index": (lambda cells: _join([r[:9] + ["0"] for r in cells]), "never steps"),
    "glitch storm": (_flip_many, "illegal quadrature transitions"),
    "mostly NaN": (lambda cells: _join([r[:2] + ["nan"] + r[3:] if i % 20 == 0 else r
                                        for i, r in enumerate(cells)]), "NaN"),
    "time reversed": (lambda cells: _join(cells[::-1]), "does not increase"),
    "empty": (lambda cells: [], "no numeric data rows"),
}


@pytest.mark.parametrize("fault", sorted(REFUSED))
def test_cli_refuses_each_fault_in_one_line(fault, data_lines, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(cli, "SUBCOMMANDS", ("process", "synth"))
    lines, h = data_lines
    make, expected = REFUSED[fault]
    path = _write(tmp_path, lines[:h], make(_cells(lines[h:])))
    out = tmp_path / "cycles.csv"
    code = cli.main(["process", str(path), "--out", str(out), "--params",
                     str(LOGS / "true_params.toml")])
    err = capsys.readouterr().err
    assert code == 2 and not out.exists()
    assert err.startswith("bcvt: error: faulty.txt: ") and expected in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
