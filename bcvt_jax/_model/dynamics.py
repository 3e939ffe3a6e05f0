"""Dynamic model of the Beale CVT (docs/model.md section 2): force laws and vector field.

``n`` sprag units share one output shaft. Unit ``i`` is driven by its own crank
throw at crank angle ``th2 + 2 pi i / n``; its clevis follows the rigid
linkage, ``th4k = rocker_angle(p, th2_i)``, ``w4k = k24 * dth2/dt``, and its
housing (angle ``ths``, speed ``ws``) hangs on the beam spring. The housing
drives the output (angle ``tho``, speed ``wo``) through a smoothed one-way
clutch; a grounded one-way clutch stops the output turning backwards; a disc
brake and the bearings load it.

State vector (float64, length ``2 n + 2``): ``[ths_0..ths_{n-1}, ws_0..ws_{n-1},
tho, wo]`` [rad, rad/s]. Time in s, torques in N m. With the DC motor
(:class:`Motor`) the crank's angle and speed follow the state, ``[..., tho, wo,
th2, w2]`` (length ``2 n + 4``): ``J_c dw2/dt = T_motor - sum_i k24_i T_spring_i``,
``J_c = motor_rotor_inertia + crank_inertia``, the massless links passing each
spring's torque to the crank through the linkage's velocity ratio ``k24``.

Smoothed clutch (Leamy and Wasfy 2002): ``T = kappa * ramp(slip)``, with
``ramp(x) = eps log(1 + exp(x / eps))``, a soft ``max(0, x)`` of corner width
``eps`` [rad/s]. Choice of defaults (``params.py``), measured against the
event-driven ideal-clutch reference (tests/test_simulate.py):

- ``kappa_sprag = kappa_ground = 3e3 N m s/rad``: the slip while engaged,
  ``T / kappa``, is at most 2.3 mrad/s at the rig's 7 N m, so the speed ratio
  is within ~0.2 % of the ideal clutch on the seed grid (1e3: 0.4 %, 1e4:
  0.04 %; the gap shrinks as kappa grows). The stiffness ``kappa / J_eff ~
  3e6 /s`` costs an L-stable Rosenbrock solver (:mod:`bcvt_jax._solve.rodas`) little.
- ``sprag_eps = 1e-4 rad/s`` and ``w_reg = 1e-3 rad/s`` (brake and bearing
  ``tanh``): an overrunning clutch drags ``kappa eps exp(-|slip| / eps)``, nil
  beyond a few mrad/s; a braked output creeps ~1e-5 rad per throw. Sharper
  corners (eps 1e-6, w_reg 1e-4, kappa 1e4) agree with the ideal clutch no
  better than this but make the solver's derivatives disagree with finite
  differences by ~0.3 %, because the linearisation changes within the
  solver's own tolerance; these widths keep gradients right to ~1e-5.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .gated import scaled
from .kinematics import rocker_extremes, rocker_motion
from .motor import motor_torque
from .params import Params
from .spring import spring_torque


class Drive(eqx.Module):
    """How the crank is driven: ``dth2/dt = w2 (1 + ripple cos(order w2 t))``.

    Attributes:
        w2: mean crank speed [rad/s].
        ripple: relative amplitude of the crank-speed ripple [-] (0: constant
            speed, the seed's assumption; the rig held +-3 %).
        order: ripple cycles per crank revolution [-] (a whole number keeps
            the motion periodic in one crank revolution).
        phase: crank angle of unit 0 at t = 0 [rad].
    """

    w2: jnp.ndarray
    ripple: jnp.ndarray
    order: jnp.ndarray
    phase: jnp.ndarray

    def crank(self, t):
        """Crank angle [rad] and speed [rad/s] of unit 0 at time ``t`` [s]."""
        arg = self.order * self.w2 * t
        th2 = self.phase + self.w2 * t + self.ripple / self.order * jnp.sin(arg)
        return th2, self.w2 * (1.0 + self.ripple * jnp.cos(arg))


class Motor(eqx.Module):
    """The crank driven by the DC motor (:mod:`~bcvt_jax._model.motor`) at a
    constant PWM duty; the crank's angle and speed are states.

    Attributes:
        w2: mean crank speed [rad/s]; one crank revolution of the orbit takes
            ``2 pi / w2``.
        duty: PWM duty [-].
        phase: crank angle of unit 0 at t = 0 [rad].
        hold: which of the two the operating point holds (static): ``"speed"``
            (the orbit search finds the duty that turns the crank at ``w2`` on
            average) or ``"duty"`` (it finds the mean speed at ``duty``).
    """

    w2: jnp.ndarray
    duty: jnp.ndarray
    phase: jnp.ndarray
    hold: str = eqx.field(static=True, default="speed")


def make_drive(rpm, ripple=0.0, order=1.0, phase=0.0) -> Drive:
    """A :class:`Drive` at ``rpm`` [rev/min] (phase [rad])."""
    f = lambda x: jnp.asarray(x, dtype=float)  # noqa: E731
    return Drive(f(rpm) * (2 * jnp.pi / 60.0), f(ripple), f(order), f(phase))


def unit_phases(n_units: int):
    """Crank phase offsets of the sprag units [rad], ``2 pi i / n``."""
    return 2 * jnp.pi * jnp.arange(n_units) / n_units


def ramp(x, eps):
    """Soft ``max(0, x)``: ``eps log(1 + exp(x / eps))`` [same unit as x], in the
    overflow-free form ``max(x, 0) + eps log1p(exp(-|x| / eps))``."""
    return jnp.maximum(x, 0.0) + eps * jnp.log1p(jnp.exp(-jnp.abs(x) / eps))


def crank_state(p: Params, drive, t, y):
    """Crank angle of unit 0 [rad] and crank speed [rad/s] at time ``t``, state ``y``:
    from the drive's law, or from the state with a :class:`Motor`."""
    if isinstance(drive, Motor):
        n = p.n_units
        return y[..., 2 * n + 2], y[..., 2 * n + 3]
    return drive.crank(t)


def linkage(p: Params, drive, t, y):
    """Rigid clevis angle ``th4k`` [rad], speed ``w4k`` [rad/s] and velocity ratio
    ``k24 = dth4k/dth2`` [-] of every unit, shape (n,), from the closed-form
    :func:`rocker_motion`."""
    th2, dth2 = crank_state(p, drive, t, y)
    th4, k24 = rocker_motion(p, th2 + unit_phases(p.n_units))
    return th4, k24 * dth2, k24


def clevis(p: Params, drive, t, y=None):
    """Rigid clevis angle ``th4k`` [rad] and speed ``w4k`` [rad/s] of every unit
    (:func:`linkage`; ``y`` is needed with a :class:`Motor`)."""
    return linkage(p, drive, t, y)[:2]


def crank_inertia(p: Params):
    """Inertia on the crank with the motor drive [kg m^2]: rotor and crankshaft."""
    return p.motor_rotor_inertia + p.crank_inertia


def bearing_drag(p: Params, wo):
    """Output-bearing drag [N m], the seed's table: ``bearing_tau0`` at rest,
    linear to ``bearing_tau_sat`` at ``bearing_w_sat``, flat above; signed
    with a ``tanh(wo / w_reg)`` regularisation."""
    frac = jnp.minimum(jnp.abs(wo) / p.bearing_w_sat, 1.0)
    tau = p.bearing_tau0 + (p.bearing_tau_sat - p.bearing_tau0) * frac
    return tau * jnp.tanh(wo / p.w_reg)


def output_load(p: Params, wo):
    """Load torque on the output [N m]: the Coulomb brake ``brake_torque *
    tanh(wo / w_reg)``, a viscous load ``load_viscous * wo`` and a fan or pump
    ``load_fan * wo |wo|`` (all resisting; zero but the brake's at rest)."""
    return (p.brake_torque * jnp.tanh(wo / p.w_reg) + p.load_viscous * wo
            + p.load_fan * wo * jnp.abs(wo))


def base_stops(p: Params):
    """Housing angles [rad] of the base's lower and upper travel stops:
    ``base_clearance`` beyond the rigid rocker's extremes."""
    ex = rocker_extremes(p)
    return ex.th4_min - p.base_clearance, ex.th4_max + p.base_clearance


def base_gap(p: Params, ths):
    """Distance [rad] of housing angle ``ths`` to the nearer of the base's travel
    stops (negative: pressed past it)."""
    lo, hi = base_stops(p)
    return jnp.minimum(ths - lo, hi - ths)


def base_torque(p: Params, ths):
    """Torque of the base's travel stops on each housing [N m] at housing angle
    ``ths`` [rad]: ``K w softplus((lo - ths) / w) - K w softplus((ths - hi) / w)``
    (``K = base_stiffness``, ``w = base_width``, stops :func:`base_stops`), ``K``
    times the overlap well past a stop, smooth across it, zero with no base (and then
    not evaluated: :func:`~bcvt_jax._model.gated.scaled`)."""
    return scaled(_base_overlap, p.base_stiffness, (ths, p))


def _base_overlap(args):
    """``w softplus((lo - ths) / w) - w softplus((ths - hi) / w)`` [rad] of ``(ths, p)``."""
    ths, p = args
    lo, hi = base_stops(p)
    w = p.base_width
    return w * (jax.nn.softplus((lo - ths) / w) - jax.nn.softplus((ths - hi) / w))


class Torques(eqx.Module):
    """Torques at one instant [N m]; per-unit fields have shape (n,).

    Attributes:
        spring: spring torque on each housing (= torque the clevis delivers).
        clutch: sprag clutch torque from each housing to the output.
        ground: grounded one-way clutch torque on the output.
        brake: the load on the output (:func:`output_load`: the brake, a viscous
            and a fan load; resisting).
        bearing: bearing drag on the output (resisting).
        base: torque of the base's travel stops on each housing.
        crank: torque the springs need at the crank, ``sum_i k24_i spring_i``.
        motor: torque of the DC motor on the crank (0 with a prescribed drive).
    """

    spring: jnp.ndarray
    clutch: jnp.ndarray
    ground: jnp.ndarray
    brake: jnp.ndarray
    bearing: jnp.ndarray
    base: jnp.ndarray
    crank: jnp.ndarray
    motor: jnp.ndarray


def split_state(p: Params, y):
    """``(ths, ws, tho, wo)`` from a state vector (leading axis last)."""
    n = p.n_units
    return y[..., :n], y[..., n : 2 * n], y[..., 2 * n], y[..., 2 * n + 1]


def torques(p: Params, drive, t, y) -> Torques:
    """All torques of the model at time ``t`` and state ``y``."""
    return _torques_and_clevis_speed(p, drive, t, y)[0]


def _torques_and_clevis_speed(p: Params, drive, t, y):
    """``(torques, w4k)``: :func:`torques` and the clevis speeds [rad/s] it used."""
    ths, ws, _, wo = split_state(p, y)
    th4k, w4k, k24 = linkage(p, drive, t, y)
    spring = spring_torque(p, th4k - ths, w4k - ws)
    if isinstance(drive, Motor):
        motor = motor_torque(p, drive.duty, crank_state(p, drive, t, y)[1])
    else:
        motor = jnp.zeros_like(wo)
    return Torques(
        spring=spring,
        clutch=p.kappa_sprag * ramp(ws - wo, p.sprag_eps),
        ground=p.kappa_ground * ramp(-wo, p.sprag_eps),
        brake=output_load(p, wo),
        bearing=bearing_drag(p, wo),
        base=base_torque(p, ths),
        crank=jnp.sum(k24 * spring, axis=-1),
        motor=motor,
    ), w4k


def _rates(p: Params, drive, t, y, tq: Torques):
    """dy/dt from the state and its torques."""
    _, ws, _, wo = split_state(p, y)
    dws = (tq.spring - tq.clutch + tq.base) / p.J_sprag
    dwo = (jnp.sum(tq.clutch) - tq.brake - tq.bearing + tq.ground) / (p.J_out + p.J_load)
    out = [ws, dws, wo[None], dwo[None]]
    if isinstance(drive, Motor):
        w2 = crank_state(p, drive, t, y)[1]
        out += [w2[None], ((tq.motor - tq.crank) / crank_inertia(p))[None]]
    return jnp.concatenate(out)


def vector_field(t, y, args):
    """dy/dt of the state vector; ``args = (params, drive)`` (diffrax signature)."""
    p, drive = args
    return _rates(p, drive, t, y, torques(p, drive, t, y))


#: Integrals :func:`vector_field_with_work` appends to the state.
WORK_INTEGRALS = 3


def vector_field_with_work(t, z, args):
    """:func:`vector_field` of a state extended by three integrals, the last entries
    of ``z``: the work [J] done on the crank (``crank * w2``, all throws), on the
    load (``brake * wo``) and dissipated (spring damping ``c_spring (w4k - ws)^2``,
    clutch slip ``clutch (ws - wo)``, bearing drag ``bearing * wo`` and the grounded
    clutch ``-ground * wo``); their rates are those powers [W]. Over a periodic orbit
    the crank's work is the load's plus the dissipated (what the springs, the base and
    the inertias store returns)."""
    p, drive = args
    y = z[:-WORK_INTEGRALS]
    _, ws, _, wo = split_state(p, y)
    tq, w4k = _torques_and_clevis_speed(p, drive, t, y)
    w2 = crank_state(p, drive, t, y)[1]
    lost = (p.c_spring * jnp.sum((w4k - ws) ** 2) + jnp.sum(tq.clutch * (ws - wo))
            + (tq.bearing - tq.ground) * wo)
    return jnp.concatenate([_rates(p, drive, t, y, tq), jnp.stack([tq.crank * w2, tq.brake * wo,
                                                                   lost])])


def rest_state(p: Params, drive):
    """The default initial state: housings at rest on unloaded springs, output at
    rest (with a :class:`Motor`, the crank at rest at ``phase``)."""
    return to_state(p, drive, jnp.zeros(2 * p.n_units + 1 + isinstance(drive, Motor)), 0.0)


def to_state(p: Params, drive, x, t):
    """Full state at time ``t`` [s] from the reduced state ``x = (th4k - ths, ws, wo)``
    (spring deflections [rad], housing speeds [rad/s], output speed [rad/s]; with
    a :class:`Motor` also the crank speed [rad/s], at crank angle ``phase``: ``t``
    a whole number of revolutions); the output angle is 0."""
    n = p.n_units
    if isinstance(drive, Motor):
        crank = jnp.stack([drive.phase, x[2 * n + 1]])
        y = jnp.concatenate([jnp.zeros(2 * n + 2), crank])
        th4k = clevis(p, drive, t, y)[0]
        return jnp.concatenate([th4k - x[:n], x[n : 2 * n], jnp.zeros(1), x[2 * n : 2 * n + 1],
                                crank])
    th4k, _ = clevis(p, drive, t)
    return jnp.concatenate([th4k - x[:n], x[n : 2 * n], jnp.zeros(1), x[2 * n :]])


def to_reduced(p: Params, drive, y, t):
    """The reduced state ``(th4k - ths, ws, wo)`` (and the crank speed with a
    :class:`Motor`) of the full state ``y`` at time ``t``."""
    ths, ws, _, wo = split_state(p, y)
    th4k, _ = clevis(p, drive, t, y)
    out = [th4k - ths, ws, wo[None]]
    if isinstance(drive, Motor):
        out.append(crank_state(p, drive, t, y)[1][None])
    return jnp.concatenate(out)


def housing_resonances(p: Params, rpm_range) -> list[tuple[int, float]]:
    """Crank speeds [rev/min] within ``rpm_range`` where the ``n``-th harmonic of the
    crank frequency meets the free housing's natural frequency sqrt(k_spring /
    J_sprag) (clutch released, linear spring): ``[(n, rpm), ...]`` for n = 1..6.
    The clevis drives the housing through the spring with every harmonic of the
    crank's turn, so near these speeds its swing, and the unloaded speed ratio, peak
    (docs/model.md)."""
    w_n = float(np.sqrt(float(p.k_spring) / float(p.J_sprag)))
    lo, hi = float(np.min(rpm_range)), float(np.max(rpm_range))
    found = [(n, 60.0 * w_n / (2 * np.pi * n)) for n in range(1, 7)]
    return [(n, r) for n, r in found if lo <= r <= hi]
