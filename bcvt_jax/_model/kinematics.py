"""Rigid four-bar kinematics of the crank-rocker (docs/model.md section 1).

O2 at the origin, O4 at (r1, 0); angles in radians from +x, counter-clockwise.
Everything here is a pure function of :class:`~bcvt_jax.Params` and the crank
angle, differentiable in both, and broadcasts over arrays of crank angles.

``branch=+1`` is the seed's assembly (clevis B above the x-axis for the seed's
links); ``branch=-1`` is the other (crossed) one.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from .params import Params


class FourBar(eqx.Module):
    """Position and velocity coefficients of the linkage at crank angles ``th2``.

    Attributes:
        th2, th3, th4: crank, coupler and rocker angles [rad], same shape.
        k23, k24: d(th3)/d(th2) and d(th4)/d(th2) [-]; multiply by the crank
            speed for coupler and rocker speeds [rad/s].
        mu: transmission angle, the angle between coupler and rocker, in
            [0, pi] [rad].
    """

    th2: jnp.ndarray
    th3: jnp.ndarray
    th4: jnp.ndarray
    k23: jnp.ndarray
    k24: jnp.ndarray
    mu: jnp.ndarray


def rocker_motion(p: Params, th2, branch: int = 1):
    """Rocker angle th4 [rad] and velocity coefficient k24 = d(th4)/d(th2) [-] at
    crank angle ``th2`` [rad], closed form (the vector field's clevis motion;
    cheaper than :func:`fourbar`)."""
    c, s = jnp.cos(th2), jnp.sin(th2)
    dx = p.r2 * c - p.r1  # O4 -> A; dx < 0 for any crank-rocker (r2 < r1)
    dy = p.r2 * s
    s2 = dx**2 + dy**2
    d = jnp.sqrt(s2)
    phi = jnp.pi + jnp.arctan2(-dy, -dx)  # direction of O4 -> A, continuous in th2
    a = p.r4**2 - p.r3**2
    cos_alpha = (a + s2) / (2.0 * p.r4 * d)  # angle A-O4-B, law of cosines
    sin_alpha = jnp.sqrt(1.0 - cos_alpha**2)
    alpha = jnp.arctan2(sin_alpha, cos_alpha)
    # derivatives in th2: d(s2) = 2 r1 dy, d(phi) = (s2 + r1 dx) / s2
    dphi = (s2 + p.r1 * dx) / s2
    dcos_alpha = p.r1 * dy * (s2 - a) / (2.0 * p.r4 * d * s2)
    return phi - branch * alpha, dphi + branch * dcos_alpha / sin_alpha


def rocker_angle(p: Params, th2, branch: int = 1):
    """Rocker angle th4 [rad] at crank angle ``th2`` [rad] (closed form)."""
    return rocker_motion(p, th2, branch)[0]


def coupler_angle(p: Params, th2, th4):
    """Coupler angle th3 [rad], direction of A -> B."""
    return jnp.arctan2(
        p.r4 * jnp.sin(th4) - p.r2 * jnp.sin(th2),
        p.r1 + p.r4 * jnp.cos(th4) - p.r2 * jnp.cos(th2),
    )


def fourbar(p: Params, th2, branch: int = 1) -> FourBar:
    """Angles, velocity coefficients and transmission angle at crank angles ``th2``."""
    th2 = jnp.asarray(th2, dtype=float)
    th4 = rocker_angle(p, th2, branch)
    th3 = coupler_angle(p, th2, th4)
    k24 = p.r2 * jnp.sin(th2 - th3) / (p.r4 * jnp.sin(th4 - th3))
    k23 = p.r2 * jnp.sin(th4 - th2) / (p.r3 * jnp.sin(th3 - th4))
    d = th4 - th3
    mu = jnp.abs(jnp.arctan2(jnp.sin(d), jnp.cos(d)))
    return FourBar(th2=th2, th3=th3, th4=th4, k23=k23, k24=k24, mu=mu)


def loop_closure_residual(p: Params, th2, th3, th4):
    """The two loop-closure equations (docs/model.md), [m]; zero on the linkage."""
    f1 = p.r1 + p.r4 * jnp.cos(th4) - p.r2 * jnp.cos(th2) - p.r3 * jnp.cos(th3)
    f2 = p.r4 * jnp.sin(th4) - p.r2 * jnp.sin(th2) - p.r3 * jnp.sin(th3)
    return f1, f2


class Extremes(eqx.Module):
    """The rocker's stroke limits, from the law of cosines (seed eqs. 10-11).

    Attributes:
        th2_bottom, th4_min: crank and rocker angle at the bottom of the
            rocker stroke [rad] (forward stroke starts here).
        th2_top, th4_max: the same at the top [rad].
        swing: th4_max - th4_min [rad].
    """

    th2_bottom: jnp.ndarray
    th4_min: jnp.ndarray
    th2_top: jnp.ndarray
    th4_max: jnp.ndarray
    swing: jnp.ndarray


def rocker_extremes(p: Params, branch: int = 1) -> Extremes:
    """Rocker extremes where crank and coupler are extended or folded (toggles)."""

    def toggle(reach):  # O2-B distance r3 +- r2
        cos_g = (p.r1**2 + p.r4**2 - reach**2) / (2.0 * p.r1 * p.r4)
        th4 = jnp.pi - branch * jnp.arccos(cos_g)
        bx, by = p.r1 + p.r4 * jnp.cos(th4), p.r4 * jnp.sin(th4)
        return th4, jnp.arctan2(by, bx)

    th4_ext, th2_ext = toggle(p.r3 + p.r2)  # crank along the coupler: th2 = th3
    th4_fold, th2_fold = toggle(p.r3 - p.r2)  # crank against it: th2 = th3 + pi
    th2_fold = th2_fold + jnp.pi
    ext_is_bottom = th4_ext < th4_fold
    wrap = lambda a: jnp.mod(a, 2 * jnp.pi)  # noqa: E731
    return Extremes(
        th2_bottom=wrap(jnp.where(ext_is_bottom, th2_ext, th2_fold)),
        th4_min=jnp.minimum(th4_ext, th4_fold),
        th2_top=wrap(jnp.where(ext_is_bottom, th2_fold, th2_ext)),
        th4_max=jnp.maximum(th4_ext, th4_fold),
        swing=jnp.abs(th4_fold - th4_ext),
    )


def singular_crank_angles(p: Params, branch: int = 1):
    """Crank angles [rad] of the two toggle positions, where k24 = 0 and the
    ideal mechanical advantage is infinite: ``(th2_bottom, th2_top)``."""
    e = rocker_extremes(p, branch)
    return e.th2_bottom, e.th2_top


def mean_positive_k24(p: Params, n: int = 3600, branch: int = 1):
    """Mean of max(0, dth4/dth2) over one crank turn: the unloaded one-unit ratio."""
    th2 = jnp.linspace(0.0, 2 * jnp.pi, n, endpoint=False)
    return jnp.mean(jnp.maximum(fourbar(p, th2, branch).k24, 0.0))


def joint_positions(p: Params, th2, branch: int = 1):
    """Points O2, A, B, O4 as (x, y) pairs [m], for drawing the linkage."""
    th4 = rocker_angle(p, th2, branch)
    o2 = (jnp.zeros_like(th2), jnp.zeros_like(th2))
    a = (p.r2 * jnp.cos(th2), p.r2 * jnp.sin(th2))
    b = (p.r1 + p.r4 * jnp.cos(th4), p.r4 * jnp.sin(th4))
    o4 = (jnp.full_like(th2, p.r1), jnp.zeros_like(th2))
    return o2, a, b, o4


def grashof_class(p: Params) -> str:
    """Grashof classification of the link lengths (concrete values)."""
    r = {"r1": float(p.r1), "r2": float(p.r2), "r3": float(p.r3), "r4": float(p.r4)}
    vals = sorted(r.values())
    s, l_ = vals[0], vals[-1]
    pq = vals[1] + vals[2]
    if abs(s + l_ - pq) <= 1e-12 * l_:
        return "change-point"
    if s + l_ > pq:
        return "non-Grashof triple-rocker"
    shortest = min(r, key=r.get)
    return {
        "r2": "Grashof crank-rocker",
        "r1": "Grashof double-crank (drag link)",
        "r3": "Grashof double-rocker",
        "r4": "Grashof rocker-crank",
    }[shortest]


def is_crank_rocker(p: Params):
    """True (as a JAX bool) where the links make a Grashof crank-rocker with the
    crank r2 shortest; traceable counterpart of :func:`~bcvt_jax.check_linkage`."""
    r1, r2, r3, r4 = p.r1, p.r2, p.r3, p.r4
    shortest = (r2 < r1) & (r2 < r3) & (r2 < r4)
    grashof = (r2 + r1 < r3 + r4) & (r2 + r3 < r1 + r4) & (r2 + r4 < r1 + r3)
    return shortest & grashof
