"""Free parameters of a fit or design, mapped to an unbounded space.

Each free parameter has bounds ``lo < x < hi`` (both > 0) and is optimised as
``y`` with ``x = exp(log lo + (log hi - log lo) * sigmoid(y))``: positive,
inside its bounds, and scaled alike whatever its unit, so a least-squares
solver sees a well-conditioned problem.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._errors import ParameterError
from .._model.params import CURVE_NAMES, PARAMETER_NAMES, Params, suggest_name

#: Default bounds as factors of the starting value, unless given.
DEFAULT_SPAN = 10.0


class FreeSet(eqx.Module):
    """Names and bounds of the free parameters (static) of one problem."""

    names: tuple[str, ...] = eqx.field(static=True)
    lo: tuple[float, ...] = eqx.field(static=True)
    hi: tuple[float, ...] = eqx.field(static=True)

    def to_params(self, base: Params, y) -> Params:
        """``base`` with the free values taken from ``y`` (shape (n,))."""
        log_lo, log_hi = np.log(self.lo), np.log(self.hi)
        x = jnp.exp(log_lo + (log_hi - log_lo) * jax.nn.sigmoid(y))
        return eqx.tree_at(lambda p: [getattr(p, n) for n in self.names], base,
                           [x[i] for i in range(len(self.names))])

    def to_y(self, p: Params):
        """The unbounded coordinates of the free values of ``p``."""
        x = jnp.stack([jnp.asarray(getattr(p, n)) for n in self.names])
        log_lo, log_hi = np.log(self.lo), np.log(self.hi)
        u = (jnp.log(x) - log_lo) / (log_hi - log_lo)
        u = jnp.clip(u, 1e-9, 1 - 1e-9)
        return jnp.log(u) - jnp.log1p(-u)

    def values(self, p: Params) -> dict[str, float]:
        return {n: float(getattr(p, n)) for n in self.names}

    def describe(self, p: Params) -> str:
        return "  ".join(f"{n}={float(getattr(p, n)):.5g}" for n in self.names)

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
            row = f"{n:>16} {float(getattr(start, n)):12.5g} {float(getattr(found, n)):12.5g}"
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
    names = tuple(n.strip() for n in names if n.strip())
    if not names:
        raise ParameterError("no free parameters given")
    lo, hi = [], []
    for n in names:
        if n not in PARAMETER_NAMES:
            raise ParameterError(f"unknown free parameter {n!r}{suggest_name(n)}")
        if n in CURVE_NAMES or n == "n_units":
            raise ParameterError(f"parameter {n!r} cannot be freed (it is not a scalar value)")
        if names.count(n) > 1:
            raise ParameterError(f"free parameter {n!r} is listed twice")
        x0 = float(getattr(start, n))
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
