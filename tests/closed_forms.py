"""Closed forms of the crank-rocker and of the one-unit pseudo-static model, in numpy,
written from docs/model.md sections 1 and 3 without the package's code: the tests
re-evaluate designs with them, independently of what the optimiser computed.

Every function takes anything with attributes ``r1 .. r4`` [m] (and the spring and
beam values where needed), e.g. a :class:`bcvt_jax.Params`.
"""

from __future__ import annotations

import math

import numpy as np


def _links(p):
    return tuple(float(getattr(p, n)) for n in ("r1", "r2", "r3", "r4"))


def rocker_range(p) -> tuple[float, float]:
    """Rocker angles [rad] at the two toggles: law of cosines on the triangle O2-O4-B,
    O2-B = r3 + r2 (extended) or r3 - r2 (folded); th4 = pi - angle at O4."""
    r1, r2, r3, r4 = _links(p)
    th4 = [math.pi - math.acos((r1**2 + r4**2 - reach**2) / (2 * r1 * r4))
           for reach in (r3 + r2, r3 - r2)]
    return min(th4), max(th4)


def spring_deflection(p, torque) -> np.ndarray:
    """Deflection [rad] under ``torque`` [N m]: T / k_spring, or the tabulated curve
    inverted (linear between its points, carried on linearly past the last)."""
    torque = np.asarray(torque, float)
    if getattr(p, "spring_deflection", None) is None:
        return torque / float(p.k_spring)
    d, t = np.asarray(p.spring_deflection, float), np.asarray(p.spring_torque, float)
    past = d[-1] + (torque - t[-1]) * (d[-1] - d[-2]) / (t[-1] - t[-2])
    return np.where(torque > t[-1], past, np.interp(torque, t, d))


def pseudostatic_ratio(p, brake_torque) -> np.ndarray:
    """One unit: max(0, swing - delta(T + bearing_tau0)) / (2 pi)."""
    lo, hi = rocker_range(p)
    delta = spring_deflection(p, np.asarray(brake_torque, float) + float(p.bearing_tau0))
    return np.maximum(0.0, (hi - lo) - delta) / (2 * math.pi)


def transmission_angle_range(p) -> tuple[float, float]:
    """Smallest and largest transmission angle [deg] over a whole crank turn.

    The angle at B of the triangle A-B-O4, cos(mu) = (r3² + r4² - d²) / (2 r3 r4),
    with d = |O4 A| running from r1 - r2 (th2 = 0) to r1 + r2 (th2 = pi)."""
    r1, r2, r3, r4 = _links(p)
    return tuple(math.degrees(math.acos((r3**2 + r4**2 - d**2) / (2 * r3 * r4)))
                 for d in (r1 - r2, r1 + r2))


def violated_constraints(p, max_brake_torque: float, c, slack: float = 0.0) -> list[str]:
    """What a design breaks of the limits ``c`` (a :class:`bcvt_jax.Constraints`),
    each evaluated from first principles, each allowed ``slack`` of its own limit
    (a fraction; 0: exact). ``max_brake_torque``: the largest target torque [N m].

    - crank-rocker: the crank is the shortest link by ``grashof_margin``, and
      Grashof s + l <= p + q with that margin;
    - the transmission angle over the whole turn inside its limits;
    - links and spring inside their bounds;
    - peak coupler force T / (r4 min|sin mu|) (|sin| is concave on [0, pi], so its
      minimum over the turn is at an end of the angle's range) and the beam's
      bending stress 6 T / (b h²), T = brake + bearing_tau0;
    - travel left after the spring deflects under T (:func:`spring_deflection`);
    - a tabulated spring's torque rising from point to point.
    """
    r1, r2, r3, r4 = _links(p)
    m = c.grashof_margin * (1 - slack)
    s, *others = sorted((r1, r2, r3, r4))
    t = max_brake_torque + float(p.bearing_tau0)
    mu_lo, mu_hi = transmission_angle_range(p)
    lo, hi = rocker_range(p)
    checks = {
        "crank the shortest link": s == r2 and min(r1, r3, r4) - r2 >= m,
        "Grashof s + l <= p + q": s + others[-1] <= others[0] + others[1] - m,
        "transmission angle minimum": mu_lo >= c.transmission_angle_min_deg * (1 - slack),
        "transmission angle maximum": mu_hi <= c.transmission_angle_max_deg * (1 + slack),
        "link bounds": all(c.link_min * (1 - slack) <= r <= c.link_max * (1 + slack)
                           for r in (r1, r2, r3, r4)),
        "spring bounds": c.k_spring_min * (1 - slack) <= float(p.k_spring)
        <= c.k_spring_max * (1 + slack),
        "peak link force": t / (r4 * min(math.sin(math.radians(a)) for a in (mu_lo, mu_hi)))
        <= c.link_force_max * (1 + slack),
        "beam bending stress": 6 * t / (float(p.beam_width) * float(p.beam_thickness) ** 2)
        <= c.beam_stress_max * (1 + slack),
        "engagement travel": (hi - lo) - float(spring_deflection(p, t))
        >= math.radians(c.engagement_margin_deg) * (1 - slack),
    }
    if getattr(p, "spring_deflection", None) is not None:
        checks["spring curve rising"] = bool(np.all(np.diff(np.asarray(p.spring_torque)) > 0))
    return [name for name, ok in checks.items() if not ok]
