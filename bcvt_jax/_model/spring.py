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


def spring_torque(p: Params, deflection):
    """Spring torque [N m] at ``deflection`` [rad] >= 0 (odd-symmetric below 0)."""
    if p.spring_deflection is None:
        return p.k_spring * deflection
    mag = _interp_extrapolate(jnp.abs(deflection), p.spring_deflection, p.spring_torque)
    return jnp.sign(deflection) * mag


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

