"""Processing rig logs into clean per-cycle traces (docs/formats.md, "Rig log, processed").

:func:`process_traces` splits decoded samples (:class:`~bcvt_jax.RawTraces`)
into whole crank cycles, resamples each to ``points_per_rev`` instants evenly
spaced in time (the seed used 500), estimates speeds by local polynomial
(Savitzky-Golay) differentiation, optionally low-passes force and torque by
FFT at a multiple of the crank frequency (seed: 20x) and reads the operating
point from the data. :func:`read_log` does all of it from a file, raw or
processed; :func:`write_processed` writes the processed CSV.
"""

from __future__ import annotations

import dataclasses
import io
import os
import warnings
from pathlib import Path

import numpy as np

from .._errors import LogFormatError
from .._io import atomic_write, load_numbers
from .._model.params import Params
from .read import (
    CalibrationWarning,
    RawTraces,
    RigCalibration,
    _warn,
    decode_raw,
    read_raw,
)
from .signal import fft_lowpass, savgol_derivative

PROCESSED_COLUMNS = ("t", "theta2", "theta4", "theta_out", "link_force", "output_torque")
# Optional columns written after the six of docs/formats.md.
EXTRA_COLUMNS = ("omega2", "omega4", "omega_out", "cycle")
# The output "turns" where its speed exceeds this fraction of its peak speed.
TURNING_FRACTION = 0.25


@dataclasses.dataclass(frozen=True)
class ProcessedLog:
    """Clean traces of whole crank cycles and the operating point of one log.

    Angles are model angles in radians here (the processed CSV holds degrees):
    ``theta2`` is the crank angle, unwrapped, with cycle ``k`` starting where
    ``theta2 = 2 pi m_k``; ``theta_out`` is zero at the first sample of the raw
    record. Every array has shape ``(n_cycles * points_per_rev,)``; row
    ``k * points_per_rev + j`` is instant ``j`` of cycle ``k`` (evenly spaced in
    time over the cycle, its end not repeated).

    Attributes:
        t: time since the start of the raw record [s].
        theta2, theta4, theta_out: crank, sprag-housing and output angles [rad].
        link_force: connecting-link force F3 [N].
        output_torque: output (brake) torque [N m].
        omega2, omega4, omega_out: their speeds [rad/s].
        rpm: operating point, mean crank speed [rev/min].
        brake_torque: operating point, mean output torque while the output
            turns [N m].
        points_per_rev: instants per crank cycle.
        warnings: faults worked around while reading, one line each.
        source: the file it came from.
    """

    t: np.ndarray
    theta2: np.ndarray
    theta4: np.ndarray
    theta_out: np.ndarray
    link_force: np.ndarray
    output_torque: np.ndarray
    omega2: np.ndarray
    omega4: np.ndarray
    omega_out: np.ndarray
    rpm: float
    brake_torque: float
    points_per_rev: int
    warnings: tuple[str, ...] = ()
    source: str = ""

    @property
    def n_cycles(self) -> int:
        return len(self.t) // self.points_per_rev

    @property
    def speed_ratio(self) -> float:
        """Output rotation / crank rotation over the whole cycles [-].

        The samples stop one instant short of the last cycle's end (its end is
        not repeated), so each rotation is completed by its advance over that
        final instant, taken from the same instant of the earlier cycles (the
        motion repeats; with one cycle, from the instant before). Without it the
        ratio was that of a span short of its last 1/(n_cycles * points_per_rev),
        over which the output, released near crank angle 0, barely moves: high by
        up to that fraction (6.7e-4 for 3 cycles of 500), which biased fitted
        bearing drag by two standard errors (optimize/calibrate_uncertainty.py).
        """
        k, n = self.points_per_rev, self.n_cycles

        def whole(a):
            a = np.asarray(a)
            ends = k * np.arange(1, n)  # the first instants of cycles 2 .. n
            last = np.mean(a[ends] - a[ends - 1]) if n > 1 else a[-1] - a[-2]
            return a[-1] - a[0] + last

        return float(whole(self.theta_out) / whole(self.theta2))

    def cycle(self, name: str) -> np.ndarray:
        """Array ``name`` reshaped to ``(n_cycles, points_per_rev)``."""
        return np.asarray(getattr(self, name)).reshape(self.n_cycles, self.points_per_rev)


# ---------------------------------------------------------------------------
# Numerical tools


def _window_mean(t: np.ndarray, y: np.ndarray, centres: np.ndarray, width: np.ndarray):
    """Mean of samples ``y(t)`` over windows ``centres +- width/2`` (anti-alias)."""
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))])
    lo = np.clip(centres - 0.5 * width, t[0], t[-1])
    hi = np.clip(centres + 0.5 * width, t[0], t[-1])
    return (np.interp(hi, t, cum) - np.interp(lo, t, cum)) / np.maximum(hi - lo, 1e-300)


# ---------------------------------------------------------------------------
# Processing


def _cycle_instants(starts: np.ndarray, points_per_rev: int) -> np.ndarray:
    """``points_per_rev`` instants of each cycle, evenly spaced in time from its start
    (``starts``: the times cycles begin, and the end of the last), its end not repeated."""
    j = np.arange(points_per_rev) / points_per_rev
    return (starts[:-1, None] + np.diff(starts)[:, None] * j[None, :]).ravel()


def brake_torque_of(output_torque: np.ndarray, omega_out: np.ndarray,
                    name: str = "rig log") -> float:
    """Brake torque [N m] of a log: the mean output torque where the output
    turns faster than ``TURNING_FRACTION`` of its peak speed (as the seed did)."""
    peak = float(np.max(omega_out))
    if not peak > 0.0:
        raise LogFormatError(
            f"{name}: the output shaft never turns, so the brake torque cannot be read "
            "from the log; give it explicitly (--brake-torque)"
        )
    return float(np.mean(output_torque[omega_out > TURNING_FRACTION * peak]))


def process_traces(tr: RawTraces, *, points_per_rev: int = 500, lowpass: float | None = 20.0,
                   savgol_window: int = 25, savgol_order: int = 3, rpm: float | None = None,
                   brake_torque: float | None = None, name: str = "rig log") -> ProcessedLog:
    """Whole crank cycles of decoded traces, resampled and cleaned.

    Args:
        tr: decoded samples.
        points_per_rev: instants per crank cycle.
        lowpass: FFT low-pass of force and torque at this multiple of the crank
            frequency; ``None`` or 0 keeps them unfiltered (window-averaged only).
        savgol_window, savgol_order: the local polynomial of the speed estimates.
        rpm, brake_torque: override the operating point read from the data.
    """
    if points_per_rev < 8:
        raise LogFormatError(f"points per revolution must be at least 8, got {points_per_rev}")
    two_pi = 2 * np.pi
    m0 = int(np.ceil(tr.th2_edge[0] / two_pi))
    m1 = int(np.floor(tr.th2_edge[-1] / two_pi))
    if m1 - m0 < 1:
        turns = (tr.th2_edge[-1] - tr.th2_edge[0]) / two_pi
        raise LogFormatError(
            f"{name}: no whole crank cycle in the log ({turns:.2f} turns recorded); "
            "record at least two crank turns"
        )
    starts = np.interp(two_pi * np.arange(m0, m1 + 1), tr.th2_edge, tr.th2_edge_t)
    ts = _cycle_instants(starts, points_per_rev)
    period = np.diff(starts)
    width = np.repeat(period / points_per_rev, points_per_rev)
    n_cycles = len(period)

    theta2 = np.interp(ts, tr.th2_edge_t, tr.th2_edge)
    theta4 = np.interp(ts, tr.t, tr.th4)
    theta_out = np.interp(ts, tr.t, tr.tho)
    force = _window_mean(tr.t, tr.link_force, ts, width)
    torque = _window_mean(tr.t, tr.output_torque, ts, width)

    dt = savgol_derivative(ts, savgol_window, savgol_order)
    omega2, omega4, omega_out = (savgol_derivative(a, savgol_window, savgol_order) / dt
                                 for a in (theta2, theta4, theta_out))
    if rpm is None:
        rpm = 60.0 * n_cycles / (starts[-1] - starts[0])
    if brake_torque is None:
        brake_torque = brake_torque_of(torque, omega_out, name)
    if lowpass:
        force = fft_lowpass(force, n_cycles, lowpass)
        torque = fft_lowpass(torque, n_cycles, lowpass)
    return ProcessedLog(
        t=ts, theta2=theta2, theta4=theta4, theta_out=theta_out, link_force=force,
        output_torque=torque, omega2=omega2, omega4=omega4, omega_out=omega_out,
        rpm=float(rpm), brake_torque=float(brake_torque), points_per_rev=points_per_rev,
        warnings=tr.warnings, source=name,
    )


# ---------------------------------------------------------------------------
# Files


def write_processed(path: str | os.PathLike, log: ProcessedLog) -> None:
    """Write the processed CSV (degrees; the six docs/formats.md columns, then
    omega2, omega4, omega_out [rad/s] and the cycle number), whole or not at all."""
    cycle = np.repeat(np.arange(log.n_cycles), log.points_per_rev)
    cols = np.column_stack([
        log.t, np.rad2deg(log.theta2), np.rad2deg(log.theta4), np.rad2deg(log.theta_out),
        log.link_force, log.output_torque, log.omega2, log.omega4, log.omega_out, cycle,
    ])
    buf = io.StringIO()
    buf.write(",".join(PROCESSED_COLUMNS + EXTRA_COLUMNS) + "\n")
    np.savetxt(buf, cols, delimiter=",",
               fmt=["%.8f", "%.5f", "%.5f", "%.5f", "%.5g", "%.5g", "%.6g", "%.6g", "%.6g", "%d"])
    atomic_write(path, buf.getvalue())


def _bad_processed_line(lines: list[str], width: int) -> str:
    """What is wrong with the first unreadable data line of a processed CSV."""
    for i, line in enumerate(lines[1:], start=2):
        fields = line.split(",")
        if len(fields) != width:
            return f"line {i} has {len(fields)} values, the header names {width} columns"
        for f in fields:
            try:
                float(f)
            except ValueError:
                return f"line {i}: {f.strip()!r} is not a number"
    return "unreadable processed log"


#: Most rows a processed log may hold (about 0.5 GB of numbers).
MAX_ROWS = 5_000_000


def _read_processed(path: Path, *, points_per_rev: int, savgol_window: int, savgol_order: int,
                    rpm, brake_torque) -> ProcessedLog:
    name, size = path.name, path.stat().st_size
    if size > 200 * MAX_ROWS:
        raise LogFormatError(f"{name}: {size / 1e9:.1f} GB is more than a processed log "
                             f"holds (at most {MAX_ROWS} rows)")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise LogFormatError(f"{name}: not UTF-8 text (byte {e.start}); save it as UTF-8 "
                             "CSV") from None
    lines = [ln for ln in text.splitlines() if ln.strip()]
    header = [h.strip() for h in lines[0].split(",")]
    missing = [c for c in PROCESSED_COLUMNS if c not in header]
    if missing:
        raise LogFormatError(f"{name}: processed log lacks column(s) {', '.join(missing)} "
                             f"(header must start {','.join(PROCESSED_COLUMNS)})")
    if len(lines) < 2:
        raise LogFormatError(f"{name}: processed log has a header but no data rows")
    if len(lines) > MAX_ROWS + 1:
        raise LogFormatError(f"{name}: {len(lines) - 1} rows; a processed log holds at most "
                             f"{MAX_ROWS}")
    try:
        data = load_numbers(io.StringIO("\n".join(lines[1:])), delimiter=",")
    except ValueError:
        raise LogFormatError(f"{name}: {_bad_processed_line(lines, len(header))}") from None
    if data.shape[1] != len(header):
        raise LogFormatError(f"{name}: rows have {data.shape[1]} values, header names "
                             f"{len(header)} columns")
    col = {h: data[:, i] for i, h in enumerate(header) if h != "cycle"}
    for h, v in col.items():
        if not np.isfinite(v).any():
            raise LogFormatError(f"{name}: column {h!r} holds no numbers (all NaN)")
        if not np.isfinite(v).all():
            row = int(np.flatnonzero(~np.isfinite(v))[0]) + 2
            raise LogFormatError(f"{name}: NaN or infinite {h} in line {row}")
    messages: list[str] = []
    col, n, cycle_rpm = _whole_cycles(col, name, points_per_rev, messages)
    for h in ("theta4", "link_force", "output_torque"):
        if np.ptp(col[h]) == 0:
            if h == "theta4":
                raise LogFormatError(f"{name}: theta4 is constant: the sprag-housing encoder "
                                     "recorded nothing")
            _warn(messages, f"{name}: {h} is constant ({col[h][0]:g}): is the sensor "
                            "connected?")
    t = col["t"]
    dt = savgol_derivative(t, savgol_window, savgol_order)
    angles = {k: np.deg2rad(col[k]) for k in ("theta2", "theta4", "theta_out")}
    speeds = {}
    for ang, om in (("theta2", "omega2"), ("theta4", "omega4"), ("theta_out", "omega_out")):
        speeds[om] = col[om] if om in col else (
            savgol_derivative(angles[ang], savgol_window, savgol_order) / dt)
    if rpm is None:
        rpm = cycle_rpm
    if brake_torque is None:
        brake_torque = brake_torque_of(col["output_torque"], speeds["omega_out"], name)
    return ProcessedLog(
        t=t, **angles, link_force=col["link_force"], output_torque=col["output_torque"],
        **speeds, rpm=float(rpm), brake_torque=float(brake_torque), points_per_rev=n,
        warnings=tuple(messages), source=name,
    )


def _whole_cycles(col: dict, name: str, points_per_rev: int,
                  messages: list[str]) -> tuple[dict, int, float]:
    """The whole crank cycles of a processed log's columns (degrees), each on
    instants evenly spaced in time, its end not repeated; with the instants per
    cycle and the mean crank speed over the cycles [rpm]. Rows already laid out
    so are kept as they are; any other sampling is resampled to
    ``points_per_rev`` instants per cycle. A closing sample at the end of the
    last cycle is accepted; partial cycles at either end are left out with a
    warning."""
    t, deg = col["t"], col["theta2"]
    if np.any(np.diff(t) <= 0):
        row = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 3
        raise LogFormatError(f"{name}: time does not increase at line {row}")
    span = deg[-1] - deg[0]
    if np.ptp(deg) == 0:
        raise LogFormatError(f"{name}: theta2 is constant: the crank encoder recorded nothing")
    if np.any(np.diff(deg) <= 0) or span < 360.0 * (1 - 1e-6):
        rpm_if_radians = 60.0 * span / (2 * np.pi) / (t[-1] - t[0])
        if 0 < span < 360.0 and span >= 2 * np.pi * 0.99 and 5 < rpm_if_radians < 5000:
            raise LogFormatError(
                f"{name}: theta2 spans {span:.3g}, less than one turn in degrees but "
                f"{span / (2 * np.pi):.2f} turns in radians: the processed log holds "
                "degrees (multiply the angles by 180/pi)")
        if np.any(np.diff(deg) <= 0):
            row = int(np.flatnonzero(np.diff(deg) <= 0)[0]) + 3
            raise LogFormatError(f"{name}: the crank angle theta2 does not increase at line "
                                 f"{row} (it must be unwrapped, in degrees)")
        raise LogFormatError(f"{name}: theta2 spans {span:.4g} degrees: no whole crank cycle "
                             "(record at least one crank turn)")
    step = float(np.median(np.diff(deg)))
    tol = min(1e-3 * step, 1e-4) / 360.0  # turns; printed angles are rounded
    first = int(np.ceil(deg[0] / 360.0 - tol))
    # a cycle is whole if its samples reach to within a step of its end
    last = int(np.floor((deg[-1] + 1.5 * step) / 360.0 + tol))
    if last - first < 1:
        raise LogFormatError(f"{name}: no whole crank cycle between theta2 = {deg[0]:.5g} "
                             f"and {deg[-1]:.5g} degrees (cycles start at multiples of 360)")
    turn = deg / 360.0
    lead = first - turn[0]
    trail = turn[-1] - last
    if lead > tol:
        _warn(messages, f"{name}: the partial first cycle ({lead:.2f} turn recorded) is left out")
    if trail > tol + 1.5 * step / 360:
        _warn(messages, f"{name}: the partial last cycle ({trail:.2f} turn recorded) is left out")
    inside = (turn >= first - tol) & (turn < last - tol)
    k = np.floor(turn[inside] - first + tol).astype(int)
    counts = np.bincount(k, minlength=last - first)
    heads = np.flatnonzero(np.diff(np.concatenate([[-1], k])))
    n = int(counts[0])
    on_grid = (np.all(counts == n) and n >= 8
               and np.allclose(turn[inside][heads], first + np.arange(last - first), atol=tol,
                               rtol=0))
    bounds = 360.0 * np.arange(first, last + 1)
    slope_end = (t[-1] - t[-2]) / (deg[-1] - deg[-2])
    times = np.where(bounds <= deg[-1], np.interp(bounds, deg, t),
                     t[-1] + (bounds - deg[-1]) * slope_end)
    rpm = 60.0 * (last - first) / (times[-1] - times[0])
    if on_grid:
        return {h: v[inside] for h, v in col.items()}, n, rpm
    ts = _cycle_instants(times, points_per_rev)
    return {h: ts if h == "t" else np.interp(ts, t, v) for h, v in col.items()}, \
        points_per_rev, rpm


def is_processed(path: str | os.PathLike) -> bool:
    """True if the file is a CSV table (a processed log, its header perhaps wrong);
    a raw DAQ export is tab- or space-separated."""
    with open(path, "rb") as f:
        head = [ln for ln in (f.readline(4096) for _ in range(3)) if ln.strip()][:2]
    first = head[0].decode("latin-1").strip().replace(" ", "") if head else ""
    if first.startswith("t,theta2"):
        return True
    return len(head) == 2 and all(ln.count(b",") >= 5 and b"\t" not in ln for ln in head)


def _defaults_text() -> str:
    d = RigCalibration()
    return (f"crank_index_angle = {d.crank_index_angle:g} deg, sprag_index_angle = "
            f"{d.sprag_index_angle:g} deg")


def read_log(path: str | os.PathLike, *, rig: RigCalibration | None = None,
             params: Params | None = None, points_per_rev: int = 500,
             lowpass: float | None = 20.0, savgol_window: int = 25, savgol_order: int = 3,
             rpm: float | None = None, brake_torque: float | None = None) -> ProcessedLog:
    """Read a rig log, raw DAQ export or processed CSV, into a :class:`ProcessedLog`.

    ``rig`` (calibration) and ``params`` (linkage, for zeroing a housing that
    never passes its index) apply to raw logs, as does ``lowpass``. A processed
    log keeps its rows if they are whole cycles on instants evenly spaced in
    time; otherwise (any other sampling, a closing sample, partial cycles) its
    whole cycles are resampled to ``points_per_rev`` instants each.
    Faults worked around are warned (:class:`RigLogWarning`) and listed in
    ``.warnings``; others raise :class:`~bcvt_jax.LogFormatError`.
    """
    path = Path(path)
    if not path.is_file():
        raise LogFormatError(f"rig log {str(path)!r} not found")
    if is_processed(path):
        return _read_processed(path, points_per_rev=points_per_rev, savgol_window=savgol_window,
                               savgol_order=savgol_order, rpm=rpm, brake_torque=brake_torque)
    data, messages = read_raw(path)
    if rig is None:
        warnings.warn(
            f"{path.name}: no [rig] table, so the default rig calibration is used "
            f"({_defaults_text()}); the angles are right only if these are the rig's "
            "own: give its [rig] table in the --params file (docs/formats.md)",
            CalibrationWarning, stacklevel=2)
    tr = decode_raw(data, rig=rig, params=params, name=path.name)
    tr = dataclasses.replace(tr, warnings=messages + tr.warnings)
    return process_traces(tr, points_per_rev=points_per_rev, lowpass=lowpass,
                          savgol_window=savgol_window, savgol_order=savgol_order, rpm=rpm,
                          brake_torque=brake_torque, name=path.name)
