"""Parameter identification from rig logs: least squares through the dynamic model.

Each log is compared with the model at its own operating point (read from the
log). Two kinds of record are understood:

* ``window="steady"`` (default): the log's whole crank cycles are averaged
  into one mean cycle, compared with the model's periodic steady state
  (output speed, output advance within the cycle, optionally housing angle)
  plus the log's speed ratio;
* ``window="from-rest"``: the record starts with the transmission at rest at
  t = 0 (a run-up); it is compared sample by sample with a run from rest.
  Run-ups show the spring damping, which steady cycles barely do.

Residuals are scaled per channel by the range of the measured signal, so
every log and channel weighs alike. All logs are evaluated in one vmapped
solve. Standard errors come from the Jacobian at the optimum with the noise
variance estimated from the residuals; near-singular directions are reported
as parameters the logs cannot determine.
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._errors import FitError
from ._forward import trace
from ._freeparams import FreeSet, free_set
from ._lsq import least_squares
from ._params import Params

DEFAULT_FREE = ("bearing_tau0", "bearing_tau_sat", "c_spring")
#: Channels compared per log; housing angle and output torque are optional.
CHANNELS = ("omega_out", "theta_out", "theta4")
_FAILED = 10.0  # residual given to samples of a log whose solve failed
_TORQUE_NOISE = 0.25  # N m: a mean brake torque read below -this is not noise


class LogData(eqx.Module):
    """Measured channels of a batch of logs, stacked for one vmapped model run.

    Attributes:
        rpm, brake_torque: operating points, shape (n_logs,).
        ts: model sample times [s], shape (n_logs, n_points).
        theta_out, omega_out, theta4: measured output angle (relative to the
            first sample), output speed and housing angle at ``ts``
            [rad, rad/s, rad], shape (n_logs, n_points).
        speed_ratio: measured speed ratio, shape (n_logs,).
        scale: per-log, per-channel residual scales, shape (n_logs, 3).
        names: the log files (static).
    """

    rpm: jnp.ndarray
    brake_torque: jnp.ndarray
    ts: jnp.ndarray
    theta_out: jnp.ndarray
    omega_out: jnp.ndarray
    theta4: jnp.ndarray
    speed_ratio: jnp.ndarray
    scale: jnp.ndarray
    names: tuple[str, ...] = eqx.field(static=True)
    window: str = eqx.field(static=True, default="steady")


def _mean_cycle(log, n_points: int):
    """Mean over a log's cycles, at ``n_points`` evenly spaced instants of the cycle."""
    k = log.points_per_rev
    pick = np.linspace(0, k, n_points, endpoint=False).astype(int)
    cyc = lambda name: log.cycle(name)[:, pick]  # noqa: E731
    th2 = cyc("theta2")
    phase = th2 - 2 * np.pi * np.floor(th2[:, :1] / (2 * np.pi) + 1e-9)
    tho = cyc("theta_out")
    return {
        "phase": phase.mean(0),
        "theta_out": (tho - tho[:, :1]).mean(0),
        "omega_out": cyc("omega_out").mean(0),
        "theta4": cyc("theta4").mean(0),
    }


def prepare_logs(logs: Sequence, *, window: str = "steady", n_points: int = 100) -> LogData:
    """Stack processed logs (:class:`~bcvt_jax.ProcessedLog`) for fitting."""
    if window not in ("steady", "from-rest"):
        raise FitError(f"unknown window {window!r} (use 'steady' or 'from-rest')")
    rows = []
    for log in logs:
        name = log.source or "log"
        if not (np.isfinite(log.rpm) and log.rpm > 0):
            raise FitError(f"{name}: its operating point cannot be read (crank speed "
                           f"{log.rpm} rpm); give --rpm")
        if not (np.isfinite(log.brake_torque) and log.brake_torque > -_TORQUE_NOISE):
            raise FitError(f"{name}: its brake torque cannot be read ({log.brake_torque} N m); "
                           "give --torque")
        brake = max(float(log.brake_torque), 0.0)  # an unloaded log reads about 0 +- noise
        w2 = log.rpm * 2 * np.pi / 60
        if window == "steady":
            m = _mean_cycle(log, n_points)
            ts = m["phase"] / w2
            ch = {c: m[c] for c in CHANNELS}
        else:
            pick = np.linspace(0, len(log.t) - 1, n_points).round().astype(int)
            ts = np.asarray(log.t)[pick]
            ch = {"theta_out": np.asarray(log.theta_out)[pick] - log.theta_out[0],
                  "omega_out": np.asarray(log.omega_out)[pick],
                  "theta4": np.asarray(log.theta4)[pick]}
        scale = [max(float(np.ptp(ch[c])), 1e-3) for c in CHANNELS]
        rows.append((log.rpm, brake, ts, ch, log.speed_ratio, scale, name))
    return LogData(
        rpm=jnp.asarray([r[0] for r in rows]),
        brake_torque=jnp.asarray([r[1] for r in rows]),
        ts=jnp.asarray(np.stack([r[2] for r in rows])),
        theta_out=jnp.asarray(np.stack([r[3]["theta_out"] for r in rows])),
        omega_out=jnp.asarray(np.stack([r[3]["omega_out"] for r in rows])),
        theta4=jnp.asarray(np.stack([r[3]["theta4"] for r in rows])),
        speed_ratio=jnp.asarray([r[4] for r in rows]),
        scale=jnp.asarray([r[5] for r in rows]),
        names=tuple(r[6] for r in rows),
        window=window,
    )


def model_channels(p: Params, data: LogData):
    """The model's (theta_out, omega_out, theta4, speed_ratio) for every log."""
    def one(rpm, torque, ts):
        tr, ratio, failed = trace(p, rpm, torque, ts, steady=data.window == "steady")
        bad = jnp.where(failed, jnp.nan, 0.0)  # a failed solve poisons its residuals
        return tr.tho + bad, tr.wo + bad, tr.ths[:, 0] + bad, ratio + bad

    return jax.vmap(one)(data.rpm, data.brake_torque, data.ts)


def _solved(p: Params, data: LogData) -> list[bool]:
    """Whether the model solves at every log's operating point."""
    tho = model_channels(p, data)[0]
    return [bool(ok) for ok in np.all(np.isfinite(np.asarray(tho)), axis=1)]


class _Problem(eqx.Module):
    fs: FreeSet
    start: Params
    data: LogData


def _residuals(y, pb: _Problem):
    p = pb.fs.to_params(pb.start, y)
    tho, wo, ths, ratio = model_channels(p, pb.data)
    d = pb.data
    n = d.ts.shape[1]
    parts = [
        (wo - d.omega_out) / d.scale[:, 0:1],
        (tho - d.theta_out) / d.scale[:, 1:2],
        (ths - d.theta4) / d.scale[:, 2:3],
    ]
    res = jnp.concatenate([x.ravel() / np.sqrt(n) for x in parts])
    if d.window == "steady":
        res = jnp.concatenate([res, (ratio - d.speed_ratio) / jnp.maximum(d.speed_ratio, 1e-3)])
    return jnp.where(jnp.isfinite(res), res, _FAILED)  # a failed solve reads as a bad fit


class FitResult(eqx.Module):
    """Fitted parameters with their uncertainty.

    Attributes:
        params: the fitted parameter set.
        free: names of the fitted parameters.
        stderr: standard error of each fitted value (same units).
        correlation: correlation matrix of the fitted values, (n, n).
        residual_norm: 2-norm of the scaled residuals at the optimum.
        steps: solver steps of the best start.
        unidentifiable: names the logs cannot determine (relative standard
            error over 50 % or a near-singular Jacobian).
        model: the model's channels at the optimum (see :func:`model_channels`).
    """

    params: Params
    free: tuple
    stderr: dict
    correlation: np.ndarray
    residual_norm: float
    steps: int
    unidentifiable: tuple
    model: tuple


def fit(
    logs: Sequence,
    start: Params,
    *,
    free: Sequence[str] = DEFAULT_FREE,
    bounds: dict | None = None,
    window: str = "steady",
    n_points: int = 100,
    n_starts: int = 1,
    seed: int = 0,
    max_steps: int = 40,
    rtol: float = 1e-4,
    progress: bool = True,
) -> FitResult:
    """Fit the ``free`` parameters of ``start`` to processed rig ``logs``.

    Raises :class:`FitError` when the fit diverges (non-finite model, or no
    start reduces the misfit).
    """
    fs = free_set(free, start, bounds)
    data = prepare_logs(logs, window=window, n_points=n_points)
    pb = _Problem(fs=fs, start=start, data=data)
    y_start = fs.to_y(start)
    y0 = jnp.concatenate([y_start[None], y_start[None] + 0.5 * jax.random.normal(
        jax.random.PRNGKey(seed), (max(n_starts, 1) - 1, len(fs.names)))])
    bad = [n for n, ok in zip(data.names, _solved(start, data)) if not ok]
    if bad:
        raise FitError(f"the model cannot be solved at the start parameters for "
                       f"{', '.join(bad)}; check --params")
    loss0 = 0.5 * float(jnp.sum(_residuals(y_start, pb) ** 2))
    res = least_squares(_residuals, y0, pb, max_steps=max_steps, rtol=rtol, atol=1e-8,
                        progress=progress,
                        describe=lambda y: fs.describe(fs.to_params(start, y)), label="fit")
    loss = float(res.loss)
    if not np.isfinite(loss) or loss > loss0 * (1 + 1e-9) or not all(
            _solved(fs.to_params(start, res.y), data)):
        raise FitError(f"the fit diverged (misfit {loss:.3g}, start {loss0:.3g}); try other "
                       "start values (--params), fewer free parameters, or more logs")
    return _summarise(fs, start, pb, res.y, loss, int(res.steps))


def _log_of_residual(data: LogData) -> np.ndarray:
    """Which log each residual belongs to (the layout of :func:`_residuals`)."""
    n_logs, n = data.ts.shape
    per_sample = np.repeat(np.arange(n_logs), n)
    groups = [per_sample] * len(CHANNELS)
    if data.window == "steady":
        groups.append(np.arange(n_logs))
    return np.concatenate(groups)


def _summarise(fs: FreeSet, start: Params, pb: _Problem, y, loss: float, steps: int):
    """Standard errors by the cluster-robust (sandwich) covariance, one cluster
    per log: residuals within a log are correlated (model and sensor errors
    persist over a cycle), between logs they are independent. The plain
    ``s^2 (J^T J)^-1`` would understate the errors many times over. Errors
    common to every log (a bias of the processing) are not covered."""
    p = fs.to_params(start, y)
    jac = np.asarray(jax.jacfwd(_residuals)(y, pb))
    r = np.asarray(_residuals(y, pb))
    x = np.array([float(getattr(p, k)) for k in fs.names])
    rel = jac / np.asarray(fs.dx_dy(y))[None, :] * x[None, :]  # d residual / d log(value)
    u, s, vt = np.linalg.svd(rel, full_matrices=False)
    keep = s > 1e-10 * s[0]  # directions no log moves are left out of the inverse
    inv_s2 = np.where(keep, 1.0 / np.where(keep, s, 1.0) ** 2, 0.0)
    a_inv = (vt.T * inv_s2) @ vt  # pseudo-inverse of J^T J, relative coordinates
    groups = _log_of_residual(pb.data)
    n_logs = len(pb.data.names)
    score = np.stack([rel[groups == g].T @ r[groups == g] for g in range(n_logs)])
    meat = score.T @ score * n_logs / max(n_logs - 1, 1)
    cov_rel = a_inv @ meat @ a_inv
    d = np.sqrt(np.maximum(np.diag(cov_rel), 1e-300))
    if not keep.all():  # a direction no log moves: unbounded error for its parameters
        d = np.where(np.abs(vt[~keep]).max(axis=0) > 0.3, np.inf, d)
    stderr = d * np.abs(x)
    corr = cov_rel / np.outer(d, d)
    weak = {k for k, e in zip(fs.names, d) if e > 0.5}  # relative standard error > 50 %
    if s[-1] < 1e-6 * s[0]:  # near-singular: name the parameters of the weakest direction
        weak.update(k for k, c in zip(fs.names, np.abs(vt[-1])) if c > 0.3)
    return FitResult(
        params=p, free=fs.names, stderr={k: float(e) for k, e in zip(fs.names, stderr)},
        correlation=corr, residual_norm=float(np.sqrt(2 * loss)), steps=steps,
        unidentifiable=tuple(k for k in fs.names if k in weak),
        model=tuple(np.asarray(a) for a in model_channels(p, pb.data)),
    )
