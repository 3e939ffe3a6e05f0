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

from .._errors import FitError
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
    (RMS, fraction of the target's range) and every constraint met.

    Returns the design as :func:`~bcvt_jax.design` does; raises
    :class:`~bcvt_jax.FitError` when the result breaks the curve or a constraint.
    """
    import optax

    if minimize not in OBJECTIVES:
        raise FitError(f"unknown objective {minimize!r} (known: {', '.join(OBJECTIVES)})")
    objective = OBJECTIVES[minimize]
    fs = free_set(free, start, constraints.bounds())
    scale = _target_scale(target)
    f0 = float(objective(start, target))

    def parts(y):
        p = fs.to_params(start, y)
        achieved = model_speed_ratio(p, target, model)
        rms = jnp.sqrt(jnp.mean((achieved - target.speed_ratio) ** 2)) / scale
        # aim inside each limit, so that the result holds it, not just touches it
        g = jnp.stack([0.95 - rms / tolerance]
                      + [m - 1e-3 for m in constraint_margins(p, target, constraints).values()])
        return objective(p, target) / f0, g

    def lagrangian(y, lam, rho):
        f, g = parts(y)
        return f + jnp.sum(jnp.maximum(0.0, lam - rho * g) ** 2 - lam**2) / (2 * rho)

    opt = optax.lbfgs()

    @jax.jit
    def inner(y, lam, rho):
        value_and_grad = optax.value_and_grad_from_state(lambda v: lagrangian(v, lam, rho))

        def step(_, carry):
            y, state = carry
            value, grad = value_and_grad(y, state=state)
            updates, state = opt.update(grad, state, y, value=value, grad=grad,
                                        value_fn=lambda v: lagrangian(v, lam, rho))
            return optax.apply_updates(y, updates), state

        return jax.lax.fori_loop(0, inner_steps, step, (y, opt.init(y)))[0]

    y = jnp.asarray(fs.to_y(start), float)
    lam = jnp.zeros(len(parts(y)[1]))
    rho = 10.0
    worst, last = np.inf, np.inf
    for k in range(rounds):
        y = inner(y, lam, rho)
        f, g = (np.asarray(a) for a in parts(y))
        lam = jnp.maximum(0.0, lam - rho * jnp.asarray(g))
        violation = float(np.max(np.maximum(0.0, -g)))
        if progress:
            print(f"improve {minimize}: round {k + 1}  objective {f:.4f} of the start  "
                  f"worst violation {violation:.2e}", flush=True)
        if violation > 0.25 * worst:
            rho *= 4.0
        worst = min(worst, violation)
        if violation == 0.0 and abs(last - f) < 1e-4:  # feasible, and no longer improving
            break
        last = float(f)
    p = fs.to_params(start, y)
    achieved = model_speed_ratio(p, target, model)
    d_ratio_dy = (None if model == "pseudostatic" else  # the default: pseudo-static
                  jax.jacfwd(lambda v: model_speed_ratio(fs.to_params(start, v), target,
                                                         model))(y))
    return _result(fs, start, target, constraints, y, achieved, (k + 1) * inner_steps, scale,
                   tolerance, True, d_ratio_dy)
