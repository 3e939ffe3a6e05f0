"""Least squares for fits and designs: optimistix Levenberg-Marquardt, several
starting points in one vmapped batch, with a live progress line.

Both identification (residuals: simulated minus measured traces) and design
(residuals: achieved minus target speed ratios, plus constraint penalties) are
nonlinear least-squares problems in a transformed, unbounded space ``y``.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx


class LsqResult(eqx.Module):
    """Outcome of :func:`least_squares` (best start first in ``y_all``/``loss_all``).

    Attributes:
        y: the best solution in the transformed space, shape (n,).
        loss: half the sum of squared residuals at ``y``.
        steps: solver steps taken by the best start.
        converged: whether the best start met the tolerances within ``max_steps``.
        y_all, loss_all, steps_all, converged_all: the same for every start.
    """

    y: jnp.ndarray
    loss: jnp.ndarray
    steps: jnp.ndarray
    converged: jnp.ndarray
    y_all: jnp.ndarray
    loss_all: jnp.ndarray
    steps_all: jnp.ndarray
    converged_all: jnp.ndarray


class _Progress:
    """One status line, rewritten as the solver steps (all starts together)."""

    def __init__(self, n_starts: int, describe: Callable[[np.ndarray], str] | None,
                 stream=sys.stderr, label: str = "fit"):
        self.best = np.full(n_starts, np.inf)
        self.best_y: list[np.ndarray | None] = [None] * n_starts
        self.step = 0
        self.describe = describe
        self.stream = stream
        self.label = label
        self.t0 = time.perf_counter()
        self.last = 0.0

    def __call__(self, step, loss, y, start):
        start, loss = int(start), float(loss)
        self.step = max(self.step, int(step))
        if np.isfinite(loss) and loss < self.best[start]:
            self.best[start] = loss
            self.best_y[start] = np.asarray(y)
        now = time.perf_counter()
        if now - self.last > (0.25 if self.tty else 5.0):
            self.last = now
            self.show()

    @property
    def tty(self) -> bool:
        return hasattr(self.stream, "isatty") and self.stream.isatty()

    def show(self, end: str = "") -> None:
        i = int(np.argmin(self.best))
        if not np.isfinite(self.best[i]):
            return
        text = self.describe(self.best_y[i]) if self.describe else ""
        line = (f"{self.label}: step {self.step:3d}  best loss {self.best[i]:.4e}  "
                f"[{time.perf_counter() - self.t0:6.1f} s]  {text}")
        self.stream.write(f"\r{line[:200]}{end}" if self.tty else f"{line}\n")
        self.stream.flush()


_ACTIVE: list[_Progress] = []  # the progress line of the solve under way


def _report(step, loss, y, start):
    if _ACTIVE:
        _ACTIVE[-1](step, loss, y, start)


@eqx.filter_jit
def _solve_batch(residuals, y0, args, max_steps, rtol, atol, progress):
    def solve_one(y_start, start):
        def verbose(**kw):
            if progress:
                jax.debug.callback(_report, kw["num_steps"][1], kw["loss_this_step"][1],
                                   kw["y"][1], start)

        solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol, verbose=verbose)
        sol = optx.least_squares(residuals, solver, y_start, args=args,
                                 max_steps=max_steps, throw=False)
        loss = 0.5 * jnp.sum(residuals(sol.value, args) ** 2)
        return sol.value, loss, sol.stats["num_steps"], sol.result == optx.RESULTS.successful

    return jax.vmap(solve_one)(y0, jnp.arange(y0.shape[0]))


def least_squares(
    residuals: Callable,
    y0,
    args=None,
    *,
    max_steps: int = 100,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    progress: bool = True,
    describe: Callable[[np.ndarray], str] | None = None,
    label: str = "fit",
) -> LsqResult:
    """Minimise ``0.5 * sum(residuals(y, args)**2)`` from each row of ``y0`` (starts, n).

    ``residuals`` should be a module-level function and ``args`` a pytree, so
    that repeated solves of the same shapes reuse one compilation.
    ``describe(y)`` turns a transformed vector into the text shown on the
    progress line (e.g. the physical parameter values).
    """
    y0 = jnp.atleast_2d(jnp.asarray(y0, dtype=float))
    if progress:
        _ACTIVE.append(_Progress(y0.shape[0], describe, label=label))
    try:
        y, loss, steps, ok = _solve_batch(residuals, y0, args, max_steps, rtol, atol, progress)
    finally:
        if progress:
            _ACTIVE.pop().show(end="\n")
    loss = jnp.where(jnp.isfinite(loss), loss, jnp.inf)
    order = jnp.argsort(loss)
    best = order[0]
    return LsqResult(y=y[best], loss=loss[best], steps=steps[best], converged=ok[best],
                     y_all=y[order], loss_all=loss[order], steps_all=steps[order],
                     converged_all=ok[order])
