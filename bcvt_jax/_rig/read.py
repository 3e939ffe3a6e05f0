"""Reading and decoding the rig's raw DAQ export (docs/formats.md, "Rig log, raw").

The raw file is tab-delimited text: leading non-numeric lines (titles, channel
names) are skipped, then 10 columns per sample. :func:`read_raw` parses it
fast (one C-level pass over the text), :func:`decode_raw` turns the encoder
square waves and bridge voltages into angles [rad], force [N] and torque
[N m] per sample, zeroed at the index pulses with the calibration constants of
the parameter file's ``[rig]`` table (:class:`RigCalibration`).

Encoder conventions (shared with the synthetic-log generator):

- crank: one channel, both edges counted (``2 * cycles_per_rev`` per turn);
  the crank index lies mid-way between a rising and the next falling edge of
  channel A, at crank angle ``crank_index_angle``;
- output shaft and sprag housing: x4 quadrature, A leads B for forward
  rotation; the housing index is one quadrature state wide (A and B high),
  centred on housing angle ``sprag_index_angle``.

Faults that leave the rest usable become warnings (:class:`RigLogWarning`,
also collected in ``RawTraces.warnings``); the others raise
:class:`~bcvt_jax.LogFormatError` with one line.
"""

from __future__ import annotations

import dataclasses
import io
import math
import os
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .._errors import BcvtWarning, LogFormatError, ParameterError
from .._io import load_numbers
from .._model.params import Params
from .signal import savgol_derivative

N_COLUMNS = 10
COLUMN_NAMES = (
    "time [s]", "crank encoder A [V]", "link gauge [V]", "output encoder A [V]",
    "output encoder B [V]", "sprag encoder A [V]", "sprag encoder B [V]",
    "sprag index [V]", "torque gauge [V]", "crank index counter",
)
# A few bad rows are dropped with a warning; more than this fraction is refused.
MAX_BAD_FRACTION = 0.01
INDEX_THRESHOLD = -2.0  # V: the sprag index pulse is negative, below -2 V
# Zeroing a housing that never passes its index: resampling and smoothing.
ZERO_POINTS_PER_REV = 1000
ZERO_WINDOW = 41


class RigLogWarning(BcvtWarning):
    """A fault in a rig log that was worked around (counts in the message)."""


class CalibrationWarning(BcvtWarning):
    """A raw rig log decoded with the default rig calibration (no ``[rig]`` table)."""


@dataclasses.dataclass(frozen=True)
class RigCalibration:
    """Rig calibration constants, the ``[rig]`` table of a parameter file.

    Attributes:
        crank_index_angle: crank angle th2 at the crank index pulse [deg].
        sprag_index_angle: housing angle th4 at the sprag index pulse [deg].
        link_force_per_volt: link strain-gauge bridge factor [N/V].
        torque_per_volt: output-torque bridge factor [N m/V].
        cycles_per_rev: encoder cycles per revolution (all three encoders).
    """

    crank_index_angle: float = 0.0
    sprag_index_angle: float = 127.0
    link_force_per_volt: float = 628.1
    torque_per_volt: float = 77.52
    cycles_per_rev: int = 1024

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


_RIG_KEYS = {f.name: f.type for f in dataclasses.fields(RigCalibration)}


def rig_calibration(table: Mapping[str, Any] | None = None) -> RigCalibration:
    """Build and check a :class:`RigCalibration` from a ``[rig]`` table.

    Missing keys take the docs/formats.md defaults; unknown keys, wrong types and
    non-physical values raise :class:`~bcvt_jax.ParameterError` naming the key.
    """
    table = {} if table is None else table
    if not isinstance(table, Mapping):
        raise ParameterError("[rig] must be a table of calibration constants")
    values: dict[str, Any] = {}
    for key, value in table.items():
        if key not in _RIG_KEYS:
            raise ParameterError(
                f"[rig]: unknown key {key!r} (known: {', '.join(_RIG_KEYS)})"
            )
        if key == "cycles_per_rev":
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ParameterError(
                    f"[rig]: 'cycles_per_rev' must be a positive whole number, got {value!r}"
                )
        else:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParameterError(f"[rig]: {key!r} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ParameterError(f"[rig]: {key!r} must be finite, got {value!r}")
            if key.endswith("_per_volt") and value == 0:
                raise ParameterError(f"[rig]: {key!r} must not be zero")
            value = float(value)
        values[key] = value
    return RigCalibration(**values)


def load_rig(path: str | os.PathLike | None) -> tuple[Params, RigCalibration | None]:
    """Parameters and rig calibration of a parameter file: ``(Params(), None)``
    without a file, the calibration None where the file has no ``[rig]`` table
    (raw logs read with None are decoded with the defaults, and warned of)."""
    from .._model.params import read_parameter_file

    if path is None:
        return Params(), None
    p, tables = read_parameter_file(path)
    if "rig" not in tables:
        return p, None
    try:
        return p, rig_calibration(tables["rig"])
    except ParameterError as e:
        raise ParameterError(f"{Path(path).name}: {e}") from None


# ---------------------------------------------------------------------------
# Text parsing


def _is_number(field: str) -> bool:
    try:
        float(field)
    except ValueError:
        return False
    return True


def _warn(messages: list[str], message: str) -> None:
    messages.append(message)
    warnings.warn(message, RigLogWarning, stacklevel=3)


def _lines_preview(line_numbers: np.ndarray, limit: int = 5) -> str:
    shown = ", ".join(str(int(n)) for n in line_numbers[:limit])
    return shown + (", ..." if len(line_numbers) > limit else "")


def read_raw(path: str | os.PathLike) -> tuple[np.ndarray, tuple[str, ...]]:
    """Parse a raw DAQ export into an ``(n_samples, 10)`` float array.

    Returns the array and the warnings raised (rows dropped, cut-off end).
    Leading non-numeric lines are skipped. Raises
    :class:`~bcvt_jax.LogFormatError` for a wrong column count, too many bad
    rows, no data or a time column that does not increase.
    """
    path = Path(path)
    name = path.name
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise LogFormatError(f"rig log {str(path)!r} not found") from None
    except IsADirectoryError:
        raise LogFormatError(f"rig log {str(path)!r} is a directory, not a file") from None
    messages: list[str] = []

    # Skip the header: leading lines that are not all numbers.
    pos, header_lines = 0, 0
    while pos < len(raw):
        end = raw.find(b"\n", pos)
        end = len(raw) if end < 0 else end
        fields = raw[pos:end].decode("latin-1").split()
        if fields and all(_is_number(f) for f in fields):
            break
        pos, header_lines = end + 1, header_lines + 1
    body = raw[pos:]
    if not body.strip():
        raise LogFormatError(f"{name}: no numeric data rows found (is this a DAQ export?)")

    tail = body.rstrip()  # trailing blank lines and line ends (CR LF too)
    if b"\n" not in body[len(tail):]:  # the last row has no line end: cut off?
        last_start = tail.rfind(b"\n") + 1
        if len(tail[last_start:].split()) != N_COLUMNS:
            line_no = header_lines + tail.count(b"\n") + 1
            _warn(messages, f"{name}: file ends mid-row (line {line_no}, cut off during "
                            "export?); that incomplete row was dropped")
            tail = tail[:last_start].rstrip()
    body = tail + b"\n"
    n_rows = body.count(b"\n")

    # numpy's C parser is the fastest reader here (about 0.7 s per 1e7 values on
    # one core); on any irregular row fall back to a row-by-row pass that names it.
    try:
        data = load_numbers(io.BytesIO(body))
        if data.shape != (n_rows, N_COLUMNS):
            data = None
    except ValueError:
        data = None
    if data is None:
        data, line_of = _parse_slowly(body.decode("latin-1"), name, header_lines, messages)
    else:
        line_of = header_lines + 1 + np.arange(len(data))

    bad = ~np.all(np.isfinite(data), axis=1)
    if bad.any():
        lines = line_of[bad]
        if bad.mean() > MAX_BAD_FRACTION:
            raise LogFormatError(
                f"{name}: {int(bad.sum())} of {len(data)} rows hold NaN or infinite values "
                f"(first at line {lines[0]}); the log is unusable"
            )
        _warn(messages, f"{name}: {int(bad.sum())} rows with NaN or infinite values dropped "
                        f"(lines {_lines_preview(lines)})")
        data, line_of = data[~bad], line_of[~bad]
    if len(data) < 2:
        raise LogFormatError(f"{name}: fewer than 2 usable data rows")
    dt = np.diff(data[:, 0])
    if np.any(dt <= 0):
        i = int(np.flatnonzero(dt <= 0)[0]) + 1
        raise LogFormatError(
            f"{name}: time (column 1) does not increase at line {line_of[i]}; "
            "is this one continuous recording?"
        )
    return data, tuple(messages)


def _parse_slowly(body: str, name: str, header_lines: int, messages: list[str]):
    """Row-by-row parse that finds the bad rows (wrong field count, not numbers).

    Returns the good rows and their line numbers in the file.
    """
    rows, good_lines, bad_lines, widths = [], [], [], []
    lines = body.split("\n")
    for i, line in enumerate(lines):
        fields = line.split()
        if not fields:  # blank line
            continue
        widths.append(len(fields))
        try:
            values = [float(f) for f in fields]
        except ValueError:
            values = None
        if values is None or len(values) != N_COLUMNS:
            bad_lines.append(header_lines + 1 + i)
        else:
            rows.append(values)
            good_lines.append(header_lines + 1 + i)
    widths_arr = np.asarray(widths)
    typical = int(np.bincount(widths_arr).argmax()) if len(widths_arr) else 0
    if typical != N_COLUMNS:
        raise LogFormatError(
            f"{name}: rows have {typical} columns, a raw rig log has {N_COLUMNS} "
            f"({', '.join(COLUMN_NAMES)})"
        )
    bad = np.asarray(bad_lines)
    if len(bad) > MAX_BAD_FRACTION * len(widths):
        raise LogFormatError(
            f"{name}: {len(bad)} of {len(widths)} rows are short or not numbers "
            f"(first at line {bad[0]}); the log is unusable"
        )
    if len(bad):
        _warn(messages, f"{name}: {len(bad)} short or non-numeric rows dropped "
                        f"(lines {_lines_preview(bad)})")
    return np.asarray(rows, dtype=float).reshape(-1, N_COLUMNS), np.asarray(good_lines)


# ---------------------------------------------------------------------------
# Decoding


@dataclasses.dataclass(frozen=True)
class RawTraces:
    """Decoded signals at every DAQ sample (SI units, model angles).

    Attributes:
        t: sample times [s], shape (n,).
        th2_edge_t, th2_edge: crank encoder edge times [s] and crank angles
            there [rad] (edge-interpolated crank angle; strictly increasing).
        th2: crank angle at the samples [rad], interpolated between edges.
        th4: sprag-housing angle [rad].
        tho: output-shaft angle, zero at the first sample [rad].
        link_force: connecting-link force [N].
        output_torque: output (brake) torque [N m].
        warnings: one line per fault worked around.
    """

    t: np.ndarray
    th2_edge_t: np.ndarray
    th2_edge: np.ndarray
    th2: np.ndarray
    th4: np.ndarray
    tho: np.ndarray
    link_force: np.ndarray
    output_torque: np.ndarray
    warnings: tuple[str, ...] = ()


def quadrature_counts(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x4 quadrature decode of channels ``a``, ``b`` [V] (A leads B forward).

    Returns counts per sample (starting at 0) and the sample indices of illegal
    transitions (both channels changed between two samples), which add no count.
    """
    state = (a > 0).astype(np.int8) * 2 + (b > 0).astype(np.int8)
    # Gray sequence forward: (A,B) = 10 -> 11 -> 01 -> 00 -> 10 ...
    position = np.array([3, 2, 0, 1], dtype=np.int8)[state]
    d = np.diff(position) % 4
    step = np.zeros(len(d), dtype=np.int64)
    step[d == 1] = 1
    step[d == 3] = -1
    counts = np.concatenate([[0], np.cumsum(step)])
    return counts, np.flatnonzero(d == 2) + 1


def _illegal_message(what: str, t: np.ndarray, idx: np.ndarray) -> str:
    times = ", ".join(f"{t[i]:.6g}" for i in idx[:5]) + (", ..." if len(idx) > 5 else "")
    return (f"{what} encoder: {len(idx)} illegal quadrature transitions (both channels changed "
            f"in one sample; electrical noise or too low a sample rate) at t = {times} s; "
            f"angles after them may be off by up to {2 * len(idx)} counts")


def _check_illegal(what, t, idx, counts, name, messages):
    if len(idx) == 0:
        return
    moves = max(int(np.count_nonzero(np.diff(counts))), 1)
    if len(idx) > max(10, MAX_BAD_FRACTION * moves):
        raise LogFormatError(
            f"{name}: {what} encoder has {len(idx)} illegal quadrature transitions "
            f"(first at t = {t[idx[0]]:.6g} s) against {moves} legal ones: "
            "raise the sample rate or check the encoder wiring"
        )
    _warn(messages, f"{name}: " + _illegal_message(what, t, idx))


def _crank_angle(t, a, counter, rig, name, messages):
    """Edge times [s] and crank angles there [rad], zeroed at the first index pulse."""
    high = a > 0
    edges = np.flatnonzero(np.diff(high.astype(np.int8))) + 1
    if len(edges) < 2:
        raise LogFormatError(
            f"{name}: crank encoder (column 2) shows no edges; is the crank turning "
            "and the channel connected?"
        )
    counter, spikes = _despike(counter)
    if len(spikes):
        _warn(messages, f"{name}: {len(spikes)} spikes on the crank index counter (column 10) "
                        f"rejected (first at t = {t[spikes[0]]:.6g} s)")
    steps = np.flatnonzero(np.diff(counter) != 0) + 1
    if len(steps) == 0:
        raise LogFormatError(
            f"{name}: crank index counter (column 10) never steps, so the crank angle "
            "cannot be zeroed; record at least one full crank turn with the counter connected"
        )
    per_rev = 2 * rig.cycles_per_rev
    edge_number = np.arange(1, len(edges) + 1)  # edge k is the k-th seen
    k_at_step = np.searchsorted(edges, steps, side="right")  # edges at or before each step
    # a counter step is an index pulse only where it agrees with the encoder's turn
    # count: at the crank position (edge number modulo a turn) most steps share
    phase = k_at_step % per_rev
    off = (phase - np.bincount(phase, minlength=per_rev).argmax()) % per_rev
    agree = np.minimum(off, per_rev - off) <= 2
    if not agree.all():
        _warn(messages, f"{name}: {int((~agree).sum())} crank index counter steps away from "
                        "the crank position of the others rejected (first at t = "
                        f"{t[steps[~agree][0]]:.6g} s)")
        steps, k_at_step = steps[agree], k_at_step[agree]
    jumps = np.diff(counter)[steps - 1]
    between = np.diff(k_at_step)
    odd_jump = np.flatnonzero(jumps != 1)
    odd_rev = np.flatnonzero(between != per_rev * jumps[1:])
    missed = np.flatnonzero((np.abs(between - 2 * per_rev) <= 2) & (jumps[1:] == 1))
    if len(missed):
        _warn(messages, f"{name}: crank index pulse missing {len(missed)} times (a turn of "
                        f"{2 * per_rev} edges between counter steps, first after "
                        f"t = {t[steps[missed[0]]]:.6g} s); zeroed at the first pulse")
    odd_rev = np.setdiff1d(odd_rev, missed)
    if len(odd_jump) or len(odd_rev):
        bad = np.union1d(odd_jump, odd_rev + 1)
        _warn(messages, f"{name}: {len(bad)} irregular crank index pulses (counter jumps other "
                        f"than +1 or turns of other than {per_rev} edges, first near "
                        f"t = {t[steps[bad[0]]]:.6g} s); zeroed at the first pulse")
    edge_t = 0.5 * (t[edges - 1] + t[edges])
    # Edge k_at_step[0] is the last one before the index, half an edge spacing before it.
    th2 = (np.deg2rad(rig.crank_index_angle)
           + (edge_number - k_at_step[0] - 0.5) * (2 * np.pi / per_rev))
    # Whole turns are not observable: count them so that the first edge lies in [0, 2 pi).
    return edge_t, th2 - 2 * np.pi * np.floor(th2[0] / (2 * np.pi))


#: Longest run of samples [-] a counter may hold a wrong value for and be taken as a spike.
SPIKE_SAMPLES = 3


def _despike(counter: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The counter with spikes removed (runs of at most :data:`SPIKE_SAMPLES`
    samples after which it returns to the value before them), and where they began."""
    starts = np.concatenate([[0], np.flatnonzero(np.diff(counter)) + 1])
    if len(starts) < 3:
        return counter, np.array([], int)
    ends = np.concatenate([starts[1:], [len(counter)]])
    values = counter[starts]
    spike = np.zeros(len(starts), bool)
    spike[1:-1] = ((ends - starts)[1:-1] <= SPIKE_SAMPLES) & (values[:-2] == values[2:])
    clean = counter.copy()
    for j in np.flatnonzero(spike):
        clean[starts[j]:ends[j]] = values[j - 1]
    return clean, starts[spike]


def _sprag_angle(t, counts, index, th2, p, rig, name, messages):
    """Housing angle [rad] at the samples, zeroed at the index (or the kinematics)."""
    from .._model.kinematics import fourbar

    per_count = 2 * np.pi / (4 * rig.cycles_per_rev)
    active = index < INDEX_THRESHOLD
    if active.any():
        first = int(np.argmax(active))
        c0 = counts[first]
        starts = np.flatnonzero(np.diff(active.astype(np.int8)) == 1) + 1
        starts = np.union1d(starts, [first])
        off = (counts[starts] - c0 + 2 * rig.cycles_per_rev) % (4 * rig.cycles_per_rev)
        off = off - 2 * rig.cycles_per_rev
        wrong = np.flatnonzero(np.abs(off) > 1)
        if len(wrong):
            _warn(messages, f"{name}: {len(wrong)} of {len(starts)} sprag index pulses seen at "
                            f"other positions (up to {int(np.abs(off).max())} counts off, first "
                            f"at t = {t[starts[wrong[0]]]:.6g} s): lost counts or a loose "
                            "encoder; zeroed at the first pulse")
        return np.deg2rad(rig.sprag_index_angle) + (counts - c0) * per_count
    # No index pulse: zero by matching the model where the housing swings back.
    # There the sprag clutch overruns, so the spring torque only accelerates the
    # housing: th4k - ths = (J_sprag a - c_spring (w4k - ws)) / k_spring.
    rel = counts * per_count
    turns = (th2[-1] - th2[0]) / (2 * np.pi)
    tu = np.linspace(t[0], t[-1], max(int(turns * ZERO_POINTS_PER_REV), 2 * ZERO_WINDOW))
    h = tu[1] - tu[0]
    th2_u = np.interp(tu, t, th2)
    r = np.interp(tu, t, rel)
    ws = savgol_derivative(r, ZERO_WINDOW, 3) / h
    acc = savgol_derivative(ws, ZERO_WINDOW, 3) / h
    fb = fourbar(p, th2_u)
    w4k = np.asarray(fb.k24) * np.gradient(th2_u, tu)
    back = ws < -0.2 * np.max(np.abs(ws))
    if not back.any():
        raise LogFormatError(
            f"{name}: sprag index (column 8) never pulses and the housing never swings back, "
            "so its angle cannot be zeroed; record whole crank turns"
        )
    J, k, c = float(p.J_sprag), float(p.k_spring), float(p.c_spring)
    deflection = (J * acc - c * (w4k - ws)) / k
    offset = float(np.median((np.asarray(fb.th4) - deflection - r)[back]))
    _warn(messages, f"{name}: sprag index pulse (column 8) never occurs (the housing did not "
                    "swing through it); housing angle zeroed instead by matching the model "
                    "(rigid linkage, spring and housing inertia of --params) on the backward "
                    "swings, where the clutch overruns")
    return rel + offset


def decode_raw(data: np.ndarray, *, rig: RigCalibration | None = None,
               params: Params | None = None, name: str = "rig log",
               warnings_so_far: tuple[str, ...] = ()) -> RawTraces:
    """Decode a raw ``(n, 10)`` DAQ array (see :func:`read_raw`) into :class:`RawTraces`.

    ``params`` (the linkage) is only used when the sprag index never pulses.
    """
    rig = RigCalibration() if rig is None else rig
    params = Params() if params is None else params
    data = np.asarray(data, dtype=float)
    if data.ndim != 2 or data.shape[1] != N_COLUMNS:
        got = data.shape[1] if data.ndim == 2 else data.ndim
        raise LogFormatError(f"{name}: a raw rig log has {N_COLUMNS} columns "
                             f"({', '.join(COLUMN_NAMES)}), got {got}")
    messages = list(warnings_so_far)
    t = data[:, 0]
    edge_t, edge_th2 = _crank_angle(t, data[:, 1], np.rint(data[:, 9]).astype(np.int64),
                                    rig, name, messages)
    th2 = np.interp(t, edge_t, edge_th2)
    out_counts, out_bad = quadrature_counts(data[:, 3], data[:, 4])
    _check_illegal("output-shaft", t, out_bad, out_counts, name, messages)
    spr_counts, spr_bad = quadrature_counts(data[:, 5], data[:, 6])
    _check_illegal("sprag-housing", t, spr_bad, spr_counts, name, messages)
    th4 = _sprag_angle(t, spr_counts, data[:, 7], th2, params, rig, name, messages)
    tho = out_counts * (2 * np.pi / (4 * rig.cycles_per_rev))
    return RawTraces(
        t=t, th2_edge_t=edge_t, th2_edge=edge_th2, th2=th2, th4=th4, tho=tho,
        link_force=data[:, 2] * rig.link_force_per_volt,
        output_torque=data[:, 8] * rig.torque_per_volt,
        warnings=tuple(messages),
    )
