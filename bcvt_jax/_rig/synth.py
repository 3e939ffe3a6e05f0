"""Synthetic rig logs: model traces -> raw DAQ files with real sensor effects.

:func:`raw_from_traces` turns true traces (:class:`Traces`: crank, housing and
output angles, link force, output torque over time) into the 10 columns of
the rig's DAQ export (docs/formats.md) with square-wave encoder channels at
``cycles_per_rev``, index pulses, electrical noise on every channel and
strain-gauge noise at a given signal-to-noise ratio (seed: torque 6.7 dB in
the worst case, link force -6.3 dB). The encoder phases follow the
conventions decoded by :mod:`bcvt_jax._rig.read`.

Traces come from the dynamic model on its steady state (:func:`model_traces`)
or, for tests, from the rigid kinematics with an ideal clutch
(:func:`rigid_traces`).
"""

from __future__ import annotations

import dataclasses
import io
import os

import numpy as np

from .._errors import ParameterError
from .._io import atomic_write
from .._model.kinematics import fourbar
from .._model.params import Params
from .read import COLUMN_NAMES, RigCalibration

SEED_RATE = 111_000.0  # Hz, the seed's DAQ sample rate
TORQUE_SNR_DB = 6.7  # worst case of the seed's torque measurements
FORCE_SNR_DB = -6.3  # the seed's link force (fig. 77)
# Signal sizes below which the noise stays that of the seed's worst case: the
# noise level was the same at every speed and load, so it is set by these
# reference signals (std of 2.5 N m on half a cycle; a ~30 N link force swing).
REF_TORQUE_STD = 1.25  # N m
REF_FORCE_STD = 15.0  # N
ENCODER_NOISE = 0.05  # V rms on the +-5 V encoder channels
LEAD = 0.05  # turns recorded before the first and after the last whole cycle


@dataclasses.dataclass(frozen=True)
class Traces:
    """True signals at the DAQ sample times (SI units, model angles).

    Attributes:
        t: times [s], evenly spaced.
        th2: crank angle [rad]; ths: sprag-housing angle [rad];
        tho: output-shaft angle [rad].
        link_force: connecting-link force F3 [N].
        output_torque: output (brake) torque [N m].
    """

    t: np.ndarray
    th2: np.ndarray
    ths: np.ndarray
    tho: np.ndarray
    link_force: np.ndarray
    output_torque: np.ndarray


def link_force(p: Params, th2, spring_torque):
    """Link force F3 = T_spring / (r4 sin(th3 - th4)) [N] (docs/model.md section 2)."""
    fb = fourbar(p, th2)
    return np.asarray(spring_torque / (p.r4 * np.sin(fb.th3 - fb.th4)))


def crank_angle(rpm: float, t: np.ndarray, ripple: float = 0.0, phase: float = 0.0):
    """Crank angle [rad] at speed ``rpm`` with a once-per-turn speed ripple of
    relative amplitude ``ripple``: w2 = w (1 + ripple cos(w t)), as the dynamic
    model drives it."""
    w = rpm * 2 * np.pi / 60.0
    return phase + w * t + ripple * np.sin(w * t)


def rigid_traces(p: Params, rpm: float, *, duration: float, rate: float = SEED_RATE,
                 ripple: float = 0.0, phase: float = 0.0) -> Traces:
    """Traces of a rigid spring and an ideal clutch (pseudo-static, for tests).

    The housing follows the rigid rocker, the output advances with every
    forward stroke of it, and the brake torque ``p.brake_torque`` acts while
    the output turns; the spring then carries it, giving the link force.
    ``phase``: crank angle at t = 0 [rad].
    """
    t = np.arange(int(round(duration * rate))) / rate
    th2 = crank_angle(rpm, t, ripple, phase)
    fb = fourbar(p, th2)
    ths = np.asarray(fb.th4)
    step = np.maximum(np.diff(ths), 0.0)
    tho = np.concatenate([[0.0], np.cumsum(step)])
    turning = np.concatenate([step > 0, [step[-1] > 0]])
    torque = np.where(turning, float(p.brake_torque), 0.0)
    return Traces(t=t, th2=th2, ths=ths, tho=tho, link_force=link_force(p, th2, torque),
                  output_torque=torque)


def _square(x: np.ndarray) -> np.ndarray:
    """+5 V for the first half of each encoder cycle (phase ``x`` in cycles), else -5 V."""
    return np.where(np.mod(x, 1.0) < 0.5, 5.0, -5.0)


def _noise_std(signal: np.ndarray, snr_db: float, ref_std: float) -> float:
    return max(float(np.std(signal)), ref_std) * 10.0 ** (-snr_db / 20.0)


def raw_from_traces(tr: Traces, *, rig: RigCalibration | None = None,
                    encoder_noise: float = ENCODER_NOISE, torque_snr_db: float = TORQUE_SNR_DB,
                    force_snr_db: float = FORCE_SNR_DB, glitches: int = 0,
                    seed: int = 0) -> np.ndarray:
    """The ``(n, 10)`` raw DAQ columns (docs/formats.md) that the rig would record.

    Args:
        tr: true traces at the sample times.
        rig: calibration (index angles, bridge factors, encoder resolution).
        encoder_noise: rms electrical noise on the encoder channels [V].
        torque_snr_db, force_snr_db: strain-gauge signal-to-noise ratios [dB]
            (signal std over noise std, with the seed's worst-case signals as
            the floor: the noise level did not fall with the signal).
        glitches: number of one-sample spikes flipping both output-encoder
            channels (each makes two illegal quadrature transitions).
        seed: random seed of the noise.
    """
    rig = RigCalibration() if rig is None else rig
    rng = np.random.default_rng(seed)
    n, cpr = len(tr.t), rig.cycles_per_rev
    rate = (n - 1) / (tr.t[-1] - tr.t[0])
    cyc = cpr / (2 * np.pi)  # encoder cycles per radian

    x2 = (tr.th2 - np.deg2rad(rig.crank_index_angle)) * cyc + 0.25
    xs = (tr.ths - np.deg2rad(rig.sprag_index_angle)) * cyc + 0.375
    xo = tr.tho * cyc + rng.uniform(0.0, 1.0)
    # Decoding needs under a quarter encoder cycle per sample (one x4 count; for the
    # crank, the index lies a quarter cycle from the edges).
    worst = 4 * max(np.max(np.abs(np.diff(x))) for x in (x2, xs, xo))
    if worst >= 1.0:
        raise ParameterError(
            f"sample rate {rate:.6g} Hz is too low for these speeds: an encoder moves "
            f"{worst:.2f} quarter cycles per sample (must be under 1); raise the rate"
        )
    noise = lambda: rng.normal(0.0, encoder_noise, n)  # noqa: E731
    quarter_s = np.mod(np.floor(4.0 * xs), 4 * cpr)
    index = np.where(quarter_s == 1, -5.0, 5.0)
    counter = np.floor((tr.th2 - np.deg2rad(rig.crank_index_angle)) / (2 * np.pi))
    counter -= counter[0]
    out_a, out_b = _square(xo), _square(xo - 0.25)
    if glitches:
        # where the encoder rests for 3 samples: each glitch gives 2 illegal transitions
        q = np.floor(4.0 * xo)
        quiet = np.flatnonzero((q[1:-1] == q[:-2]) & (q[1:-1] == q[2:])) + 1
        at = rng.choice(quiet, size=glitches, replace=False)
        out_a[at], out_b[at] = -out_a[at], -out_b[at]
    force_v = tr.link_force / rig.link_force_per_volt
    torque_v = tr.output_torque / rig.torque_per_volt
    force_v = force_v + rng.normal(0.0, _noise_std(tr.link_force, force_snr_db, REF_FORCE_STD)
                                   / abs(rig.link_force_per_volt), n)
    torque_v = torque_v + rng.normal(
        0.0, _noise_std(tr.output_torque, torque_snr_db, REF_TORQUE_STD)
        / abs(rig.torque_per_volt), n)
    return np.column_stack([
        tr.t, _square(x2) + noise(), force_v, out_a + noise(), out_b + noise(),
        _square(xs) + noise(), _square(xs - 0.25) + noise(), index + noise(), torque_v, counter,
    ])


def format_raw(data: np.ndarray, title: str = "BCVT rig DAQ export") -> str:
    """Tab-delimited text as the DAQ software exports it, with its header lines."""
    buf = io.StringIO()
    buf.write(f"{title}\n")
    buf.write("Channels:\t" + "\t".join(COLUMN_NAMES) + "\n")
    np.savetxt(buf, data, delimiter="\t",
               fmt=["%.8f", "%.2f", "%.6f", "%.2f", "%.2f", "%.2f", "%.2f", "%.2f", "%.6f", "%d"])
    return buf.getvalue()


def write_raw(path: str | os.PathLike, data: np.ndarray, title: str = "BCVT rig DAQ export"):
    """Write a raw DAQ file whole or not at all."""
    atomic_write(path, format_raw(data, title))


def model_traces(p: Params, rpm: float, *, duration: float, rate: float = SEED_RATE,
                 ripple: float = 0.0, phase: float = 0.0,
                 model_points_per_rev: int = 2048) -> Traces:
    """Traces of the dynamic model (:func:`~bcvt_jax.steady_trace`) on its periodic
    steady state, sprag unit 0, brake ``p.brake_torque``.

    The model is sampled at ``model_points_per_rev`` instants per crank turn
    (0.18 deg) and interpolated linearly to the DAQ ``rate``: the error is far
    below one encoder count. ``phase``: crank angle at t = 0 [rad]; ``ripple``:
    relative crank-speed ripple, once per turn. The output torque is the brake
    torque as it acts, the link force F3 that of the model.
    """
    from .._simulate import steady_trace

    n_model = int(np.ceil(duration * rpm / 60.0 * model_points_per_rev)) + 1
    ts = np.linspace(0.0, duration, n_model)
    sim = steady_trace(p, rpm, p.brake_torque, ts, ripple=ripple, phase=phase)
    t = np.arange(int(round(duration * rate))) / rate
    at = lambda y: np.interp(t, ts, np.asarray(y))  # noqa: E731
    return Traces(t=t, th2=at(sim.th2[:, 0]), ths=at(sim.ths[:, 0]), tho=at(sim.tho),
                  link_force=at(sim.link_force[:, 0]), output_torque=at(sim.brake_torque))


def runup_traces(p: Params, rpm: float, *, duration: float, rate: float = SEED_RATE,
                 model_points_per_rev: int = 2048) -> Traces:
    """Traces of a run-up from rest (:func:`~bcvt_jax.run_trace`): at t = 0 the
    crank is at 0 and at speed, housing and output at rest (docs/model.md section 2).
    Run-ups show the spring damping, which steady cycles barely do."""
    from .._simulate import run_trace

    n_model = int(np.ceil(duration * rpm / 60.0 * model_points_per_rev)) + 1
    ts = np.linspace(0.0, duration, n_model)
    sim = run_trace(p, rpm, p.brake_torque, ts)
    t = np.arange(int(round(duration * rate))) / rate
    at = lambda y: np.interp(t, ts, np.asarray(y))  # noqa: E731
    return Traces(t=t, th2=at(sim.th2[:, 0]), ths=at(sim.ths[:, 0]), tho=at(sim.tho),
                  link_force=at(sim.link_force[:, 0]), output_torque=at(sim.brake_torque))


def make_traces(p: Params, rpm: float, *, cycles: int, rate: float = SEED_RATE,
                ripple: float = 0.0, model: str = "dynamic") -> Traces:
    """Traces of ``cycles`` crank turns at ``rpm`` sampled at ``rate`` [Hz].

    ``model``: ``"dynamic"`` (:func:`model_traces`, steady state) or
    ``"rigid"`` (:func:`rigid_traces`). The record starts ``LEAD`` of a turn
    before crank angle 0 and ends as long after the last cycle, so that all
    ``cycles`` are whole in the log.
    """
    duration = (cycles + 2 * LEAD) * 60.0 / rpm
    kw = dict(duration=duration, rate=rate, ripple=ripple, phase=-2 * np.pi * LEAD)
    if model == "dynamic":
        return model_traces(p, rpm, **kw)
    if model == "rigid":
        return rigid_traces(p, rpm, **kw)
    raise ParameterError(f"unknown model {model!r} (known: dynamic, rigid)")
