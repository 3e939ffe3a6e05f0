"""The rig's DC motor, which drives the crank directly (docs/model.md section 2,
"The DC motor drive").

The seed's motor data (stall torque 4.97 N m, no-load speed 2045 rpm and
no-load current 2.1 A at 12 V, with a listed armature resistance of 1.9 ohm)
do not make one ideal DC motor: with 1.9 ohm the stall current would be 6.3 A
and the no-load speed under 100 rpm. The model takes the stall torque and the
no-load speed as the full-voltage torque-speed line, the no-load current as the
motor's internal friction, and the PWM duty as scaling the voltage (the
armature current continuous, its average set by the average voltage)::

    V = duty motor_voltage,   i = (V - k w2) / R,   T_motor = k i - T_f tanh(w2 / w_reg)

with ``k`` [N m/A], ``R`` [ohm] and ``T_f = k motor_no_load_current`` [N m] the
one ideal motor that has that line: ``k V / R - T_f = motor_stall_torque`` and
``T_motor(motor_no_load_speed) = 0`` at full voltage give
``k^2 wnl i0 + Ts wnl k - Ts V = 0`` (seed values: k = 0.0548 N m/A,
R = 0.129 ohm, T_f = 0.115 N m). An optional current limit
(``motor_current_limit`` > 0) caps ``|i|`` smoothly.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .params import Params


def motor_constants(p: Params):
    """Torque constant ``k`` [N m/A], armature resistance ``R`` [ohm] and friction
    torque ``T_f`` [N m] of the ideal motor with the parameters' torque-speed line."""
    ts, wnl, i0, v = (p.motor_stall_torque, p.motor_no_load_speed, p.motor_no_load_current,
                      p.motor_voltage)
    a, b, c = wnl * i0, ts * wnl, -ts * v
    k = 2 * c / (-b - jnp.sqrt(b * b - 4 * a * c))  # the positive root, cancellation-free
    r = (v - k * wnl) / i0
    return k, r, k * i0


def motor_current(p: Params, duty, w2):
    """Armature current [A] at PWM duty ``duty`` [-] and crank speed ``w2`` [rad/s]
    (capped at ``motor_current_limit`` when it is positive)."""
    k, r, _ = motor_constants(p)
    i = (duty * p.motor_voltage - k * w2) / r
    lim = p.motor_current_limit
    w = 0.02 * jnp.where(lim > 0, lim, 1.0)
    capped = i - w * (jax.nn.softplus((i - lim) / w) - jax.nn.softplus((-lim - i) / w))
    return jnp.where(lim > 0, capped, i)


def motor_torque(p: Params, duty, w2):
    """Torque of the motor on the crank [N m] at duty ``duty`` and speed ``w2`` [rad/s]."""
    k, _, t_f = motor_constants(p)
    return k * motor_current(p, duty, w2) - t_f * jnp.tanh(w2 / p.w_reg)


def duty_for(p: Params, w2, torque):
    """The duty [-] at which the motor gives ``torque`` [N m] at speed ``w2`` [rad/s]
    (no current limit): the orbit search's first guess."""
    k, r, t_f = motor_constants(p)
    return (r * (torque + t_f) / k + k * w2) / p.motor_voltage


def speed_for(p: Params, duty, torque):
    """The speed [rad/s] at which the motor gives ``torque`` [N m] at ``duty``."""
    k, r, t_f = motor_constants(p)
    return (duty * p.motor_voltage - r * (torque + t_f) / k) / k
