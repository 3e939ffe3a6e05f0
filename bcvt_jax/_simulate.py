"""Solving the dynamic model: runs from rest, the periodic steady state, derived outputs.

Public API (all take a :class:`~bcvt_jax.Params`, crank speed ``rpm`` [rev/min]
and brake sliding torque ``brake_torque`` [N m], which replaces
``params.brake_torque``)::

    simulate(params, rpm, brake_torque, *, duration=3.0, n_samples=1200,
             samples_per_cycle=360, steady=True, **opts) -> Simulation
        # arrays of operating points (broadcast together) are vmapped; one
        # compile per shape. Raises SolverError naming the failed point.
    steady_speed_ratio(params, rpm, brake_torque, **opts) -> scalar
        # jit/grad/vmap-safe; implicit-function gradient through the orbit.
    steady_trace(params, rpm, brake_torque, ts, **opts) -> Trace
        # time series on the periodic orbit at times ts [s] (t = 0 at the start
        # of a steady crank cycle, crank angle = phase); grad/vmap-safe.
    run_trace(params, rpm, brake_torque, ts, *, y0=None, **opts) -> Trace
        # time series from rest (or state y0) at times ts [s]; grad/vmap-safe.
    periodic_state(params, rpm, brake_torque, **opts) -> Orbit

``opts`` (keyword-only, shared): ``ripple=0.0, ripple_order=1.0, phase=0.0``
(crank drive, see :class:`~bcvt_jax._dynamics.Drive`), ``rtol=1e-7,
atol=1e-6`` (solver tolerances; rad, rad/s), ``max_steps=100_000`` (per solve),
``reverse_steps=20_000`` (accepted steps a solve under ``jax.grad`` can record;
memory 8 (2 n + 3) bytes each, see :mod:`._integrate`), ``warmup_cycles=12``
(cycles run from rest before the orbit is sought).

Steady state is found directly: Newton shooting on the one-revolution map of
the state ``x = (th4k - ths, ws, wo)`` (crank-cycle-aligned), started from a
short run up from rest. The orbit's Floquet multipliers (eigenvalues of the
map's Jacobian) say whether it is the settled response: the largest modulus
must be below 1 (otherwise the rig shows a period-2 or unsettled response,
flagged ``settled = False``). Gradients of anything computed from the orbit
use the implicit function theorem (no differentiation through Newton).
"""

from __future__ import annotations

import functools

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._errors import SolverError
from ._model.dynamics import (
    Drive,
    clevis,
    make_drive,
    rest_state,
    split_state,
    torques,
    unit_phases,
    vector_field,
)
from ._model.kinematics import coupler_angle, fourbar, rocker_extremes
from ._model.params import Params
from ._solve.integrate import Config, integrate, integrate_forward
from ._solve.rodas import Rodas4

_SOLVER = Rodas4()
_TERM = dfx.ODETerm(vector_field)


class Options(eqx.Module):
    """Solver settings (static: changing them recompiles)."""

    rtol: float = eqx.field(static=True, default=1e-7)
    atol: float = eqx.field(static=True, default=1e-6)
    max_steps: int = eqx.field(static=True, default=100_000)  # per solve
    reverse_steps: int = eqx.field(static=True, default=20_000)  # kept per solve for jax.grad
    warmup_cycles: int = eqx.field(static=True, default=12)
    newton_steps: int = eqx.field(static=True, default=10)
    newton_tol: float = eqx.field(static=True, default=1e-7)  # relative map residual
    accept_tol: float = eqx.field(static=True, default=1e-4)


def _f(x):
    """Operating points as float64 arrays (ints would retrace the jitted solve)."""
    return jnp.asarray(x, dtype=float)


def _split_opts(opts):
    drive_keys = ("ripple", "ripple_order", "phase")
    d = {k: _f(opts.pop(k)) for k in drive_keys if k in opts}
    return d, Options(**opts)


def _operating_point(params: Params, rpm, brake_torque, drive_opts):
    p = params.replace(brake_torque=jnp.asarray(brake_torque, dtype=float))
    drive = make_drive(
        rpm, drive_opts.get("ripple", 0.0), drive_opts.get("ripple_order", 1.0),
        drive_opts.get("phase", 0.0),
    )
    return p, drive


def _period(drive: Drive):
    return 2 * jnp.pi / drive.w2


def _solve(p, drive, y0, t1, ts, o: Options, forward_mode=False):
    """Integrate from t = 0 to ``t1`` saving at ``ts`` (an array, or a tuple of
    arrays for several save sets); returns (ys, failed). Differentiable in
    reverse mode (discrete adjoint, :mod:`._integrate`), or in forward mode
    with ``forward_mode``."""
    cfg = Config(_TERM, _SOLVER, o.rtol, o.atol, o.max_steps, o.reverse_steps)
    single = not isinstance(ts, tuple)
    run = integrate_forward if forward_mode else integrate
    ys, failed = run(cfg, (p, drive), y0, t1, (ts,) if single else ts, 1e-5 * _period(drive))
    return (ys[0] if single else ys), jax.lax.stop_gradient(failed)


# --- the one-revolution map and its periodic orbit --------------------------------


def _to_state(p, drive, x, t):
    """Full state at time ``t`` from the reduced state x = (deflection, ws, wo)."""
    n = p.n_units
    th4k, _ = clevis(p, drive, t)
    return jnp.concatenate([th4k - x[:n], x[n : 2 * n], jnp.zeros(1), x[2 * n :]])


def _to_reduced(p, drive, y, t):
    ths, ws, _, wo = split_state(p, y)
    th4k, _ = clevis(p, drive, t)
    return jnp.concatenate([th4k - ths, ws, wo[None]])


def _cycle_map(x, p, drive, o, forward_mode=False):
    """One crank revolution from t = 0: (next reduced state, output advance [rad], failed)."""
    T = _period(drive)
    ys, failed = _solve(p, drive, _to_state(p, drive, x, 0.0), T, T[None], o, forward_mode)
    y1 = ys[-1]
    return _to_reduced(p, drive, y1, T), y1[2 * p.n_units], failed


class Orbit(eqx.Module):
    """The periodic steady state at one operating point.

    Attributes:
        x: reduced state at the start of a steady crank cycle (t = 0): spring
            deflections ``th4k - ths`` [rad] (n), housing speeds [rad/s] (n),
            output speed [rad/s].
        residual: max |map(x) - x| / (1 + |x|) at the solution [-].
        multiplier: largest modulus of the Floquet multipliers [-]; < 1 is a
            stable (settled) orbit.
        newton_steps: Newton iterations used.
        failed: 1.0 if a solve failed or Newton did not converge, else 0.0.
    """

    x: jnp.ndarray
    residual: jnp.ndarray
    multiplier: jnp.ndarray
    newton_steps: jnp.ndarray
    failed: jnp.ndarray


def _map_and_jacobian(x, p, drive, o):
    f = lambda z: _cycle_map(z, p, drive, o, forward_mode=True)[0]  # noqa: E731
    fx, jac = jax.vmap(lambda v: jax.jvp(f, (x,), (v,)), out_axes=(None, 0))(jnp.eye(x.size))
    return fx, jac.T


def _find_orbit(p, drive, o):
    """Newton shooting from a run up of ``warmup_cycles`` revolutions (no gradients;
    the run up only needs to get near the orbit, so it uses loose tolerances).

    The map is only as smooth as the adaptive solver's error (~1e-5 in x at
    rtol 1e-7), so Newton stops at ``newton_tol`` or once it stagnates below
    ``accept_tol``; the best iterate is kept.
    """
    p, drive = jax.lax.stop_gradient((p, drive))
    T = _period(drive)
    k = o.warmup_cycles
    loose = Options(rtol=max(o.rtol, 1e-6), atol=max(o.atol, 1e-6), max_steps=o.max_steps)
    ys, failed0 = _solve(p, drive, rest_state(p, drive), k * T, (k * T)[None], loose)
    x0 = _to_reduced(p, drive, ys[-1], k * T)
    scale = 1.0 + jnp.abs(x0)
    n = x0.size

    def cond(c):
        x, res, best, i, bad, stalled = c
        return (i < o.newton_steps) & (best[1] > o.newton_tol) & ~bad & ~stalled

    def body(c):
        x, res_prev, best, i, bad, _ = c
        fx, jac = _map_and_jacobian(x, p, drive, o)
        r = fx - x
        res = jnp.max(jnp.abs(r) / scale)
        better = res < best[1]
        best = jax.tree.map(lambda a, b: jnp.where(better, a, b), (x, res, jac), best)
        # damped least squares: a neutral direction (multiplier 1, e.g. an output
        # coasting on saturated drag through a cycle without engagement) gets no step
        a = jac - jnp.eye(n)
        ata = a.T @ a
        dx = -jnp.linalg.solve(ata + 1e-12 * jnp.trace(ata) * jnp.eye(n), a.T @ r)
        # damp steps much larger than the state's own size (far from the orbit)
        dx = dx * jnp.minimum(1.0, 0.5 / jnp.max(jnp.abs(dx) / scale))
        ok = jnp.all(jnp.isfinite(dx))
        bad = bad | ~ok
        stalled = (res < o.accept_tol) & (res > 0.3 * res_prev)
        # never hand a non-finite state to the solver (vmapped loops keep running)
        return jnp.where(ok, x + dx, x), res, best, i + 1, bad, stalled

    best = (x0, jnp.asarray(jnp.inf), jnp.zeros((n, n)))
    init = (x0, jnp.asarray(jnp.inf), best, jnp.asarray(0), failed0, jnp.asarray(False))
    _, _, (x, res, jac), steps, bad, _ = jax.lax.while_loop(cond, body, init)
    mult = jnp.max(jnp.abs(jnp.linalg.eigvals(jac)))
    failed = bad | ~(res <= o.accept_tol)
    return Orbit(x=x, residual=res, multiplier=mult, newton_steps=steps,
                 failed=failed.astype(float)), jac


@functools.partial(jax.custom_vjp, nondiff_argnums=(2,))
def _orbit(p, drive, o):
    return _find_orbit(p, drive, o)[0]


def _orbit_fwd(p, drive, o):
    orbit, jac = _find_orbit(p, drive, o)
    return orbit, (p, drive, orbit.x, jac)


def _orbit_bwd(o, res, ct):
    # x* = map(x*, theta)  =>  theta_bar = map_theta^T (I - map_x)^-T x_bar
    p, drive, x, jac = res
    lam = jnp.linalg.solve((jnp.eye(x.size) - jac).T, ct.x)
    _, vjp = jax.vjp(lambda pp, dd: _cycle_map(x, pp, dd, o)[0], p, drive)
    return vjp(lam)


_orbit.defvjp(_orbit_fwd, _orbit_bwd)


# --- traces ----------------------------------------------------------------------


class Trace(eqx.Module):
    """Time series of one run; per-unit fields have a trailing axis of length n.

    Attributes:
        t: time [s].
        th2: crank angle of each unit's throw [rad].
        ths, ws: housing angle [rad] and speed [rad/s].
        th4k: rigid clevis angle (rocker of the rigid linkage) [rad].
        tho, wo: output angle [rad] and speed [rad/s].
        spring_torque, clutch_torque: per unit [N m].
        ground_torque, brake_torque, bearing_torque: on the output [N m].
        link_force: coupler force F3 [N], positive pushing the clevis.
        input_torque: crank torque of each throw, F3 r2 sin(th3 - th2) [N m].
    """

    t: jnp.ndarray
    th2: jnp.ndarray
    ths: jnp.ndarray
    ws: jnp.ndarray
    th4k: jnp.ndarray
    tho: jnp.ndarray
    wo: jnp.ndarray
    spring_torque: jnp.ndarray
    clutch_torque: jnp.ndarray
    ground_torque: jnp.ndarray
    brake_torque: jnp.ndarray
    bearing_torque: jnp.ndarray
    link_force: jnp.ndarray
    input_torque: jnp.ndarray


def _trace_at(p, drive, t, y) -> Trace:
    ths, ws, tho, wo = split_state(p, y)
    fb = fourbar(p, drive.crank(t)[0] + unit_phases(p.n_units))
    th4k = fb.th4  # the clevis follows the rigid rocker
    tq = torques(p, drive, t, y)
    f3 = tq.spring / (p.r4 * jnp.sin(fb.th3 - fb.th4))
    return Trace(
        t=t, th2=fb.th2, ths=ths, ws=ws, th4k=th4k, tho=tho, wo=wo,
        spring_torque=tq.spring, clutch_torque=tq.clutch, ground_torque=tq.ground,
        brake_torque=tq.brake, bearing_torque=tq.bearing, link_force=f3,
        input_torque=f3 * p.r2 * jnp.sin(fb.th3 - fb.th2),
    )


def _make_trace(p, drive, ts, ys) -> Trace:
    return jax.vmap(lambda t, y: _trace_at(p, drive, t, y))(ts, ys)


def _raw_run(p, drive, ts, y0, o):
    ts = jnp.asarray(ts, dtype=float)
    y0 = rest_state(p, drive) if y0 is None else y0
    ys, failed = _solve(p, drive, y0, ts[-1], ts, o)
    return _make_trace(p, drive, ts, ys), failed


def _raw_steady(p, drive, ts, o):
    orbit = _orbit(p, drive, o)
    ts = jnp.asarray(ts, dtype=float)
    y0 = _to_state(p, drive, orbit.x, 0.0)
    ys, failed = _solve(p, drive, y0, ts[-1], ts, o)
    return _make_trace(p, drive, ts, ys), orbit, failed | (orbit.failed > 0)


def _raw_ratio(p, drive, o):
    orbit = _orbit(p, drive, o)
    _, advance, failed = _cycle_map(orbit.x, p, drive, o)
    return advance / (2 * jnp.pi), orbit, failed | (orbit.failed > 0)


# --- error handling ----------------------------------------------------------------

_HINT = ("raise max_steps (reverse_steps under jax.grad), loosen rtol/atol, or check the "
         "parameters (a very stiff kappa_sprag or tiny w_reg)")


def _run_jitted(fn, args, rpm, brake_torque, what):
    """Call a jitted solve; a runtime check failing inside it becomes SolverError."""
    try:
        return fn(*args)
    except (jax.errors.JaxRuntimeError, eqx.EquinoxRuntimeError) as e:
        if np.ndim(rpm) > 0:
            where = f"one of {np.size(rpm)} operating points"
        else:
            where = _point_text(rpm, brake_torque)
        cause = "non-finite state" if "non-finite" in str(e) else "solver error"
        raise SolverError(f"{what} failed at {where} ({cause}): {_HINT}") from None


def _concrete(x, shape):
    """Operating-point values for a message (NaN where they are traced)."""
    try:
        return np.broadcast_to(np.asarray(x, dtype=float), shape)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return np.full(shape, np.nan)


def _point_text(rpm, brake_torque):
    r, b = float(_concrete(rpm, ())), float(_concrete(brake_torque, ()))
    return f"{r:g} rpm, brake {b:g} N m"


def _guard(value, failed, rpm, brake_torque, what):
    """Raise SolverError (concrete) or attach an eqx.error_if check (under a trace)."""
    failed = jax.lax.stop_gradient(failed)  # concrete again under an eager jax.grad
    if isinstance(failed, jax.core.Tracer):
        return eqx.error_if(value, failed, f"bcvt: {what} failed (solver): {_HINT}")
    f = np.asarray(failed)
    if f.any():
        r, b = _concrete(rpm, f.shape), _concrete(brake_torque, f.shape)
        i = np.argwhere(f)[0]
        i = tuple(i)
        raise SolverError(
            f"{what} failed at {_point_text(r[i], b[i])} "
            f"({int(f.sum())} of {f.size} points): {_HINT}"
        )
    return value


# --- public functions --------------------------------------------------------------


@functools.partial(jax.jit, static_argnames=("o",))
def _ratio_jit(params, rpm, brake_torque, drive_opts, o):
    p, drive = _operating_point(params, rpm, brake_torque, drive_opts)
    r, _, failed = _raw_ratio(p, drive, o)
    return r, failed


def steady_speed_ratio(params: Params, rpm, brake_torque, **opts):
    """Steady-state speed ratio (output / crank rotation over a settled cycle) [-].

    jit, grad and vmap safe (gradient by the implicit function theorem on the
    periodic orbit). A failed solve raises :class:`SolverError` (or, under a
    user's ``jit``, an equinox runtime error naming the cause).
    """
    drive_opts, o = _split_opts(dict(opts))
    r, failed = _run_jitted(_ratio_jit, (params, _f(rpm), _f(brake_torque), drive_opts, o),
                            rpm, brake_torque, "steady_speed_ratio")
    return _guard(r, failed, rpm, brake_torque, "steady_speed_ratio")


@functools.partial(jax.jit, static_argnames=("o",))
def _steady_trace_jit(params, rpm, brake_torque, ts, drive_opts, o):
    p, drive = _operating_point(params, rpm, brake_torque, drive_opts)
    tr, orbit, failed = _raw_steady(p, drive, ts, o)
    return tr, failed


def steady_trace(params: Params, rpm, brake_torque, ts, **opts) -> Trace:
    """Time series on the periodic orbit at times ``ts`` [s] (increasing, >= 0),
    t = 0 at the start of a steady crank cycle (unit 0 at crank angle ``phase``);
    ``tho`` starts at 0 there. For trace-based fitting; grad/vmap safe."""
    drive_opts, o = _split_opts(dict(opts))
    args = (params, _f(rpm), _f(brake_torque), ts, drive_opts, o)
    tr, failed = _run_jitted(_steady_trace_jit, args, rpm, brake_torque, "steady_trace")
    return _guard(tr, failed, rpm, brake_torque, "steady_trace")


@functools.partial(jax.jit, static_argnames=("o",))
def _run_trace_jit(params, rpm, brake_torque, ts, y0, drive_opts, o):
    p, drive = _operating_point(params, rpm, brake_torque, drive_opts)
    return _raw_run(p, drive, ts, y0, o)


def run_trace(params: Params, rpm, brake_torque, ts, *, y0=None, **opts) -> Trace:
    """Time series from rest (MODEL.md section 2) or from state ``y0`` at times
    ``ts`` [s] (increasing, ts[0] >= 0). State layout: see ``_dynamics``."""
    drive_opts, o = _split_opts(dict(opts))
    args = (params, _f(rpm), _f(brake_torque), ts, y0, drive_opts, o)
    tr, failed = _run_jitted(_run_trace_jit, args, rpm, brake_torque, "run_trace")
    return _guard(tr, failed, rpm, brake_torque, "run_trace")


def periodic_state(params: Params, rpm, brake_torque, **opts) -> Orbit:
    """The periodic orbit (see :class:`Orbit`) at one operating point; vmappable."""
    drive_opts, o = _split_opts(dict(opts))
    orbit = _run_jitted(_orbit_jit, (params, _f(rpm), _f(brake_torque), drive_opts, o),
                        rpm, brake_torque, "periodic_state")
    return _guard(orbit, orbit.failed > 0, rpm, brake_torque, "periodic_state")


@functools.partial(jax.jit, static_argnames=("o",))
def _orbit_jit(params, rpm, brake_torque, drive_opts, o):
    p, drive = _operating_point(params, rpm, brake_torque, drive_opts)
    return _orbit(p, drive, o)


# --- simulate: many operating points, derived outputs -------------------------------


class Simulation(eqx.Module):
    """Result of :func:`simulate`; leading axes are those of the operating points.

    Run from rest (MODEL.md section 2) over ``[0, duration]``:
        rpm, brake_torque: the operating points [rev/min, N m].
        run: :class:`Trace` at ``n_samples`` equally spaced times.
        window_speed_ratio: speed ratio over the last whole crank cycle of the
            run [-] (still transient where the spring settles slowly).

    Periodic steady state (``steady=True``; NaN-free, else SolverError):
        speed_ratio: output / crank rotation over one settled cycle [-].
        settled: True where the orbit is stable (multiplier < 1) and found.
        multiplier: largest Floquet multiplier modulus [-] (>= 1: the rig would
            show a period-2 or unsettled response, not this orbit).
        cycle: :class:`Trace` over one steady crank cycle, ``samples_per_cycle + 1``
            samples from t = 0 (crank at ``phase``) to one period.
        engage_angle, release_angle: crank angle of each unit's own throw [deg,
            0..360) where its clutch engages (torque rises above
            ``kappa_sprag * sprag_eps``) after the bottom of the rocker stroke, and
            where it next releases; NaN for a unit that never engages/releases.
        engaged_fraction: fraction of the cycle each clutch is engaged [-].
        n_engagements: engagements per cycle of each clutch [-].
        output_torque: mean brake torque as it acts on the output [N m].
        output_torque_max: its peak [N m].
        link_force_max: peak |F3| of each coupler [N].
        input_torque_mean, input_torque_max: crank torque, all throws [N m].
        bearing_load_o2, bearing_load_o4, casing_force: peak radial loads on the
            crank bearing O2, the output-axis bearing O4 and their vector sum
            (sprag mass eccentricity included if given) [N].
    """

    rpm: jnp.ndarray
    brake_torque: jnp.ndarray
    run: Trace
    window_speed_ratio: jnp.ndarray
    speed_ratio: jnp.ndarray | None = None
    settled: jnp.ndarray | None = None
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
    bearing_load_o2: jnp.ndarray | None = None
    bearing_load_o4: jnp.ndarray | None = None
    casing_force: jnp.ndarray | None = None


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
    dws = (tr.spring_torque - tr.clutch_torque) / p.J_sprag
    er = jnp.stack([jnp.cos(tr.ths), jnp.sin(tr.ths)], axis=-1)
    et = jnp.stack([-jnp.sin(tr.ths), jnp.cos(tr.ths)], axis=-1)
    m_a = p.sprag_mass * p.sprag_com_offset * (
        -(tr.ws**2)[..., None] * er + dws[..., None] * et
    )
    load_o2 = -jnp.sum(f, axis=-2)
    load_o4 = jnp.sum(f - m_a, axis=-2)
    norm = lambda v: jnp.sqrt(jnp.sum(v**2, axis=-1))  # noqa: E731
    return norm(load_o2), norm(load_o4), norm(load_o2 + load_o4)


def _point(p, drive, o, duration, n_samples, samples_per_cycle, steady):
    T = _period(drive)
    ts = jnp.linspace(0.0, duration, n_samples)
    k = jnp.maximum(jnp.floor(duration / T), 1.0)
    window = jnp.stack([(k - 1.0) * T, k * T])
    t1 = jnp.maximum(duration, k * T)
    (ys, yw), failed = _solve(p, drive, rest_state(p, drive), t1, (ts, window), o)
    n = p.n_units
    out = dict(run=_make_trace(p, drive, ts, ys),
               window_speed_ratio=(yw[1, 2 * n] - yw[0, 2 * n]) / (2 * jnp.pi))
    if not steady:
        return out, failed
    orbit = _orbit(p, drive, o)
    tc = jnp.linspace(0.0, T, samples_per_cycle + 1)
    yc, failed_c = _solve(p, drive, _to_state(p, drive, orbit.x, 0.0), T, tc, o)
    cyc = _make_trace(p, drive, tc, yc)
    eng = engagement(p, cyc)
    o2, o4, casing = bearing_loads(p, cyc)
    total_in = jnp.sum(cyc.input_torque[:-1], axis=-1)
    out.update(
        speed_ratio=cyc.tho[-1] / (2 * jnp.pi),
        settled=(orbit.failed == 0) & (orbit.multiplier < 1.0),
        multiplier=orbit.multiplier,
        cycle=cyc,
        engage_angle=eng[0], release_angle=eng[1], engaged_fraction=eng[2],
        n_engagements=eng[3],
        output_torque=jnp.mean(cyc.brake_torque[:-1]),
        output_torque_max=jnp.max(cyc.brake_torque),
        link_force_max=jnp.max(jnp.abs(cyc.link_force), axis=0),
        input_torque_mean=jnp.mean(total_in), input_torque_max=jnp.max(total_in),
        bearing_load_o2=jnp.max(o2), bearing_load_o4=jnp.max(o4), casing_force=jnp.max(casing),
    )
    return out, failed | failed_c | (orbit.failed > 0)


@functools.partial(jax.jit, static_argnames=("o", "n_samples", "samples_per_cycle", "steady"))
def _simulate_jit(params, rpm, brake_torque, duration, drive_opts, o, n_samples,
                  samples_per_cycle, steady):
    def one(r, b):
        p, drive = _operating_point(params, r, b, drive_opts)
        return _point(p, drive, o, duration, n_samples, samples_per_cycle, steady)

    return jax.vmap(one)(rpm, brake_torque)


def simulate(params: Params, rpm, brake_torque, *, duration=3.0, n_samples=1200,
             samples_per_cycle=360, steady=True, **opts) -> Simulation:
    """Simulate operating points ``rpm`` [rev/min] x ``brake_torque`` [N m]
    (broadcast together; vmapped, compiled once per shape): a run from rest over
    ``duration`` [s] and, with ``steady``, the periodic steady state and its
    derived outputs. See :class:`Simulation`; options as in the module docstring.
    Raises :class:`SolverError` naming the first failed operating point."""
    rpm, brake_torque = np.broadcast_arrays(np.asarray(rpm, float), np.asarray(brake_torque, float))
    shape = rpm.shape
    if not np.all(np.isfinite(rpm)) or np.any(rpm <= 0):
        raise SolverError(f"crank speed must be positive, got rpm = {rpm.ravel()[0]:g}")
    if not np.all(np.isfinite(brake_torque)) or np.any(brake_torque < 0):
        raise SolverError("brake_torque must be >= 0 N m")
    if not duration > 0:
        raise SolverError(f"duration must be positive, got {duration:g} s")
    drive_opts, o = _split_opts(dict(opts))
    out, failed = _run_jitted(_simulate_jit, (
        params, _f(rpm.ravel()), _f(brake_torque.ravel()), _f(duration), drive_opts, o,
        int(n_samples), int(samples_per_cycle), bool(steady),
    ), rpm.ravel(), brake_torque.ravel(), "simulate")
    _guard(out, failed, rpm.ravel(), brake_torque.ravel(), "simulate")
    out = jax.tree.map(lambda a: a.reshape(shape + a.shape[1:]), out)
    return Simulation(rpm=jnp.asarray(rpm), brake_torque=jnp.asarray(brake_torque), **out)
