"""Free parameters of a fit or design, mapped to an unbounded space.

Each free parameter has bounds ``lo < x < hi`` (both > 0) and is optimised as
``y`` with ``x = exp(log lo + (log hi - log lo) * sigmoid(y))``: positive,
inside its bounds, and scaled alike whatever its unit, so a least-squares
solver sees a well-conditioned problem.

Besides the scalar parameters, the torques of a tabulated spring's points can be
free: ``spring_torque[i]`` is the torque [N m] of point ``i >= 1`` (point 0 is
the unloaded spring, (0, 0), and stays); ``spring_curve`` frees every point. The
points' deflections stay where the start's table puts them.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._errors import ParameterError
from .._model.params import CURVE_NAMES, PARAMETER_NAMES, Params, suggest_name

#: Default bounds as factors of the starting value, unless given.
DEFAULT_SPAN = 10.0

_KNOT = re.compile(r"spring_torque\[(\d+)\]$")


def param_value(p: Params, name: str):
    """The value of free parameter ``name`` in ``p`` (a scalar, or a spring point's torque)."""
    m = _KNOT.match(name)
    return p.spring_torque[int(m.group(1))] if m else getattr(p, name)


def expand_free(names: Sequence[str], start: Params) -> tuple[str, ...]:
    """``names`` with ``spring_curve`` replaced by the start's spring points of positive
    deflection (the side the pseudo-static model uses; the point at 0 stays (0, 0))."""
    out = []
    for n in (n.strip() for n in names if n.strip()):
        if n == "spring_curve":
            if start.spring_deflection is None:
                raise ParameterError("free parameter 'spring_curve' needs a tabulated spring "
                                     "in the start (spring_deflection, spring_torque)")
            d = np.asarray(start.spring_deflection)
            out += [f"spring_torque[{i}]" for i in np.flatnonzero(d > 0)]
        else:
            out.append(n)
    return tuple(out)


class FreeSet(eqx.Module):
    """Names and bounds of the free parameters (static) of one problem."""

    names: tuple[str, ...] = eqx.field(static=True)
    lo: tuple[float, ...] = eqx.field(static=True)
    hi: tuple[float, ...] = eqx.field(static=True)

    def to_params(self, base: Params, y) -> Params:
        """``base`` with the free values taken from ``y`` (shape (n,))."""
        log_lo, log_hi = np.log(self.lo), np.log(self.hi)
        x = jnp.exp(log_lo + (log_hi - log_lo) * jax.nn.sigmoid(y))
        knots = [(i, int(m.group(1))) for i, n in enumerate(self.names) if (m := _KNOT.match(n))]
        scalars = [(i, n) for i, n in enumerate(self.names) if not _KNOT.match(n)]
        p = base
        if scalars:
            p = eqx.tree_at(lambda q: [getattr(q, n) for _, n in scalars], p,
                            [x[i] for i, _ in scalars])
        if knots:
            torque = jnp.asarray(p.spring_torque).at[np.array([k for _, k in knots])].set(
                x[np.array([i for i, _ in knots])])
            p = eqx.tree_at(lambda q: q.spring_torque, p, torque)
        return p

    def to_y(self, p: Params):
        """The unbounded coordinates of the free values of ``p``."""
        x = jnp.stack([jnp.asarray(param_value(p, n)) for n in self.names])
        log_lo, log_hi = np.log(self.lo), np.log(self.hi)
        u = (jnp.log(x) - log_lo) / (log_hi - log_lo)
        u = jnp.clip(u, 1e-9, 1 - 1e-9)
        return jnp.log(u) - jnp.log1p(-u)

    def values(self, p: Params) -> dict[str, float]:
        return {n: float(param_value(p, n)) for n in self.names}

    def describe(self, p: Params) -> str:
        return "  ".join(f"{n}={float(param_value(p, n)):.5g}" for n in self.names)

    def starts(self, start: Params, n_starts: int, seed: int = 0, spread: float = 1.0):
        """Starting points in the transformed space, shape (n_starts, n): ``start``
        first, then normal perturbations of standard deviation ``spread``."""
        y = self.to_y(start)
        noise = spread * jax.random.normal(jax.random.PRNGKey(seed),
                                           (max(n_starts, 1) - 1, len(self.names)))
        return jnp.concatenate([y[None], y[None] + noise])

    def table(self, start: Params, found: Params, stderr: Mapping[str, float] | None = None,
              found_label: str = "found") -> str:
        """The free parameters' start and found values (and standard errors) as a
        text table, one row per parameter."""
        head = f"{'parameter':>16} {'start':>12} {found_label:>12}"
        rows = [head + (f" {'std error':>12}" if stderr is not None else "")]
        for n in self.names:
            row = (f"{n:>16} {float(param_value(start, n)):12.5g} "
                   f"{float(param_value(found, n)):12.5g}")
            rows.append(row + (f" {stderr[n]:12.3g}" if stderr is not None else ""))
        return "\n".join(rows)

    def dx_dy(self, y):
        """Derivative of each physical value by its coordinate (for standard errors)."""
        log_lo, log_hi = np.log(self.lo), np.log(self.hi)
        s = jax.nn.sigmoid(y)
        x = jnp.exp(log_lo + (log_hi - log_lo) * s)
        return x * (log_hi - log_lo) * s * (1 - s)


def free_set(
    names: Sequence[str],
    start: Params,
    bounds: Mapping[str, tuple[float, float]] | None = None,
) -> FreeSet:
    """Check ``names`` and build their :class:`FreeSet` with bounds.

    Bounds default to ``start / 10 .. start * 10``; the start must lie inside.
    Raises :class:`ParameterError` for unknown, non-fittable or duplicate names.
    """
    bounds = dict(bounds or {})
    names = expand_free(names, start)
    if not names:
        raise ParameterError("no free parameters given")
    lo, hi = [], []
    for n in names:
        if m := _KNOT.match(n):
            points = 0 if start.spring_torque is None else len(start.spring_torque)
            if not 1 <= int(m.group(1)) < points:
                raise ParameterError(
                    f"free parameter {n!r}: the start's spring table has "
                    f"{'no points' if not points else f'points 0..{points - 1}'}; "
                    "point 0 (unloaded) stays, points 1 and up can be freed")
        elif n not in PARAMETER_NAMES:
            raise ParameterError(f"unknown free parameter {n!r}{suggest_name(n)}")
        if n in CURVE_NAMES or n == "n_units":
            hint = ("; free the spring's points with spring_curve or spring_torque[i]"
                    if n in CURVE_NAMES else "")
            raise ParameterError(f"parameter {n!r} cannot be freed (it is not a scalar "
                                 f"value{hint})")
        if names.count(n) > 1:
            raise ParameterError(f"free parameter {n!r} is listed twice")
        x0 = float(param_value(start, n))
        if x0 <= 0 and n not in bounds:
            raise ParameterError(
                f"free parameter {n!r} starts at {x0:g}; give it a positive start value"
            )
        a, b = bounds.get(n, (x0 / DEFAULT_SPAN, x0 * DEFAULT_SPAN))
        if not 0 < a < b:
            raise ParameterError(f"bounds of {n!r} must satisfy 0 < low < high, got {a}, {b}")
        if not a < x0 < b:
            raise ParameterError(f"start value {n!r} = {x0:g} lies outside its bounds {a:g}..{b:g}")
        lo.append(float(a))
        hi.append(float(b))
    return FreeSet(names=names, lo=tuple(lo), hi=tuple(hi))
