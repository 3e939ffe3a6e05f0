"""The beam spring: torque-deflection law (linear or tabulated) and bending stress.

A tabulated curve (``spring_deflection`` [rad], ``spring_torque`` [N m] in
:class:`~bcvt_jax.Params`) is interpolated linearly and extended beyond its
last point along its last segment; without one the spring is linear,
``k_spring``. Deflection is the rigid rocker angle minus the housing angle.
"""

from __future__ import annotations

import jax.numpy as jnp

from .params import Params


def _interp_extrapolate(x, xp, fp):
    """Piecewise-linear interpolation, extended linearly past the last point."""
    slope = (fp[-1] - fp[-2]) / (xp[-1] - xp[-2])
    return jnp.where(x > xp[-1], fp[-1] + slope * (x - xp[-1]), jnp.interp(x, xp, fp))


def spring_torque(p: Params, deflection, rate=0.0):
    """Torque of the beam spring on the housing [N m] at ``deflection`` [rad]
    (odd in deflection) and deflection ``rate`` [rad/s]: linear ``k_spring`` or
    the tabulated curve, plus viscous damping ``c_spring * rate``."""
    if p.spring_deflection is None:
        elastic = p.k_spring * deflection
    else:
        mag = _interp_extrapolate(jnp.abs(deflection), p.spring_deflection, p.spring_torque)
        elastic = jnp.sign(deflection) * mag
    return elastic + p.c_spring * rate


def spring_deflection(p: Params, torque):
    """Deflection [rad] at which the spring carries ``torque`` [N m] >= 0."""
    if p.spring_deflection is None:
        return torque / p.k_spring
    return _interp_extrapolate(torque, p.spring_torque, p.spring_deflection)


def beam_stress(p: Params, torque):
    """Peak bending stress [Pa] at the root of the beam spring carrying ``torque``.

    Cantilever of rectangular section: sigma = M c / I = 6 M / (b h^2), with the
    root moment M taken as the spring torque about O4.
    """
    return 6.0 * jnp.abs(torque) / (p.beam_width * p.beam_thickness**2)

