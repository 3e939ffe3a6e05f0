"""Design beyond the curve: among the linkages that meet a target, the one that
serves the machine best.

A torque-speed-ratio curve fixes the transmission's swing and spring, not its
proportions: a whole family of linkages meets it. :func:`improve` moves along
that family from a design that meets the target, lowering a chosen quantity
(:data:`OBJECTIVES`) while the curve stays within its tolerance and every
constraint of :func:`~bcvt_jax.constraint_margins` holds.

It is not least squares, so it is solved with optax: an augmented-Lagrangian
loop (Powell-Hestenes-Rockafellar, for inequality constraints ``g >= 0``) around
L-BFGS with a zoom line search, in the free set's unbounded coordinates (bounds
hold by the transform). Each inner solve is one jitted ``lax`` loop.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import RESULTS, FitError
from .._model.kinematics import fourbar
from .._model.params import Params
from .._model.pseudostatic import torque_demand
from .design import (
    DEFAULT_FREE,
    Constraints,
    DesignResult,
    Target,
    _result,
    _target_scale,
    constraint_margins,
    model_speed_ratio,
)
from .freeparams import free_set


def _crank_angles():
    return jnp.linspace(0.0, 2 * jnp.pi, 361)


def link_force_max(p: Params, target: Target):
    """Peak coupler force [N] when the spring carries the largest target torque
    (pseudo-static: spring torque = torque demand; the design constraint's load)."""
    mu = fourbar(p, _crank_angles()).mu
    return torque_demand(p, jnp.max(target.brake_torque)) / (p.r4 * jnp.min(jnp.abs(jnp.sin(mu))))


def input_torque_max(p: Params, target: Target):
    """Peak crank torque [N m] with the spring at the largest target torque
    (``T4 * max k24`` over the forward stroke, rigid massless links)."""
    k24 = fourbar(p, _crank_angles()).k24
    return torque_demand(p, jnp.max(target.brake_torque)) * jnp.max(k24)


#: What :func:`improve` can lower, by name: ``f(params, target)``.
OBJECTIVES = {"link_force_max": link_force_max, "input_torque_max": input_torque_max}


def improve(
    target: Target,
    start: Params,
    *,
    minimize: str,
    limits: dict[str, float] | None = None,
    free: Sequence[str] = DEFAULT_FREE,
    constraints: Constraints = Constraints(),
    model: str = "pseudostatic",
    tolerance: float = 0.02,
    rounds: int = 8,
    inner_steps: int = 40,
    progress: bool = True,
) -> DesignResult:
    """Lower ``OBJECTIVES[minimize]`` from ``start`` (a design that meets ``target``,
    e.g. from :func:`~bcvt_jax.design`) with the curve held within ``tolerance``
    (RMS, fraction of the target's range), every constraint met and each objective
    named in ``limits`` at most its value there.

    Returns the design as :func:`~bcvt_jax.design` does; raises
    :class:`~bcvt_jax.FitError` when the result breaks the curve or a constraint.
    """
    limits = dict(limits or {})
    solve = _Improver(target, start, minimize, tuple(limits), tuple(free), constraints, model,
                      tolerance, rounds, inner_steps)
    return solve(solve.fs.to_y(start), limits, progress)


def pareto_front(target: Target, start: Params, objectives: tuple[str, str], *,
                 n_designs: int = 20, free: Sequence[str] = DEFAULT_FREE,
                 constraints: Constraints = Constraints(), model: str = "pseudostatic",
                 tolerance: float = 0.02, progress: bool = True) -> list[DesignResult]:
    """Designs along the trade-off between two objectives with the curve held: the
    first objective at its least, then at its least under ``n_designs - 2`` evenly
    spaced limits on the second, then the second at its least. Each starts from its
    neighbour, and all but the last share one compiled solve (the first is the
    capped problem with no cap)."""
    a, b = objectives
    solve = _Improver(target, start, a, (b,), tuple(free), constraints, model, tolerance,
                      rounds=8, inner_steps=40)
    end_a = solve(solve.fs.to_y(start), {b: np.inf}, False)
    end_b = improve(target, start, minimize=b, free=free, constraints=constraints,
                    model=model, tolerance=tolerance, progress=False)
    lo, hi = (float(OBJECTIVES[b](e.params, target)) for e in (end_b, end_a))
    front, y = [end_a], solve.fs.to_y(end_a.params)
    for k, cap in enumerate(np.linspace(hi, lo, n_designs)[1:-1], start=2):
        r = solve(y, {b: float(cap)}, False, throw=False)
        if progress:
            print(f"pareto: design {k}/{n_designs}: {b} <= {cap:.4g}: {a} "
                  f"{float(OBJECTIVES[a](r.params, target)):.4g}", flush=True)
        if bool(r.result == RESULTS.successful):
            front.append(r)
            y = solve.fs.to_y(r.params)
    return front + [end_b]


class _Improver:
    """The augmented-Lagrangian solve of one problem, compiled once and run from any
    start with any limits (see :func:`improve`)."""

    def __init__(self, target, start, minimize, limited, free, constraints, model,
                 tolerance, rounds, inner_steps):
        import optax

        for name in (minimize, *limited):
            if name not in OBJECTIVES:
                raise FitError(f"unknown objective {name!r} (known: {', '.join(OBJECTIVES)})")
        self.target, self.start, self.minimize, self.limited = target, start, minimize, limited
        self.constraints, self.model, self.tolerance = constraints, model, tolerance
        self.rounds, self.inner_steps = rounds, inner_steps
        self.fs = fs = free_set(free, start, constraints.bounds())
        self.scale = scale = _target_scale(target)
        objective = OBJECTIVES[minimize]
        f0 = float(objective(start, target))

        def parts(y, caps):
            p = fs.to_params(start, y)
            achieved = model_speed_ratio(p, target, model)
            rms = jnp.sqrt(jnp.mean((achieved - target.speed_ratio) ** 2)) / scale
            # aim inside each limit, so that the result holds it, not just touches it
            g = [0.95 - rms / tolerance]
            g += [m - 1e-3 for m in constraint_margins(p, target, constraints).values()]
            g += [1.0 - OBJECTIVES[n](p, target) / caps[i] for i, n in enumerate(limited)]
            return objective(p, target) / f0, jnp.stack(g)

        def lagrangian(y, caps, lam, rho):
            f, g = parts(y, caps)
            return f + jnp.sum(jnp.maximum(0.0, lam - rho * g) ** 2 - lam**2) / (2 * rho)

        opt = optax.lbfgs()

        @jax.jit
        def inner(y, caps, lam, rho):
            fn = lambda v: lagrangian(v, caps, lam, rho)  # noqa: E731
            value_and_grad = optax.value_and_grad_from_state(fn)

            def step(_, carry):
                y, state = carry
                value, grad = value_and_grad(y, state=state)
                updates, state = opt.update(grad, state, y, value=value, grad=grad,
                                            value_fn=fn)
                return optax.apply_updates(y, updates), state

            return jax.lax.fori_loop(0, inner_steps, step, (y, opt.init(y)))[0]

        self.parts, self.inner = jax.jit(parts), inner

    def __call__(self, y, limits: dict, progress: bool, throw: bool = True) -> DesignResult:
        caps = jnp.asarray([limits[n] for n in self.limited], float)
        y = jnp.asarray(y, float)
        lam = jnp.zeros(len(self.parts(y, caps)[1]))
        rho = 10.0
        worst, last = np.inf, np.inf
        for k in range(self.rounds):
            y = self.inner(y, caps, lam, rho)
            f, g = (np.asarray(a) for a in self.parts(y, caps))
            lam = jnp.maximum(0.0, lam - rho * jnp.asarray(g))
            violation = float(np.max(np.maximum(0.0, -g)))
            if progress:
                print(f"improve {self.minimize}: round {k + 1}  objective {f:.4f} of the "
                      f"start  worst violation {violation:.2e}", flush=True)
            if violation > 0.25 * worst:
                rho *= 4.0
            worst = min(worst, violation)
            if violation == 0.0 and abs(last - f) < 1e-4:  # feasible, no longer improving
                break
            last = float(f)
        fs, target, model = self.fs, self.target, self.model
        achieved = model_speed_ratio(fs.to_params(self.start, y), target, model)
        d_ratio_dy = jax.jacfwd(lambda v: model_speed_ratio(fs.to_params(self.start, v),
                                                            target, model))(y)
        return _result(fs, self.start, target, self.constraints, y, achieved,
                       (k + 1) * self.inner_steps, self.scale, self.tolerance, throw,
                       d_ratio_dy)
