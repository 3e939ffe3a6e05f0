"""Solving the dynamic model for users: runs from rest, the periodic steady state,
derived outputs.

Public API (all take a :class:`~bcvt_jax.Params`, crank speed ``rpm`` [rev/min]
and brake sliding torque ``brake_torque`` [N m], which replaces
``params.brake_torque``)::

    simulate(params, rpm, brake_torque, *, duration=3.0, n_samples=1200,
             samples_per_cycle=360, steady=True, throw=True, **opts) -> Simulation
        # arrays of operating points (broadcast together) are vmapped.
    steady_speed_ratio(params, rpm, brake_torque, *, throw=True, **opts)
        # scalar or array; jit/grad/vmap-safe (implicit-function gradient).
    steady_trace(params, rpm, brake_torque, ts, **opts) -> Trace
        # time series on the periodic orbit at times ts [s] (t = 0 at the start
        # of a steady crank cycle, crank angle = phase); grad/vmap-safe.
    run_trace(params, rpm, brake_torque, ts, *, y0=None, **opts) -> Trace
        # time series from rest (or state y0) at times ts [s]; grad/vmap-safe.
    periodic_state(params, rpm, brake_torque, **opts) -> Orbit

``opts`` (keyword-only, shared): ``ripple=0.0, ripple_order=1.0, phase=0.0``
(crank drive, see :class:`~bcvt_jax.Drive`) and the fields of
:class:`~bcvt_jax.Options` (``rtol=1e-7``, ``atol=1e-6``, ``max_steps``, ...).
A failed point raises :class:`~bcvt_jax.SolverError` naming it, or with
``throw=False`` is reported in the result's ``result`` field. Under a user's
``jit``/``vmap`` a failure gives NaN (``EQX_ON_ERROR=nan``, set by bcvt_jax).
The solve layer itself lives in :mod:`bcvt_jax._solve`.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._errors import RESULTS, ParameterError, SolverError, failed, messages
from ._model.dynamics import Motor, base_gap, rest_state
from ._model.kinematics import coupler_angle, rocker_extremes
from ._model.motor import motor_current
from ._model.params import Params
from ._programs import Program, padded_chunks
from ._solve.orbit import Orbit, orbit, orbit_start, settle
from ._solve.solve import (
    Trace,
    check_points,
    is_traced,
    make_trace,
    operating_point,
    period,
    run,
    run_cycle,
    solve,
    split_options,
)

__all__ = ["Orbit", "Simulation", "Trace", "periodic_state", "run_trace", "simulate",
           "steady_speed_ratio", "steady_trace"]


# --- one wrapper for every public function -------------------------------------------


def _point_text(rpm, brake_torque) -> str:
    return f"{float(rpm):g} rpm, brake {float(brake_torque):g} N m"


def _finish(value, result, rpm, brake_torque, what: str, throw: bool):
    """Raise :class:`SolverError` naming the first failed point (``throw``, concrete
    values), attach a runtime check (under a user's trace), or return as is."""
    bad = jax.lax.stop_gradient(failed(result))  # concrete again under an eager jax.grad
    if isinstance(bad, jax.core.Tracer):
        return eqx.error_if(value, bad, f"bcvt: {what} failed: {RESULTS.solver_failed}")
    bad = np.asarray(bad)
    if throw and bad.any():
        i = tuple(np.argwhere(bad)[0]) if bad.ndim else ()
        r, b = (np.broadcast_to(np.asarray(x, float), bad.shape)[i] for x in (rpm, brake_torque))
        first = messages(jax.tree.map(lambda v: v[i], result))[0]
        count = f" ({int(bad.sum())} of {bad.size} points)" if bad.ndim else ""
        raise SolverError(f"{what} failed at {_point_text(r, b)}{count}: {first}")
    return value


#: Operating points per compiled call. Grids of any size run as chunks of this
#: many points (the last padded with copies of its first point, which settle with
#: it), so one compiled program serves every grid size.
CHUNK = 8


def _call(program, params, rpm, brake_torque, args, opts, what, throw=True, **static):
    """Validate the operating points (when concrete), run ``program`` (it returns
    ``(value, result)``) over them in chunks of :data:`CHUNK`, and :func:`_finish`;
    returns ``(value, result)``."""
    drive_opts, o = split_options(opts)
    if o.motor and "duty" in drive_opts and not is_traced(params, drive_opts):
        from ._model.motor import speed_for

        if not np.all(np.asarray(speed_for(params, drive_opts["duty"], 0.0)) > 0):
            raise ParameterError(f"at duty {float(np.min(drive_opts['duty'])):g} the motor "
                                 "cannot overcome its own friction (motor_no_load_current): "
                                 "raise the duty")
    run_ = functools.partial(program, params, o=o, **static)
    if is_traced(params, rpm, brake_torque, args, drive_opts):
        value, result = run_(jnp.asarray(rpm, float), jnp.asarray(brake_torque, float),
                             *args, drive_opts)
    else:
        rpm, brake_torque = check_points(rpm, brake_torque)
        value, result = _chunked(run_, rpm, brake_torque, args, drive_opts)
    return _finish(value, result, rpm, brake_torque, what, throw), result


def _chunked(run_, rpm, brake_torque, args, drive_opts):
    """``run_`` on concrete points: one scalar call, or chunks of :data:`CHUNK`."""
    shape, n = rpm.shape, rpm.size
    if n == 1:
        out = run_(rpm.reshape(()), brake_torque.reshape(()), *args, drive_opts)
        return jax.tree.map(lambda a: np.asarray(a).reshape(shape + np.shape(a)), out)
    from tqdm import tqdm

    r, b = rpm.reshape(-1), brake_torque.reshape(-1)
    parts = []
    chunks = padded_chunks(n, CHUNK)
    for idx in tqdm(chunks, desc="operating points", unit="chunk", disable=None if
                    len(chunks) > 2 else True, leave=False):
        parts.append(run_(r[idx], b[idx], *args, drive_opts))
    out = jax.tree.map(lambda *a: np.concatenate([np.asarray(x) for x in a])[:n], *parts)
    return jax.tree.map(lambda a: a.reshape(shape + a.shape[1:]), out)


def _describe(what):
    def describe(params, rpm, *args, o, **static):
        points = "one operating point" if np.ndim(rpm) == 0 else f"{np.size(rpm)} points"
        units = f", {params.n_units} sprag units" if params.n_units > 1 else ""
        return f"the dynamic model: {what} ({points}{units})"

    return describe


def _over_points(what):
    """Decorator: ``fn(p, drive, *args, o=..., **static)`` as a :class:`Program` of
    (params, rpm, brake_torque, *args, drive_opts), vmapped over the operating
    points' axis when they are arrays."""

    def wrap(fn):
        def program(params, rpm, brake_torque, *args, **kw):
            *args, drive_opts = args

            def one(r, b):
                p, drive = operating_point(params, r, b, drive_opts, kw["o"].motor)
                return fn(p, drive, *args, **kw)

            shape = jnp.shape(rpm)
            if not shape:
                return one(rpm, brake_torque)
            out = jax.vmap(one)(rpm.reshape(-1), brake_torque.reshape(-1))
            return jax.tree.map(lambda a: a.reshape(shape + a.shape[1:]), out)

        return Program(program, fn.__name__.strip("_"), _describe(what))

    return wrap


# --- the programs ----------------------------------------------------------------------


@_over_points("settled speed ratio")
def _ratio(p, drive, *, o):
    _, _, ratio, result = settle(p, drive, o)
    return ratio, result


@_over_points("periodic orbit")
def _orbit(p, drive, *, o):
    orb = orbit(p, drive, o)
    return orb, orb.result


@_over_points("steady trace")
def _steady_trace(p, drive, ts, *, o):
    orb = orbit(p, drive, o)
    tr, result = run(p, *orbit_start(p, drive, orb.x), ts, o)
    return tr, RESULTS.where(failed(orb.result), orb.result, result)


@_over_points("run from rest")
def _run_trace(p, drive, ts, y0, *, o):
    return run(p, drive, rest_state(p, drive) if y0 is None else y0, ts, o)


# --- public functions --------------------------------------------------------------


def steady_speed_ratio(params: Params, rpm, brake_torque, *, throw: bool = True, **opts):
    """Steady-state speed ratio (output / crank rotation over a settled cycle) [-].

    ``rpm`` and ``brake_torque`` may be arrays (broadcast together; one vmapped
    solve). jit, grad and vmap safe (gradient by the implicit function theorem
    on the periodic orbit). A failed point raises :class:`SolverError` naming it;
    with ``throw=False`` its ratio is NaN.
    """
    ratio, result = _call(_ratio, params, rpm, brake_torque, (), opts, "steady_speed_ratio",
                          throw=throw)
    return ratio if throw else jnp.where(failed(result), jnp.nan, ratio)


def steady_trace(params: Params, rpm, brake_torque, ts, **opts) -> Trace:
    """Time series on the periodic orbit at times ``ts`` [s] (increasing, >= 0),
    t = 0 at the start of a steady crank cycle (unit 0 at crank angle ``phase``);
    ``tho`` starts at 0 there. For trace-based fitting; grad/vmap safe."""
    return _call(_steady_trace, params, rpm, brake_torque, (jnp.asarray(ts, float),), opts,
                 "steady_trace")[0]


def run_trace(params: Params, rpm, brake_torque, ts, *, y0=None, **opts) -> Trace:
    """Time series from rest (docs/model.md section 2) or from state ``y0`` at
    times ``ts`` [s] (increasing, ts[0] >= 0). State layout: see
    :mod:`bcvt_jax._model.dynamics` (the motor's, ``motor=True``, needs ``duty``)."""
    if opts.get("motor") and opts.get("duty") is None:
        raise ParameterError("a run of the motor drive needs its duty (the speed is found "
                             "only on the periodic orbit)")
    return _call(_run_trace, params, rpm, brake_torque, (jnp.asarray(ts, float), y0), opts,
                 "run_trace")[0]


def periodic_state(params: Params, rpm, brake_torque, *, throw: bool = True, **opts) -> Orbit:
    """The periodic orbit (see :class:`Orbit`) at one operating point; vmappable. With
    ``throw=False`` a failure is in its ``result`` instead of raised."""
    return _call(_orbit, params, rpm, brake_torque, (), opts, "periodic_state",
                 throw=throw)[0]


# --- simulate: many operating points, derived outputs -------------------------------


class Simulation(eqx.Module):
    """Result of :func:`simulate`; leading axes are those of the operating points.

    Run from rest (docs/model.md section 2) over ``[0, duration]``:
        rpm, brake_torque: the operating points [rev/min, N m].
        run: :class:`Trace` at ``n_samples`` equally spaced times.
        window_speed_ratio: speed ratio over the last whole crank cycle of the
            run [-] (still transient where the spring settles slowly).

    Periodic steady state (``steady=True``):
        speed_ratio: output / crank rotation over the settled orbit's period [-].
        settled: True where a stable periodic orbit was found (``period`` > 0).
        period: the settled orbit's period in crank revolutions: 1, 2 where the
            period-1 orbit has lost its stability by period doubling, 0 where no
            stable periodic orbit was found (then the other outputs are those of
            the unstable period-1 orbit, which the rig would not show) [-].
        multiplier: largest Floquet multiplier modulus of the map over that
            period [-] (< 1: stable).
        cycle: :class:`Trace` over the orbit's period (one crank revolution, two
            past a period doubling), ``samples_per_cycle + 1`` samples from
            t = 0 (crank at ``phase``).
        engage_angle, release_angle: crank angle of each unit's own throw [deg,
            0..360) where its clutch engages (torque rises above
            ``kappa_sprag * sprag_eps``) after the bottom of the rocker stroke, and
            where it next releases; NaN for a unit that never engages/releases.
        engaged_fraction: fraction of the cycle each clutch is engaged [-].
        n_engagements: engagements per crank revolution of each clutch [-].
        output_torque: mean brake torque as it acts on the output [N m].
        output_torque_max: its peak [N m].
        link_force_max: peak |F3| of each coupler [N].
        input_torque_mean, input_torque_max: crank torque, all throws [N m].
        input_power, output_power: mean power into the crank and into the brake
            over the cycle [W], integrated along the solve (the difference is lost
            in bearings, damping, clutch slip).
        efficiency: output_power / input_power [-] (NaN where no power goes in).
        bearing_load_o2, bearing_load_o4, casing_force: peak radial loads on the
            crank bearing O2, the output-axis bearing O4 and their vector sum
            (sprag mass eccentricity included if given) [N].
        base_margin: the housings' least distance to the base's travel stops over
            the cycle [rad] (negative: pressed past a stop); given with no base
            too, where the stops would be (``base_clearance``).
        base_torque_max: peak torque of the stops on a housing [N m] (0: no base).
        base_contact_fraction: fraction of the cycle a housing is past a stop [-].

    With the DC motor (``motor=True``, steady state only):
        duty: the PWM duty [-] (found where the point holds the speed).
        crank_rpm: mean crank speed [rev/min] (found where it holds ``duty``).
        crank_speed_ripple: half the crank speed's range over the cycle over its
            mean [-] (0.03: the seed's +-3 %).
        motor_current_mean, motor_current_max: armature current [A].
        electrical_power: mean power the motor draws, duty x voltage x current [W].
        motor_efficiency: the motor's shaft power over ``electrical_power`` [-].
        overall_efficiency: ``output_power`` over ``electrical_power`` [-].
        result: :class:`~bcvt_jax.RESULTS` of each point (with ``throw=False``
            a failed point keeps its place, its outputs NaN or meaningless).
    """

    rpm: jnp.ndarray
    brake_torque: jnp.ndarray
    run: Trace
    window_speed_ratio: jnp.ndarray
    speed_ratio: jnp.ndarray | None = None
    settled: jnp.ndarray | None = None
    period: jnp.ndarray | None = None
    multiplier: jnp.ndarray | None = None
    cycle: Trace | None = None
    engage_angle: jnp.ndarray | None = None
    release_angle: jnp.ndarray | None = None
    engaged_fraction: jnp.ndarray | None = None
    n_engagements: jnp.ndarray | None = None
    output_torque: jnp.ndarray | None = None
    output_torque_max: jnp.ndarray | None = None
    link_force_max: jnp.ndarray | None = None
    input_torque_mean: jnp.ndarray | None = None
    input_torque_max: jnp.ndarray | None = None
    input_power: jnp.ndarray | None = None
    output_power: jnp.ndarray | None = None
    efficiency: jnp.ndarray | None = None
    bearing_load_o2: jnp.ndarray | None = None
    bearing_load_o4: jnp.ndarray | None = None
    casing_force: jnp.ndarray | None = None
    base_margin: jnp.ndarray | None = None
    base_torque_max: jnp.ndarray | None = None
    base_contact_fraction: jnp.ndarray | None = None
    duty: jnp.ndarray | None = None
    crank_rpm: jnp.ndarray | None = None
    crank_speed_ripple: jnp.ndarray | None = None
    motor_current_mean: jnp.ndarray | None = None
    motor_current_max: jnp.ndarray | None = None
    electrical_power: jnp.ndarray | None = None
    motor_efficiency: jnp.ndarray | None = None
    overall_efficiency: jnp.ndarray | None = None
    result: RESULTS | None = None


def engagement(p: Params, tr: Trace):
    """Engagement of each clutch over one sampled cycle ``tr`` (last sample = first
    + one period, dropped): (engage_angle, release_angle [deg], engaged_fraction,
    n_engagements), each shape (n,)."""
    on = tr.ws[:-1] > tr.wo[:-1, None]  # housing drives the output: (N, n)
    prev = jnp.roll(on, 1, axis=0)
    rising, falling = on & ~prev, ~on & prev
    th2 = jnp.mod(tr.th2[:-1], 2 * jnp.pi)  # each unit's own crank angle
    bottom = rocker_extremes(p).th2_bottom
    after_bottom = jnp.mod(th2 - bottom, 2 * jnp.pi)
    i_on = jnp.argmin(jnp.where(rising, after_bottom, jnp.inf), axis=0)
    start = jnp.take_along_axis(after_bottom, i_on[None], axis=0)[0]
    after_on = jnp.mod(after_bottom - start, 2 * jnp.pi)
    i_off = jnp.argmin(jnp.where(falling, after_on, jnp.inf), axis=0)
    deg = lambda i: jnp.degrees(jnp.take_along_axis(th2, i[None], axis=0)[0])  # noqa: E731
    has_on, has_off = jnp.any(rising, axis=0), jnp.any(falling, axis=0)
    return (
        jnp.where(has_on, deg(i_on), jnp.nan),
        jnp.where(has_on & has_off, deg(i_off), jnp.nan),
        jnp.mean(on, axis=0),
        jnp.sum(rising, axis=0).astype(float),
    )


def bearing_loads(p: Params, tr: Trace):
    """Radial loads [N] at every sample, shape (N,): crank bearing O2, output-axis
    bearing O4, and their vector sum (the casing force)."""
    th3 = coupler_angle(p, tr.th2, tr.th4k)
    u3 = jnp.stack([jnp.cos(th3), jnp.sin(th3)], axis=-1)  # (N, n, 2)
    f = tr.link_force[..., None] * u3  # coupler force on each clevis
    dws = (tr.spring_torque - tr.clutch_torque + tr.base_torque) / p.J_sprag
    er = jnp.stack([jnp.cos(tr.ths), jnp.sin(tr.ths)], axis=-1)
    et = jnp.stack([-jnp.sin(tr.ths), jnp.cos(tr.ths)], axis=-1)
    m_a = p.sprag_mass * p.sprag_com_offset * (
        -(tr.ws**2)[..., None] * er + dws[..., None] * et
    )
    load_o2 = -jnp.sum(f, axis=-2)
    load_o4 = jnp.sum(f - m_a, axis=-2)
    norm = lambda v: jnp.sqrt(jnp.sum(v**2, axis=-1))  # noqa: E731
    return norm(load_o2), norm(load_o4), norm(load_o2 + load_o4)


def motor_outputs(p: Params, drive: Motor, cyc: Trace, power_out):
    """The motor's outputs over a sampled cycle ``cyc`` (last sample dropped): see
    :class:`Simulation`."""
    w2, tm = cyc.crank_speed[:-1], cyc.motor_torque[:-1]
    i = motor_current(p, drive.duty, w2)
    electrical = jnp.mean(drive.duty * p.motor_voltage * i)
    mechanical = jnp.mean(tm * w2)
    mean = jnp.mean(w2)
    return dict(duty=drive.duty, crank_rpm=mean * 30.0 / jnp.pi,
                crank_speed_ripple=(jnp.max(w2) - jnp.min(w2)) / (2 * mean),
                motor_current_mean=jnp.mean(i), motor_current_max=jnp.max(i),
                electrical_power=electrical, motor_efficiency=mechanical / electrical,
                overall_efficiency=power_out / electrical)


def _point(p, drive, duration, *, o, n_samples, samples_per_cycle, steady):
    # the motor's run from rest needs the duty (or speed) its orbit finds
    orb = orbit(p, drive, o) if steady or isinstance(drive, Motor) else None
    if isinstance(drive, Motor):
        drive = orbit_start(p, drive, orb.x)[0]
    T = period(drive)
    ts = jnp.linspace(0.0, duration, n_samples)
    k = jnp.maximum(jnp.floor(duration / T), 1.0)
    window = jnp.stack([(k - 1.0) * T, k * T])
    t1 = jnp.maximum(duration, k * T)
    (ys, yw), result = solve(p, drive, rest_state(p, drive), t1, (ts, window), o)
    n = p.n_units
    out = dict(run=make_trace(p, drive, ts, ys),
               window_speed_ratio=(yw[1, 2 * n] - yw[0, 2 * n]) / (2 * jnp.pi))
    if not steady:
        return out, result
    m = orb.revolutions  # the settled cycle: one revolution, or two past a period doubling
    tc = jnp.linspace(0.0, m * T, samples_per_cycle + 1)
    cyc, powers, result_c = run_cycle(p, *orbit_start(p, drive, orb.x), tc, o)
    power_in, power_out = powers.input, powers.output
    eng = engagement(p, cyc)
    o2, o4, casing = bearing_loads(p, cyc)
    total_in = jnp.sum(cyc.input_torque[:-1], axis=-1)
    gap = jnp.min(base_gap(p, cyc.ths[:-1]), axis=-1)
    out.update(
        speed_ratio=cyc.tho[-1] / (2 * jnp.pi * m),
        settled=orb.period > 0,
        period=orb.period,
        multiplier=orb.multiplier,
        cycle=cyc,
        engage_angle=eng[0], release_angle=eng[1], engaged_fraction=eng[2],
        n_engagements=eng[3] / m,
        output_torque=jnp.mean(cyc.brake_torque[:-1]),
        output_torque_max=jnp.max(cyc.brake_torque),
        link_force_max=jnp.max(jnp.abs(cyc.link_force), axis=0),
        input_torque_mean=jnp.mean(total_in), input_torque_max=jnp.max(total_in),
        input_power=power_in, output_power=power_out,
        efficiency=jnp.where(power_in > 0, power_out / jnp.where(power_in > 0, power_in, 1.0),
                             jnp.nan),
        bearing_load_o2=jnp.max(o2), bearing_load_o4=jnp.max(o4), casing_force=jnp.max(casing),
        base_margin=jnp.min(gap), base_torque_max=jnp.max(jnp.abs(cyc.base_torque)),
        base_contact_fraction=jnp.mean((gap < 0).astype(float)),
    )
    if isinstance(drive, Motor):
        out.update(motor_outputs(p, drive, cyc, power_out))
    for r in (orb.result, result_c):
        result = RESULTS.where(failed(result), result, r)
    return out, result


_simulate = _over_points("simulation")(_point)


def simulate(params: Params, rpm, brake_torque, *, duration=3.0, n_samples=1200,
             samples_per_cycle=360, steady=True, throw=True, **opts) -> Simulation:
    """Simulate operating points ``rpm`` [rev/min] x ``brake_torque`` [N m]
    (broadcast together; vmapped): a run from rest over ``duration`` [s] and,
    with ``steady``, the periodic steady state and its derived outputs. See
    :class:`Simulation`; options as in the module docstring. Raises
    :class:`SolverError` naming the first failed operating point, unless
    ``throw=False``."""
    rpm, brake_torque = check_points(rpm, brake_torque)
    if not duration > 0:
        raise ParameterError(f"duration must be positive, got {duration:g} s")
    out, result = _call(_simulate, params, rpm, brake_torque, (jnp.asarray(duration, float),),
                        opts, "simulate", throw=throw, n_samples=int(n_samples),
                        samples_per_cycle=int(samples_per_cycle), steady=bool(steady))
    return Simulation(rpm=jnp.asarray(rpm), brake_torque=jnp.asarray(brake_torque),
                      result=result, **out)
