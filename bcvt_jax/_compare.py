"""The model beside a campaign of rig logs: which logs it meets, which it misses.

Each log (raw or processed, already read: :class:`~bcvt_jax.ProcessedLog`) is
simulated at its own operating point on the periodic steady state, and its mean
cycle is set beside the model's (the fit's comparison,
:func:`bcvt_jax._optimise.identify.model_channels`, without fitting): the speed
ratios, and the RMS differences of the housing and output angles over the cycle.
Logs run in chunks of :data:`CHUNK`, so one compiled program serves a campaign of
any size; a log where the model finds no settled orbit keeps its row, with NaN
model values, and is named in a warning.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Sequence

import jax
import numpy as np

from ._errors import BcvtWarning, FitError
from ._model.params import Params
from ._optimise.identify import LogData, model_channels, prepare_logs
from ._programs import Program, padded_chunks
from ._simulate import CHUNK  # logs per compiled call, as operating points

#: N m: the step of the forward difference giving each log's d(ratio)/d(brake torque).
TORQUE_STEP = 0.005


class CompareWarning(BcvtWarning):
    """The model could not be solved at some logs' operating points."""


def _describe(p, data):
    units = f", {p.n_units} sprag units" if p.n_units > 1 else ""
    return f"the dynamic model: comparison with rig logs ({CHUNK} logs{units})"


_channels = Program(model_channels, "compare", _describe)


@dataclasses.dataclass(frozen=True)
class Comparison:
    """The model against each log, one entry per log (arrays of shape (n_logs,)).

    Attributes:
        names: the logs' file names.
        rpm, brake_torque: operating points read from the logs [rev/min, N m].
        measured_speed_ratio, model_speed_ratio: speed ratios [-] (the model's
            NaN where it found no settled orbit).
        rms_theta4, rms_theta_out: RMS difference model - measured over the mean
            cycle of the housing angle and of the output advance [deg].
        ratio_per_torque: the model's d(speed ratio)/d(brake torque) there
            [1/(N m)] (forward difference over :data:`TORQUE_STEP`): where it is
            steep, the reading of the brake torque decides the comparison.
        data: the logs' mean cycles (:class:`~bcvt_jax.LogData`).
        model: the model's (theta_out, omega_out, theta4, speed_ratio) at
            ``data.ts`` (rad, rad/s, rad, -), shape (n_logs, n_instants).
    """

    names: tuple[str, ...]
    rpm: np.ndarray
    brake_torque: np.ndarray
    measured_speed_ratio: np.ndarray
    model_speed_ratio: np.ndarray
    rms_theta4: np.ndarray
    rms_theta_out: np.ndarray
    ratio_per_torque: np.ndarray
    data: LogData
    model: tuple

    @property
    def difference(self) -> np.ndarray:
        """model - measured speed ratio [-]."""
        return self.model_speed_ratio - self.measured_speed_ratio

    @property
    def relative_difference(self) -> np.ndarray:
        """model / measured speed ratio - 1 [-]."""
        return self.model_speed_ratio / self.measured_speed_ratio - 1.0

    @property
    def torque_offset(self) -> np.ndarray:
        """Change of brake torque [N m] that would make the model's speed ratio the
        measured one (to first order): how far off the torque reading would have
        to be to explain the difference."""
        return -self.difference / self.ratio_per_torque


def compare(logs: Sequence, params: Params, *, progress: bool = True) -> Comparison:
    """Compare the model with ``params`` to every log of ``logs`` (see the module
    docstring). Raises :class:`~bcvt_jax.FitError` when a log's operating point
    cannot be read or the logs are processed unalike."""
    if not logs:
        raise FitError("no logs to compare with")
    data = prepare_logs(logs, window="steady", n_points=2)
    model = _run(params, data, progress)
    stepped = _run(params, dataclasses.replace(data, brake_torque=data.brake_torque
                                               + TORQUE_STEP), progress)
    n = len(data.names)
    tho, _, ths, ratio = model
    rms = lambda a, b: np.degrees(np.sqrt(np.mean((a - b) ** 2, axis=1)))  # noqa: E731
    failed = [name for name, r in zip(data.names, ratio) if not np.isfinite(r)]
    if failed:
        warnings.warn(f"the model found no settled orbit at {len(failed)} of {n} logs "
                      f"({', '.join(failed)}): their model columns are NaN", CompareWarning,
                      stacklevel=2)
    return Comparison(
        names=data.names, rpm=np.asarray(data.rpm), brake_torque=np.asarray(data.brake_torque),
        measured_speed_ratio=np.asarray(data.speed_ratio), model_speed_ratio=ratio,
        rms_theta4=rms(ths, np.asarray(data.theta4)),
        rms_theta_out=rms(tho, np.asarray(data.theta_out)),
        ratio_per_torque=(stepped[3] - ratio) / TORQUE_STEP,
        data=data, model=model,
    )


def _run(params: Params, data: LogData, progress: bool) -> tuple:
    """:func:`model_channels` over all logs, in chunks of :data:`CHUNK`."""
    from tqdm import tqdm

    n = len(data.names)
    parts = []
    chunks = padded_chunks(n, CHUNK)
    for idx in tqdm(chunks, desc="logs", unit="chunk", leave=False,
                    disable=None if progress and len(chunks) > 1 else True):
        chunk = jax.tree.map(lambda a: np.asarray(a)[idx], data)  # static fields kept
        chunk = dataclasses.replace(chunk, names=(), pick=())  # not part of the program
        parts.append(_channels(params, chunk))
    return tuple(np.concatenate([np.asarray(p[i]) for p in parts])[:n] for i in range(4))
