"""The solve layer's face: solver settings, operating points, one adaptive solve, traces.

Everything that integrates the dynamic model (:mod:`bcvt_jax._model.dynamics`,
docs/model.md section 2) goes through :func:`solve`: the Rodas4 solver of
:mod:`.rodas` under diffrax, differentiable in reverse mode (the discrete
adjoint of :mod:`.integrate`) or in forward mode. Failures come back as a
:class:`~bcvt_jax.RESULTS` value, never as an exception: the public functions
decide whether to raise.
"""

from __future__ import annotations

import dataclasses

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._errors import RESULTS, ParameterError
from .._model.dynamics import (
    WORK_INTEGRALS,
    Drive,
    Motor,
    crank_state,
    make_drive,
    split_state,
    torques,
    unit_phases,
    vector_field,
    vector_field_with_work,
)
from .._model.kinematics import fourbar
from .._model.params import Params
from .integrate import Config, integrate, integrate_forward
from .linear import Arrowhead, Dense, WithIntegrals
from .rodas import Rodas4

_TERM = dfx.ODETerm(vector_field)
_WORK_TERM = dfx.ODETerm(vector_field_with_work)
#: Options of the crank drive (see :class:`~bcvt_jax.Drive`; ``duty`` for the
#: motor, :class:`~bcvt_jax._model.dynamics.Motor`), traced, not static.
DRIVE_KEYS = ("ripple", "ripple_order", "phase", "duty")
#: The crank drive's options where not given: always present, so that giving one
#: at its default (``ripple=0``) runs the same compiled program as leaving it out.
DRIVE_DEFAULTS = {"ripple": 0.0, "ripple_order": 1.0, "phase": 0.0}


class Options(eqx.Module):
    """Solver settings of the dynamic model (static: changing one recompiles).

    Attributes:
        rtol, atol: step-size control tolerances [-, rad and rad/s].
        max_steps: steps one solve may take.
        reverse_steps: accepted steps a solve under ``jax.grad`` can record
            (memory ``8 (2 n + 3)`` bytes each, see :mod:`.integrate`).
        warmup_cycles: crank cycles run from rest before the orbit is sought.
        newton_steps: iterations of the orbit search with the revolution map's exact
            Jacobian (and, from three units on, Broyden steps between two of them).
        newton_tol: relative residual of the one-revolution map that stops Newton.
        accept_tol: largest relative residual accepted as an orbit.
        motor: drive the crank by the DC motor (:class:`~bcvt_jax._model.dynamics.Motor`):
            at the operating point's mean speed, or at the drive option ``duty``.
    """

    rtol: float = eqx.field(static=True, default=1e-7)
    atol: float = eqx.field(static=True, default=1e-6)
    max_steps: int = eqx.field(static=True, default=100_000)
    reverse_steps: int = eqx.field(static=True, default=20_000)
    warmup_cycles: int = eqx.field(static=True, default=12)
    newton_steps: int = eqx.field(static=True, default=10)
    newton_tol: float = eqx.field(static=True, default=1e-7)
    accept_tol: float = eqx.field(static=True, default=1e-4)
    motor: bool = eqx.field(static=True, default=False)


def is_traced(*xs) -> bool:
    """True where any leaf of ``xs`` is a JAX tracer (under a user's jit/grad/vmap)."""
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree.leaves(xs))


def split_options(opts: dict) -> tuple[dict, Options]:
    """Keyword options of the public functions: (drive options as float arrays, those
    of :data:`DRIVE_DEFAULTS` always, ``duty`` where given; :class:`Options` from the
    rest). Unknown names raise :class:`ParameterError`."""
    opts = dict(opts)
    drive = {k: jnp.asarray(opts.pop(k), dtype=float) for k in DRIVE_KEYS
             if opts.get(k) is not None}
    for k in DRIVE_KEYS:
        opts.pop(k, None)
    if opts.get("motor") and ({"ripple", "ripple_order"} & set(drive)):
        raise ParameterError("a crank-speed ripple is for the prescribed drive; the motor's "
                             "crank speed follows from its load")
    if "duty" in drive and not opts.get("motor"):
        raise ParameterError("duty is the motor's: give motor=True (bcvt: --motor)")
    if "duty" in drive and not is_traced(drive["duty"]):
        d = np.asarray(drive["duty"])
        if not np.all(np.isfinite(d) & (d > 0) & (d <= 1)):
            raise ParameterError(f"duty must be in (0, 1], got {d.flat[0]:g}")
    drive = {k: jnp.asarray(v, dtype=float) for k, v in DRIVE_DEFAULTS.items()} | drive
    known = {f.name for f in dataclasses.fields(Options)}
    unknown = [k for k in opts if k not in known]
    if unknown:
        raise ParameterError(f"unknown option {unknown[0]!r} (known: "
                             f"{', '.join(sorted(known | set(DRIVE_KEYS)))})")
    return drive, Options(**opts)


def check_points(rpm, brake_torque) -> tuple[np.ndarray, np.ndarray]:
    """Operating points as float arrays broadcast together; a crank speed that is
    not positive and finite, or a brake torque that is negative or not finite,
    raises :class:`ParameterError` naming it."""
    try:
        rpm, torque = np.broadcast_arrays(np.asarray(rpm, float), np.asarray(brake_torque, float))
    except ValueError:
        raise ParameterError(f"rpm (shape {np.shape(rpm)}) and brake torque (shape "
                             f"{np.shape(brake_torque)}) do not broadcast together") from None
    bad = ~(np.isfinite(rpm) & (rpm > 0))
    if bad.any():
        raise ParameterError(f"rpm must be positive and finite (crank speed), got "
                             f"{rpm[bad].flat[0]:g}")
    bad = ~(np.isfinite(torque) & (torque >= 0))
    if bad.any():
        raise ParameterError(f"brake torque must be >= 0 N m and finite, got "
                             f"{torque[bad].flat[0]:g}")
    return rpm, torque


def operating_point(params: Params, rpm, brake_torque, drive_opts=None, motor: bool = False):
    """``params`` with the brake set to ``brake_torque`` [N m], and the drive at
    ``rpm`` [rev/min] with ``drive_opts`` (``ripple``, ``ripple_order``, ``phase``):
    a :class:`Drive`, or with ``motor`` a :class:`Motor` that holds that mean speed
    (or, given ``duty``, that duty)."""
    d = DRIVE_DEFAULTS | (drive_opts or {})
    p = params.replace(brake_torque=jnp.asarray(brake_torque, dtype=float))
    drive = make_drive(rpm, d["ripple"], d["ripple_order"], d["phase"])
    if motor:
        hold = "duty" if "duty" in d else "speed"
        drive = Motor(drive.w2, jnp.asarray(d.get("duty", 0.0), dtype=float), drive.phase, hold)
    return p, drive


def period(drive):
    """One crank revolution [s]."""
    return 2 * jnp.pi / drive.w2


def solver(p: Params, drive=None, integrals: int = 0) -> Rodas4:
    """The step method for the model's state: Rodas4 with block elimination over
    the sprag units (:class:`~bcvt_jax._solve.linear.Arrowhead`) from two units on;
    for one unit the dense Jacobian and unrolled LU take no more passes and compile
    smaller programs for the fits' and designs' derivatives. (At two units the
    dense path took 82 s for the settled seed grid, warm, against 1.2 s: measured
    with ``benchmarks/bench_units.py``.) The motor's crank joins the output shaft
    in the border. ``integrals`` of the state appended to it (the work) are solved
    by substitution after it (:class:`~bcvt_jax._solve.linear.WithIntegrals`)."""
    linear = (Dense() if p.n_units == 1 else
              Arrowhead(p.n_units, 4 if isinstance(drive, Motor) else 2))
    return Rodas4(linear=WithIntegrals(linear, integrals) if integrals else linear)


def solve(p: Params, drive: Drive, y0, t1, ts, o: Options, forward_mode: bool = False,
          work: bool = False):
    """Integrate from t = 0 (state ``y0``) to ``t1`` [s], saving at ``ts`` (an array,
    or a tuple of arrays for several save sets); returns ``(ys, result)``.
    Differentiable in reverse mode (discrete adjoint), or in forward mode with
    ``forward_mode``. With ``work``, each saved state carries three more numbers:
    the work [J] done since t = 0 on the crank, on the load and dissipated
    (:func:`~bcvt_jax._model.dynamics.vector_field_with_work`), integrated along the
    solve on the state's own steps (left out of the step-size control: the steps are
    those of the solve without them)."""
    term, extra = (_WORK_TERM, WORK_INTEGRALS) if work else (_TERM, 0)
    cfg = Config(term, solver(p, drive, extra), o.rtol, o.atol, o.max_steps, o.reverse_steps,
                 controlled=y0.size if work else None)
    if work:
        y0 = jnp.concatenate([y0, jnp.zeros(extra, y0.dtype)])
    single = not isinstance(ts, tuple)
    run = integrate_forward if forward_mode else integrate
    ys, bad = run(cfg, (p, drive), y0, t1, (ts,) if single else ts, 1e-5 * period(drive))
    result = RESULTS.where(jax.lax.stop_gradient(bad), RESULTS.solver_failed, RESULTS.successful)
    return (ys[0] if single else ys), result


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
        base_torque: torque of the base's travel stops on each housing [N m].
        crank_speed: crank speed [rad/s].
        motor_torque: torque of the DC motor on the crank [N m] (0 with a
            prescribed drive).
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
    base_torque: jnp.ndarray
    crank_speed: jnp.ndarray
    motor_torque: jnp.ndarray


def _trace_at(p: Params, drive: Drive, t, y) -> Trace:
    ths, ws, tho, wo = split_state(p, y)
    th2, w2 = crank_state(p, drive, t, y)
    fb = fourbar(p, th2 + unit_phases(p.n_units))
    tq = torques(p, drive, t, y)
    f3 = tq.spring / (p.r4 * jnp.sin(fb.th3 - fb.th4))
    return Trace(
        t=t, th2=fb.th2, ths=ths, ws=ws, th4k=fb.th4, tho=tho, wo=wo,
        spring_torque=tq.spring, clutch_torque=tq.clutch, ground_torque=tq.ground,
        brake_torque=tq.brake, bearing_torque=tq.bearing, link_force=f3,
        input_torque=f3 * p.r2 * jnp.sin(fb.th3 - fb.th2), base_torque=tq.base,
        crank_speed=w2, motor_torque=tq.motor,
    )


def make_trace(p: Params, drive: Drive, ts, ys) -> Trace:
    """The :class:`Trace` of states ``ys`` at times ``ts``."""
    return jax.vmap(lambda t, y: _trace_at(p, drive, t, y))(ts, ys)


def run(p: Params, drive: Drive, y0, ts, o: Options, forward_mode: bool = False):
    """``(Trace, result)`` of a run from state ``y0`` at t = 0, sampled at ``ts``."""
    ts = jnp.asarray(ts, dtype=float)
    ys, result = solve(p, drive, y0, ts[-1], ts, o, forward_mode)
    return make_trace(p, drive, ts, ys), result


class Powers(eqx.Module):
    """Mean powers over a cycle [W]: into the crank (``input``), into the load
    (``output``), and dissipated in damping, clutch slip and bearing drag (``lost``)."""

    input: jax.Array
    output: jax.Array
    lost: jax.Array


def run_cycle(p: Params, drive: Drive, y0, ts, o: Options, forward_mode: bool = False):
    """``(Trace, Powers, result)`` of a run from state ``y0`` at t = 0 sampled at
    ``ts`` (a cycle: ``ts[0] = 0``), with the mean powers over ``[0, ts[-1]]``
    integrated along the solve, not from the samples (with several units the
    clutches' microsecond engagements fall between samples, so sampled means are
    not smooth in the parameters)."""
    ts = jnp.asarray(ts, dtype=float)
    ys, result = solve(p, drive, y0, ts[-1], ts, o, forward_mode, work=True)
    mean = ys[-1, -WORK_INTEGRALS:] / ts[-1]
    powers = Powers(input=mean[0], output=mean[1], lost=mean[2])
    return make_trace(p, drive, ts, ys[:, :-WORK_INTEGRALS]), powers, result
