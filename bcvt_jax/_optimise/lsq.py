"""Least squares for fits and designs: Levenberg-Marquardt over several starting
points in one vmapped batch, with a live progress line.

Both identification (residuals: simulated minus measured traces) and design
(residuals: achieved minus target speed ratios, plus constraint penalties) are
nonlinear least-squares problems in a transformed, unbounded space ``y`` with
few unknowns and residuals that cost a solve of the dynamic model each.

Why not ``optimistix.LevenbergMarquardt``: with the dynamic model, compiling
dominates a fit (about 90 s on 2 cores against about 1 s per iteration), and
the optimiser's internal linearisation and the Jacobian the standard errors
need at the optimum are two programs. Here one compiled program gives the
residuals, their forward-mode Jacobian and any auxiliary output at a batch of
points; the few-by-few damped normal equations are solved on the host, where
the progress line is also drawn. The method is Marquardt's with the
gain-ratio damping update of Nielsen (1999).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable

import equinox as eqx
import jax
import numpy as np

from .._errors import RESULTS
from .._programs import Program


class LsqResult(eqx.Module):
    """Outcome of :func:`least_squares` (best start first in ``y_all``/``loss_all``).

    Attributes:
        y: the best solution in the transformed space, shape (n,).
        loss: half the sum of squared residuals at ``y``.
        steps: iterations taken by the best start.
        result: :class:`~bcvt_jax.RESULTS` of the best start: ``successful``
            (the Gauss-Newton step promises less than ``rtol``), ``stalled`` (no
            damped step lowers the loss) or ``max_steps``.
        converged: ``result`` is successful.
        residuals, jacobian: at ``y``, shapes (m,) and (m, n).
        aux: auxiliary output of the residual function at ``y`` (or None).
        y_all, loss_all, steps_all, converged_all: the same for every start.
        iterations: batch iterations run (every start evaluated in each).
    """

    y: np.ndarray
    loss: float
    steps: int
    result: RESULTS
    converged: bool
    residuals: np.ndarray
    jacobian: np.ndarray
    aux: object
    y_all: np.ndarray
    loss_all: np.ndarray
    steps_all: np.ndarray
    converged_all: np.ndarray
    iterations: int = 0


class _Progress:
    """One status line, rewritten as the solver steps (all starts together)."""

    def __init__(self, describe: Callable[[np.ndarray], str] | None, stream=sys.stderr,
                 label: str = "fit"):
        self.describe = describe
        self.stream = stream
        self.label = label
        self.t0 = time.perf_counter()
        self.last = -np.inf

    @property
    def tty(self) -> bool:
        return hasattr(self.stream, "isatty") and self.stream.isatty()

    def __call__(self, step: int, loss: float, y: np.ndarray, end: str = "") -> None:
        now = time.perf_counter()
        if not end and now - self.last < (0.25 if self.tty else 5.0):
            return
        self.last = now
        text = self.describe(y) if self.describe else ""
        line = (f"{self.label}: step {step:3d}  best loss {loss:.4e}  "
                f"[{now - self.t0:6.1f} s]  {text}")
        self.stream.write(f"\r{line[:200]}{end}" if self.tty else f"{line}\n")
        self.stream.flush()


_PROGRAMS: dict = {}


def _linearise(residuals, has_aux: bool) -> Program:
    """The program giving residuals, Jacobians and aux at every row of ``ys``
    (one per residual function, kept across processes by :mod:`bcvt_jax._programs`)."""
    key = (residuals, has_aux)
    if key not in _PROGRAMS:
        def program(ys, args):
            def one(y):
                def f(v):
                    out = residuals(v, args)
                    r = out[0] if has_aux else out
                    return r, (r, out[1] if has_aux else None)

                jac, (r, aux) = jax.jacfwd(f, has_aux=True)(y)
                return r, jac, aux

            return jax.vmap(one)(ys)

        name = f"{residuals.__module__.rsplit('.', 1)[-1]}-{residuals.__name__.strip('_')}"
        _PROGRAMS[key] = Program(program, name, lambda ys, args: (
            f"the {name.split('-')[0]} residuals and their Jacobian ({ys.shape[0]} starts)"))
    return _PROGRAMS[key]


def evaluate(residuals, ys, args, has_aux=False):
    """(residuals, Jacobians, aux, losses) at every row of ``ys``, as numpy (aux: jax).

    A residual that is not finite marks a point where the model failed: that
    point's loss is infinite, so a step onto it is rejected and a start on it
    is dropped."""
    r, jac, aux = _linearise(residuals, has_aux)(np.asarray(ys), args)
    r, jac = np.array(r), np.array(jac)  # writable copies
    ok = np.all(np.isfinite(r), axis=1) & np.all(np.isfinite(jac), axis=(1, 2))
    loss = 0.5 * np.sum(np.where(np.isfinite(r), r, 0.0) ** 2, axis=1)
    return r, jac, aux, np.where(ok, loss, np.inf)


def least_squares(
    residuals: Callable,
    y0,
    args=None,
    *,
    max_steps: int = 100,
    rtol: float = 1e-8,
    has_aux: bool = False,
    initial: tuple | None = None,
    progress: bool = True,
    describe: Callable[[np.ndarray], str] | None = None,
    label: str = "fit",
    stop_loss: float = 0.0,
) -> LsqResult:
    """Minimise ``0.5 * sum(residuals(y, args)**2)`` from each row of ``y0`` (starts, n).

    ``residuals`` should be a module-level function and ``args`` a pytree, so
    that repeated solves of the same shapes reuse one compilation; with
    ``has_aux`` it returns ``(residuals, aux)``. A start stops when, after an
    accepted step, even the undamped Gauss-Newton step promises to lower its
    loss by less than ``rtol`` of it (successful), when no damping finds a
    lower loss (stalled: a minimum to the model's accuracy, or a poorly
    scaled problem), or after ``max_steps`` iterations (see ``LsqResult.result``).
    ``describe(y)`` turns a transformed vector into the text of the progress line.
    ``initial``: the result of :func:`evaluate` at ``y0``, when the caller has it.
    ``stop_loss``: once any start's loss is this low, every start stops (good enough
    is reached, and each further iteration costs all of them).
    """
    y = np.atleast_2d(np.asarray(y0, dtype=float)).copy()
    n_starts, n = y.shape
    show = _Progress(describe, label=label) if progress else None
    if initial is None:
        initial = evaluate(residuals, y, args, has_aux)
    r, jac, aux, loss = (np.array(initial[0]), np.array(initial[1]), initial[2],
                         np.array(initial[3]))
    mu = 1e-3 * np.array([max(np.max(np.diag(j.T @ j)), 1e-300) for j in jac])
    nu = np.full(n_starts, 2.0)
    steps = np.zeros(n_starts, int)
    active = np.isfinite(loss)
    converged = np.zeros(n_starts, bool)
    stalled = np.zeros(n_starts, bool)
    iterations = 0
    for it in range(1, max_steps + 1):
        if not active.any() or np.any(loss <= stop_loss):
            break
        iterations = it
        trial = y.copy()
        predicted = np.zeros(n_starts)
        for i in np.flatnonzero(active):
            a, g = jac[i].T @ jac[i], jac[i].T @ r[i]
            d = np.maximum(np.diag(a), 1e-12 * np.max(np.diag(a)) + 1e-300)
            step = np.linalg.solve(a + mu[i] * np.diag(d), -g)
            trial[i] = y[i] + step
            predicted[i] = loss[i] - 0.5 * np.sum((r[i] + jac[i] @ step) ** 2)
        r_t, jac_t, aux_t, loss_t = evaluate(residuals, trial, args, has_aux)
        for i in np.flatnonzero(active):
            steps[i] = it
            gain = (loss[i] - loss_t[i]) / predicted[i] if predicted[i] > 0 else -1.0
            if gain > 0 and np.isfinite(loss_t[i]):
                y[i], r[i], jac[i], loss[i] = trial[i], r_t[i], jac_t[i], loss_t[i]
                # converged when even the undamped (Gauss-Newton) step promises
                # to lower the loss by less than rtol of it
                gn = np.linalg.lstsq(jac[i], -r[i], rcond=None)[0]
                small = loss[i] - 0.5 * np.sum((r[i] + jac[i] @ gn) ** 2) <= rtol * loss[i]
                aux = jax.tree.map(lambda a, b, i=i: a.at[i].set(b[i]), aux, aux_t)
                mu[i] *= max(1 / 3, 1 - (2 * gain - 1) ** 3)
                nu[i] = 2.0
                if small:
                    active[i], converged[i] = False, True
            else:
                mu[i] *= nu[i]
                nu[i] *= 2.0
                if mu[i] > 1e12 * max(np.max(np.diag(jac[i].T @ jac[i])), 1e-300):
                    active[i], stalled[i] = False, True  # no step lowers the loss
        if show:
            best = int(np.argmin(loss))
            show(it, float(loss[best]), y[best])
    order = np.argsort(loss, kind="stable")
    best = int(order[0])
    if show:
        show(int(steps[best]), float(loss[best]), y[best], end="\n")
    result = (RESULTS.successful if converged[best] else
              RESULTS.stalled if stalled[best] else RESULTS.max_steps)
    return LsqResult(
        y=y[best], loss=float(loss[best]), steps=int(steps[best]), result=result,
        converged=bool(converged[best]), residuals=r[best], jacobian=jac[best],
        aux=jax.tree.map(lambda a: a[best], aux), y_all=y[order], loss_all=loss[order],
        steps_all=steps[order], converged_all=converged[order], iterations=iterations,
    )
