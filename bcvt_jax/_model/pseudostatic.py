"""Pseudo-static model of the Beale CVT (docs/model.md section 3, seed chapter 4).

Inertia and damping are ignored. The output asks for the torque
``T = brake_torque + bearing_tau0`` (bearing drag at creeping speed). A unit's
spring must deflect ``delta(T)`` before its clutch drives the output, so one
unit advances the output by ``max(0, swing - delta)`` per crank turn.

With several units the fastest rocker drives and engaged units share the load;
:func:`pseudostatic_speed_ratio` then steps the ratchet quasi-statically over the crank
angle (the water-filling balance ``sum_i spring_torque(d_i) = T``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .kinematics import fourbar, rocker_angle, rocker_extremes
from .params import Params
from .spring import spring_deflection, spring_torque


def torque_demand(p: Params, brake_torque=None):
    """Torque [N m] the output asks for at creeping speed: brake + static bearing drag."""
    brake = p.brake_torque if brake_torque is None else brake_torque
    return brake + p.bearing_tau0


def pseudostatic_speed_ratio(p: Params, brake_torque=None, *, steps_per_rev: int = 720):
    """Pseudo-static speed ratio (output / crank rotation) at ``brake_torque`` [N m].

    One unit: the closed form ``max(0, swing - delta) / (2 pi)``. Several units
    (``p.n_units``, at crank offsets ``2 pi / n``): the quasi-static ratchet
    stepped over three crank turns at ``steps_per_rev``, the last one measured.
    Differentiable in every parameter; broadcasts over ``brake_torque``.
    """
    demand = torque_demand(p, brake_torque)
    if p.n_units == 1:
        swing = rocker_extremes(p).swing
        return jnp.maximum(0.0, swing - spring_deflection(p, demand)) / (2 * jnp.pi)
    return jnp.vectorize(lambda t: _ratchet_speed_ratio(p, t, steps_per_rev))(demand)


def _ratchet_speed_ratio(p: Params, demand, steps_per_rev: int):
    n = p.n_units
    phases = 2 * jnp.pi * jnp.arange(n) / n
    th2 = jnp.arange(3 * steps_per_rev + 1) * (2 * jnp.pi / steps_per_rev)
    rocker = rocker_angle(p, th2[:, None] + phases[None, :])  # (steps, units)

    def load(x, a):  # total spring torque with the output at x
        return jnp.sum(spring_torque(p, jnp.maximum(0.0, a - x)))

    def advance(tho, a):
        """Output angle where the engaged springs carry ``demand`` (>= tho)."""

        def bisect(_, lo_hi):
            lo, hi = lo_hi
            mid = 0.5 * (lo + hi)
            above = load(mid, a) > demand
            return jnp.where(above, mid, lo), jnp.where(above, hi, mid)

        lo, hi = jax.lax.fori_loop(0, 60, bisect, (tho, jnp.max(a)))
        x = jax.lax.stop_gradient(0.5 * (lo + hi))
        # One Newton step carries the implicit-function derivative dx/dparams.
        slope = jax.lax.stop_gradient(jax.grad(load)(x, a))
        x = x - (load(x, a) - demand) / jnp.where(slope < 0, slope, -1.0)
        return jnp.where(load(tho, a) > demand, x, tho)

    def step(carry, rocker_now):
        tho, lag = carry  # lag: housing angle minus output angle, per unit
        a = rocker_now - lag  # where each rocker would put the output, springs unloaded
        tho = advance(tho, a)
        lag = jnp.minimum(lag, rocker_now - tho)  # the clutch only lets a housing fall back
        return (tho, lag), tho

    _, tho = jax.lax.scan(step, (jnp.zeros(()), rocker[0]), rocker[1:])
    return (tho[-1] - tho[-1 - steps_per_rev]) / (2 * jnp.pi)


def engagement_crank_angle(p: Params, brake_torque=None):
    """Crank angle [rad] where one unit's clutch engages: the rigid rocker has
    risen ``delta(T)`` above the bottom of its stroke (seed ch. 4.3).

    Returns the top of the stroke where the spring never carries the demand.
    """
    e = rocker_extremes(p)
    target = e.th4_min + spring_deflection(p, torque_demand(p, brake_torque))
    top = jnp.where(e.th2_top > e.th2_bottom, e.th2_top, e.th2_top + 2 * jnp.pi)

    def solve(tgt):
        def bisect(_, lo_hi):
            lo, hi = lo_hi
            mid = 0.5 * (lo + hi)
            below = rocker_angle(p, mid) < tgt
            return jnp.where(below, mid, lo), jnp.where(below, hi, mid)

        lo, hi = jax.lax.fori_loop(0, 60, bisect, (e.th2_bottom, top))
        x = jax.lax.stop_gradient(0.5 * (lo + hi))
        slope = jax.lax.stop_gradient(fourbar(p, x).k24)
        x = x - (rocker_angle(p, x) - tgt) / jnp.where(slope > 0, slope, 1.0)
        return jnp.where(tgt >= e.th4_max, top, x)

    return jnp.mod(jnp.vectorize(solve)(target), 2 * jnp.pi)


def mechanical_advantage(p: Params, th2):
    """Output over input torque, T4 / T2, on the forward stroke (seed eqs. 6-9).

    Friction at the two coupler joints, ``joint_friction * joint_radius * |F3|``
    each, bounds the ideal ``1 / k24`` at the toggle positions to
    ``r4 |sin(mu)| / (2 mu_k r_brg)``. Zero on the return stroke (k24 <= 0),
    where the clutch overruns.
    """
    fb = fourbar(p, th2)
    friction = 2.0 * p.joint_friction * p.joint_radius / (p.r4 * jnp.abs(jnp.sin(fb.mu)))
    ma = 1.0 / (jnp.abs(fb.k24) + friction)
    return jnp.where(fb.k24 > 0, ma, 0.0)


def input_torque(p: Params, th2, output_torque):
    """Crank torque [N m] needed to hold ``output_torque`` on the rocker at ``th2``,
    including coupler-joint friction (zero on the return stroke)."""
    ma = mechanical_advantage(p, th2)
    return jnp.where(ma > 0, output_torque / jnp.where(ma > 0, ma, 1.0), 0.0)
