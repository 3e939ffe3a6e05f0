"""Parameter identification from rig logs: least squares through the dynamic model.

Each log is compared with the model at its own operating point (read from the
log). Two kinds of record are understood:

* ``window="steady"`` (default): the log's whole crank cycles are averaged
  into one mean cycle, compared with the model's periodic steady state
  (output speed, output advance within the cycle, optionally housing angle)
  plus the log's speed ratio. Both speeds, measured and modelled, are the
  same Savitzky-Golay derivative of the cycle's output angle (taken around
  the cycle), so the filter's smoothing of every engagement, a bias of
  several standard errors if only the measurement had it, cancels;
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

import dataclasses
import warnings
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._errors import RESULTS, FitError, FitWarning, failed
from .._model.dynamics import rest_state
from .._model.params import Params
from .._rig.signal import cycle_speed
from .._solve.orbit import settle
from .._solve.solve import Options, operating_point, run
from .freeparams import FreeSet, free_set, param_value
from .lsq import evaluate, least_squares

DEFAULT_FREE = ("bearing_tau0", "bearing_tau_sat", "c_spring")
#: Channels compared per log; housing angle and output torque are optional.
CHANNELS = ("omega_out", "theta_out", "theta4")
# N m: a log whose mean brake torque reads within this of zero ran unloaded (brake
# released). The gauge noise leaves a few hundredths of a N m in the mean, which
# taken literally shifts an unloaded speed ratio by ~0.3 % and biased the fitted
# bearing drag by several standard errors. Below -this, the reading is not noise.
_TORQUE_NOISE = 0.25


class LogData(eqx.Module):
    """Measured channels of a batch of logs, stacked for one vmapped model run.

    Attributes:
        rpm, brake_torque: operating points, shape (n_logs,).
        ts: model sample times [s], shape (n_logs, n_samples): every instant
            of the mean cycle (steady; t = 0 at crank angle 0) or the chosen
            instants of the record (from rest).
        theta_out, omega_out, theta4: measured output angle (relative to the
            first sample), output speed and housing angle at ``ts``
            [rad, rad/s, rad], shape (n_logs, n_samples).
        speed_ratio: measured speed ratio, shape (n_logs,).
        scale: per-log, per-channel residual scales, shape (n_logs, 3).
        names: the log files (static).
        pick: the samples compared in the residuals (static).
        savgol: window and order of the cycle's speed estimate (static).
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
    pick: tuple[int, ...] = eqx.field(static=True, default=())
    savgol: tuple[int, int] = eqx.field(static=True, default=(25, 3))


def _mean_cycle(log, savgol):
    """Mean over a log's cycles at each of its ``points_per_rev`` instants; the
    output speed from the mean output angle (:func:`cycle_speed`)."""
    tho = log.cycle("theta_out")
    theta_out = (tho - tho[:, :1]).mean(0)
    period = 60.0 / log.rpm
    omega = cycle_speed(jnp.asarray(theta_out), 2 * np.pi * log.speed_ratio, period, savgol)
    return {"theta_out": theta_out, "omega_out": np.asarray(omega),
            "theta4": log.cycle("theta4").mean(0)}


def prepare_logs(logs: Sequence, *, window: str = "steady", n_points: int = 100,
                 savgol: tuple[int, int] = (25, 3)) -> LogData:
    """Stack processed logs (:class:`~bcvt_jax.ProcessedLog`) for fitting;
    ``n_points`` instants of each cycle (or record) enter the residuals."""
    if window not in ("steady", "from-rest"):
        raise FitError(f"unknown window {window!r} (use 'steady' or 'from-rest')")
    if window == "steady" and len({log.points_per_rev for log in logs}) > 1:
        raise FitError("the logs have different points per crank cycle; process them alike")
    rows = []
    for log in logs:
        name = log.source or "log"
        if not (np.isfinite(log.rpm) and log.rpm > 0):
            raise FitError(f"{name}: its operating point cannot be read (crank speed "
                           f"{log.rpm} rpm); give --rpm")
        if not (np.isfinite(log.brake_torque) and log.brake_torque > -_TORQUE_NOISE):
            raise FitError(f"{name}: its brake torque cannot be read ({log.brake_torque} N m); "
                           "give --torque")
        brake = float(log.brake_torque) if log.brake_torque >= _TORQUE_NOISE else 0.0
        w2 = log.rpm * 2 * np.pi / 60
        if window == "steady":
            k = log.points_per_rev
            ch = _mean_cycle(log, savgol)
            ts = 2 * np.pi * np.arange(k) / k / w2
            pick = np.linspace(0, k, n_points, endpoint=False).astype(int)
        else:
            pick = np.linspace(0, len(log.t) - 1, n_points).round().astype(int)
            ts = np.asarray(log.t)[pick]
            ch = {"theta_out": np.asarray(log.theta_out)[pick] - log.theta_out[0],
                  "omega_out": np.asarray(log.omega_out)[pick],
                  "theta4": np.asarray(log.theta4)[pick]}
            pick = np.arange(n_points)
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
        pick=tuple(int(i) for i in pick),
        savgol=tuple(savgol),
    )


def model_trace(p: Params, rpm, brake_torque, ts, *, steady: bool, o: Options = Options()):
    """Model trace at times ``ts`` [s], on the periodic orbit (``steady``; t = 0 at a
    cycle start, output angle 0 there) or from rest at t = 0; with the steady speed
    ratio (NaN from rest) and the result. Forward-mode differentiable."""
    pp, drive = operating_point(p, rpm, brake_torque)
    if steady:
        _, y0, ratio, result = settle(pp, drive, o, forward_mode=True)
    else:
        y0, ratio, result = rest_state(pp, drive), jnp.nan, RESULTS.successful
    tr, result_run = run(pp, drive, y0, ts, o, forward_mode=True)
    return tr, ratio, RESULTS.where(failed(result), result, result_run)


def model_channels(p: Params, data: LogData):
    """The model's (theta_out, omega_out, theta4, speed_ratio) for every log, at
    ``data.ts``; on steady cycles the output speed is estimated from the output
    angle as the measured one is (:func:`cycle_speed`)."""
    steady = data.window == "steady"

    def one(rpm, torque, ts):
        tr, ratio, result = model_trace(p, rpm, torque, ts, steady=steady)
        bad = jnp.where(failed(result), jnp.nan, 0.0)  # a failed solve masks its log
        wo = cycle_speed(tr.tho, 2 * jnp.pi * ratio, 60.0 / rpm, data.savgol) if steady else tr.wo
        return tr.tho + bad, wo + bad, tr.ths[:, 0] + bad, ratio + bad

    return jax.vmap(one)(data.rpm, data.brake_torque, data.ts)


class _Problem(eqx.Module):
    fs: FreeSet
    start: Params
    data: LogData


def _residuals_and_channels(y, pb: _Problem):
    p = pb.fs.to_params(pb.start, y)
    channels = model_channels(p, pb.data)
    tho, wo, ths, ratio = channels
    d = pb.data
    pick = np.asarray(d.pick)
    n = len(pick)
    parts = [
        (wo[:, pick] - d.omega_out[:, pick]) / d.scale[:, 0:1],
        (tho[:, pick] - d.theta_out[:, pick]) / d.scale[:, 1:2],
        (ths[:, pick] - d.theta4[:, pick]) / d.scale[:, 2:3],
    ]
    res = jnp.concatenate([x.ravel() / np.sqrt(n) for x in parts])
    if d.window == "steady":
        res = jnp.concatenate([res, (ratio - d.speed_ratio) / jnp.maximum(d.speed_ratio, 1e-3)])
    return res, channels  # NaN where a log's solve failed: least_squares rejects that point


def _solved(channels) -> list[bool]:
    """Whether the model solved at every log's operating point."""
    return [bool(ok) for ok in np.all(np.isfinite(np.asarray(channels[0])), axis=1)]


class FitResult(eqx.Module):
    """Fitted parameters with their uncertainty.

    Attributes:
        params: the fitted parameter set.
        free: names of the fitted parameters.
        stderr: standard error of each fitted value (same units). From a
            jackknife over the G logs it has about G - 1 degrees of freedom:
            (fitted - true) / stderr follows Student's t with G - 1 of them, so
            a 95 % interval is +- 2.57 stderr with 6 logs, not +- 1.96
            (optimize/calibrate_uncertainty.py measures it; see
            :func:`_summarise`).
        correlation: correlation matrix of the fitted values, (n, n).
        residual_norm: 2-norm of the scaled residuals at the optimum.
        steps: solver steps of the best start.
        unidentifiable: names the logs cannot determine (relative standard
            error over 50 % or a near-singular Jacobian).
        model: the model's channels at the optimum (see :func:`model_channels`).
        result: :class:`~bcvt_jax.RESULTS` of the least-squares solve.
        warnings: what limits the error estimate, one line each (also issued
            as :class:`~bcvt_jax.FitWarning`): too few logs (then ``stderr``
            and ``correlation`` are NaN: withheld), strong correlations.
    """

    params: Params
    free: tuple
    stderr: dict
    correlation: np.ndarray
    residual_norm: float
    steps: int
    unidentifiable: tuple
    model: tuple
    result: RESULTS
    warnings: tuple = ()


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

    Raises :class:`FitError` when the model cannot be solved at the start, or
    when the fit diverges (non-finite misfit, or the model fails at its end).
    """
    fs = free_set(free, start, bounds)
    data = prepare_logs(logs, window=window, n_points=n_points)
    # the log names are for messages, not the program (which is kept across processes)
    pb = _Problem(fs=fs, start=start, data=dataclasses.replace(data, names=()))
    y0 = fs.starts(start, n_starts, seed, spread=0.5)
    initial = evaluate(_residuals_and_channels, y0, pb, True)
    bad = [n for n, ok in zip(data.names, _solved(jax.tree.map(lambda a: a[0], initial[2])))
           if not ok]
    if bad:
        raise FitError(f"the model cannot be solved at the start parameters for "
                       f"{', '.join(bad)}; check --params")
    loss0 = float(initial[3][0])
    res = least_squares(_residuals_and_channels, y0, pb, max_steps=max_steps, rtol=rtol,
                        has_aux=True, initial=initial, progress=progress,
                        describe=lambda y: fs.describe(fs.to_params(start, y)), label="fit")
    loss = float(res.loss)
    if not np.isfinite(loss):
        raise FitError(f"the fit diverged (misfit {loss:.3g}, start {loss0:.3g}); try other "
                       "start values (--params), fewer free parameters, or more logs")
    y, jac, r, channels = res.y, res.jacobian, res.residuals, res.aux
    if not all(_solved(channels)) or not np.all(np.isfinite(jac)):
        raise FitError(f"the fit diverged (the model fails at {', '.join(data.names)} there); "
                       "try other start values (--params) or fewer free parameters")
    _refuse_bounds(fs, start, y)
    try:
        return _summarise(fs, start, pb, y, loss, int(res.steps), jac, r, channels, res.result)
    except np.linalg.LinAlgError:
        raise FitError("the fit diverged (its error estimate cannot be computed); try other "
                       "start values (--params) or fewer free parameters") from None


#: A fitted value this close to a bound (fraction of the log-range of its bounds) is on it.
AT_BOUND = 0.01


def _refuse_bounds(fs: FreeSet, start: Params, y) -> None:
    """A fit that drives parameters onto their bounds has not found the logs'
    values: the logs and the model disagree beyond what they can explain."""
    u = np.asarray(jax.nn.sigmoid(jnp.asarray(y)))  # place in the bounds (freeparams)
    at = [i for i, ui in enumerate(u) if ui < AT_BOUND or ui > 1 - AT_BOUND]
    if not at:
        return
    found = fs.to_params(start, y)
    names = ", ".join(f"{fs.names[i]} = {float(param_value(found, fs.names[i])):.4g} "
                      f"(bounds {fs.lo[i]:.4g} .. {fs.hi[i]:.4g})" for i in at)
    raise FitError(f"the fit ran to its bounds: {names}; the logs and the model disagree "
                   "beyond what the free parameters can explain: check the rig calibration "
                   "([rig] table of --params), the logs' units (degrees, seconds, N, N m) and "
                   "that they are of this transmission, or widen the bounds")


def _log_of_residual(data: LogData) -> np.ndarray:
    """Which log each residual belongs to (the layout of :func:`_residuals_and_channels`)."""
    n_logs, n = data.ts.shape[0], len(data.pick)
    per_sample = np.repeat(np.arange(n_logs), n)
    groups = [per_sample] * len(CHANNELS)
    if data.window == "steady":
        groups.append(np.arange(n_logs))
    return np.concatenate(groups)


def cluster_covariance(jac, r, groups):
    """Covariance of least-squares estimates when residuals are correlated within
    clusters (``groups``: cluster index of each residual) and independent between
    them: the delete-one-cluster jackknife (CR3) in closed form,
    ``V = (G-1)/G sum_g (d_g - mean d)(d_g - mean d)^T`` with the shift of the
    estimate when cluster g is left out, ``d_g = (J^T J - J_g^T J_g)^-1 J_g^T r_g``
    (exact for a linear model). With few clusters it is more honest than the
    plain sandwich, which it exceeds. If leaving a cluster out loses a direction
    (only that cluster moves it), the sandwich (CR1) is returned instead."""
    n_groups = int(groups.max()) + 1
    a = jac.T @ jac
    parts = [(jac[groups == g], r[groups == g]) for g in range(n_groups)]
    scores = np.stack([jg.T @ rg for jg, rg in parts])
    shifts = []
    for (jg, _), sg in zip(parts, scores):
        a_out = a - jg.T @ jg
        w = np.linalg.eigvalsh(a_out)
        if n_groups < 2 or w[0] < 1e-10 * w[-1]:
            a_inv = np.linalg.pinv(a, rcond=1e-10, hermitian=True)
            meat = scores.T @ scores * n_groups / max(n_groups - 1, 1)
            return a_inv @ meat @ a_inv
        shifts.append(np.linalg.solve(a_out, sg))
    d = np.stack(shifts)
    d -= d.mean(axis=0)
    return (n_groups - 1) / n_groups * d.T @ d


def _summarise(fs: FreeSet, start: Params, pb: _Problem, y, loss: float, steps: int, jac,
               r, channels, result):
    """Standard errors by the cluster jackknife (:func:`cluster_covariance`), one
    cluster per log: residuals within a log are correlated (model and sensor
    errors persist over a cycle), between logs they are independent. The plain
    ``s^2 (J^T J)^-1`` would understate the errors many times over.

    Calibration (optimize/calibrate_uncertainty.py: 100 synthetic campaigns of six
    logs, fresh noise each): the spread of the fitted values is 0.9-1.2 times the
    mean standard error, and z = (fitted - true) / stderr has the coverage of
    Student's t with G - 1 = 5 degrees of freedom (about 64 % within 1 and 90 %
    within 2 standard errors), not of the normal: with few clusters the
    jackknife's variance is itself uncertain (G - 1 degrees of freedom), which
    widens z's tails, while its scale is right. So no factor is applied here;
    intervals take t quantiles with G - 1 degrees of freedom."""
    p = fs.to_params(start, y)
    x = np.array([float(param_value(p, k)) for k in fs.names])
    rel = jac / np.asarray(fs.dx_dy(y))[None, :] * x[None, :]  # d residual / d log(value)
    u, s, vt = np.linalg.svd(rel, full_matrices=False)
    keep = s > 1e-10 * s[0]  # directions no log moves are left out of the inverse
    # work in the directions the logs move (coordinates along vt[keep])
    sub = rel @ vt[keep].T
    cov_rel = vt[keep].T @ cluster_covariance(sub, r, _log_of_residual(pb.data)) @ vt[keep]
    d = np.sqrt(np.maximum(np.diag(cov_rel), 1e-300))
    if not keep.all():  # a direction no log moves: unbounded error for its parameters
        d = np.where(np.abs(vt[~keep]).max(axis=0) > 0.3, np.inf, d)
    stderr = d * np.abs(x)
    corr = cov_rel / np.outer(d, d)
    corr[~np.isfinite(d)] = corr[:, ~np.isfinite(d)] = np.nan  # no correlation to speak of
    weak = {k for k, e in zip(fs.names, d) if e > 0.5}  # relative standard error > 50 %
    if s[-1] < 1e-6 * s[0]:  # near-singular: name the parameters of the weakest direction
        weak.update(k for k, c in zip(fs.names, np.abs(vt[-1])) if c > 0.3)
    notes = []
    n_logs, n_dir = len(pb.data.rpm), int(keep.sum())
    if n_logs <= n_dir:  # the jackknife needs more independent logs than directions
        notes.append(f"{n_logs} log{'s' if n_logs > 1 else ''} for {n_dir} fitted "
                     f"parameter{'s' if n_dir > 1 else ''}: the residuals within a log are "
                     "correlated, so no standard error can be estimated; they are withheld "
                     f"(fit at least {n_dir + 1} logs at different operating points)")
        stderr = np.where(np.isfinite(stderr), np.nan, stderr)
        corr = np.full_like(corr, np.nan)
    for i, j in zip(*np.triu_indices(len(fs.names), 1)):
        if abs(corr[i, j]) > 0.95:
            notes.append(f"{fs.names[i]} and {fs.names[j]} are correlated ({corr[i, j]:+.2f}): "
                         "the logs determine mainly a combination of them")
    for note in notes:
        warnings.warn(note, FitWarning, stacklevel=3)
    return FitResult(
        params=p, free=fs.names, stderr={k: float(e) for k, e in zip(fs.names, stderr)},
        correlation=corr, residual_norm=float(np.sqrt(2 * loss)), steps=steps,
        unidentifiable=tuple(k for k in fs.names if k in weak),
        model=tuple(np.asarray(a) for a in channels), result=result, warnings=tuple(notes),
    )
