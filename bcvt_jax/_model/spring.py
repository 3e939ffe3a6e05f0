"""The beam spring: torque-deflection law (linear or tabulated, and its backstop)
and bending stress.

A tabulated curve (``spring_deflection`` [rad], ``spring_torque`` [N m] in
:class:`~bcvt_jax.Params`) is interpolated linearly and extended beyond its
end points along its end segments; without one the spring is linear,
``k_spring``. A table that starts at 0 rad gives one side and is mirrored (odd
in deflection, as the linear spring); one that starts at a negative deflection
is the curve over both sides, as measured (a beam that is softer bent away from
its backstop). The backstop adds a smooth
one-sided contact on the driving side (docs/model.md section 1). Deflection is
the rigid rocker angle minus the housing angle, positive when the spring
drives the housing forward.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .gated import scaled
from .params import Params


def _interp_extrapolate(x, xp, fp):
    """Piecewise-linear interpolation, extended linearly past both end points."""
    hi = (fp[-1] - fp[-2]) / (xp[-1] - xp[-2])
    lo = (fp[1] - fp[0]) / (xp[1] - xp[0])
    return jnp.where(x > xp[-1], fp[-1] + hi * (x - xp[-1]),
                     jnp.where(x < xp[0], fp[0] + lo * (x - xp[0]), jnp.interp(x, xp, fp)))


def backstop_torque(p: Params, deflection):
    """Torque of the backstop's contact [N m] at ``deflection`` [rad]:
    ``backstop_stiffness * w * softplus((deflection - backstop_gap) / w)`` with
    ``w = backstop_width``, which is ``backstop_stiffness`` times the overlap
    well past the gap and smooth across it (zero where there is no backstop, and
    then not evaluated: :func:`~bcvt_jax._model.gated.scaled`)."""
    return scaled(_backstop_overlap, p.backstop_stiffness,
                  (deflection, p.backstop_gap, p.backstop_width))


def _backstop_overlap(args):
    """``w softplus((deflection - gap) / w)`` [rad] of ``(deflection, gap, w)``."""
    deflection, gap, w = args
    return w * jax.nn.softplus((deflection - gap) / w)


def _beam_torque(p: Params, deflection):
    if p.spring_deflection is None:
        return p.k_spring * deflection
    d, t = p.spring_deflection, p.spring_torque
    mirrored = jnp.sign(deflection) * _interp_extrapolate(jnp.abs(deflection), d, t)
    return jnp.where(d[0] < 0, _interp_extrapolate(deflection, d, t), mirrored)


def spring_torque(p: Params, deflection, rate=0.0):
    """Torque of the beam spring on the housing [N m] at ``deflection`` [rad]
    and deflection ``rate`` [rad/s]: linear ``k_spring`` or the tabulated curve
    (mirrored, or over both sides), the backstop's contact, and viscous damping
    ``c_spring * rate``."""
    return _beam_torque(p, deflection) + backstop_torque(p, deflection) + p.c_spring * rate


#: Newton iterations of :func:`spring_deflection` with a backstop.
_INVERSE_STEPS = 30


def spring_deflection(p: Params, torque):
    """Deflection [rad] at which the spring carries ``torque`` [N m] >= 0.

    Without the backstop, the beam's law inverted; with it, Newton's method from
    there: the torque is convex and rising past the gap, so the iterates approach
    the root from above and do not overshoot."""
    if p.spring_deflection is None:
        d = torque / p.k_spring
    else:
        d = _interp_extrapolate(torque, p.spring_torque, p.spring_deflection)

    def newton(_, d):
        f, slope = jax.jvp(lambda x: spring_torque(p, x), (d,), (jnp.ones_like(d),))
        return d - (f - torque) / slope

    # without a backstop the beam's inverse as it is (its derivatives exact, not
    # those of 30 iterations that change nothing but the last bit)
    return jnp.where(p.backstop_stiffness > 0,
                     jax.lax.fori_loop(0, _INVERSE_STEPS, newton, d), d)


def beam_stress(p: Params, torque):
    """Peak bending stress [Pa] at the root of the beam spring carrying ``torque``.

    Cantilever of rectangular section: sigma = M c / I = 6 M / (b h^2), with the
    root moment M taken as the spring torque about O4.
    """
    return 6.0 * jnp.abs(torque) / (p.beam_width * p.beam_thickness**2)

