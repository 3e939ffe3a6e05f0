"""The adaptive solve used everywhere, and its reverse-mode derivative: the
discrete adjoint of its accepted steps.

``integrate`` (``jax.grad``-able, custom VJP below) and ``integrate_forward``
(``jax.jvp``/``jacfwd``-able, diffrax's ``ForwardMode``) run the same diffrax
solve; they differ only in how they are differentiated.

``jax.grad`` straight through diffrax's loop (``RecursiveCheckpointAdjoint``)
stores a few checkpoints and recomputes the forward pass between them. On this
model a recomputed segment does not retrace the original steps exactly (the
accept/reject decisions of a stiff, switching run are sensitive to the last
bit), so the gradient is that of a different, mixed discretisation: on a 3 s
run from rest at 600 rpm / 7 N m its derivative of the last cycle's output
advance w.r.t. ``k_spring`` was 0.8 % and 8 % off (two set-ups, rtol 1e-9)
against forward mode and central differences, which agree to 1e-4. Storing
every step made it right, but costs the loop's whole state at every step.

Here the forward pass records only each accepted step's end time and state
(``SaveAt(steps=True)``). The backward pass walks those steps in reverse and
pulls the cotangent back through one solver step at a time (``jax.vjp`` of
the step at its recorded state), so it is the exact derivative of the steps
the forward pass took, rejected steps and step-size control are never
replayed, and nothing else is recomputed. Saved outputs at times ``ts`` come
from the steps' dense output; their cotangents enter the step that produced
them. Step sizes are held fixed (as diffrax does); the derivative w.r.t. an
output time is the vector field there.

Memory: ``record`` accepted steps of ``(t, y)`` per solve (``Options.reverse_steps``);
a differentiated solve that needs more steps fails like one past ``max_steps``.
"""

from __future__ import annotations

import functools

import diffrax as dfx
import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx

from .rodas import Rodas4, dense_weights


class Config(eqx.Module):
    """What is fixed for a solve (static). The adjoint replays :class:`Rodas4`
    steps and its dense output."""

    term: dfx.AbstractTerm = eqx.field(static=True)
    solver: Rodas4 = eqx.field(static=True)
    rtol: float = eqx.field(static=True)
    atol: float = eqx.field(static=True)
    max_steps: int = eqx.field(static=True)
    record: int = eqx.field(static=True)  # accepted steps stored for reverse mode
    #: states after the first ``controlled`` (integrals of the state, such as work) are
    #: left out of the step-size control, so the steps are those of the state alone
    controlled: int | None = eqx.field(static=True, default=None)


def _diffeqsolve(cfg: Config, args, y0, t1, ts, dt0, steps=False, adjoint=None):
    subs = [dfx.SubSaveAt(ts=t) for t in ts]
    if steps:
        subs.append(dfx.SubSaveAt(steps=True))
    k = cfg.controlled
    norm = optx.rms_norm if k is None else (lambda err: optx.rms_norm(err[:k]))
    sol = dfx.diffeqsolve(
        cfg.term, cfg.solver, 0.0, t1, dt0, y0, args,
        saveat=dfx.SaveAt(subs=tuple(subs)),
        stepsize_controller=dfx.PIDController(rtol=cfg.rtol, atol=cfg.atol, norm=norm),
        max_steps=min(cfg.max_steps, cfg.record) if steps else cfg.max_steps,
        throw=False, adjoint=dfx.RecursiveCheckpointAdjoint() if adjoint is None else adjoint,
    )
    saved = sol.ys[: len(ts)]  # not the step record, padded with inf
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(y)) for y in saved]))
    failed = (sol.result != dfx.RESULTS.successful) | ~finite
    return sol, failed


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def integrate(cfg: Config, args, y0, t1, ts: tuple, dt0):
    """Integrate ``y' = f(t, y, args)`` from ``t = 0`` to ``t1`` (initial step
    ``dt0``); returns the states at each array of times in ``ts`` (a tuple of
    increasing arrays in ``[0, t1]``) and a failure flag (max steps, solver
    failure or a non-finite state). Reverse-mode differentiable."""
    sol, failed = _diffeqsolve(cfg, args, y0, t1, ts, dt0)
    return tuple(sol.ys), failed


def integrate_forward(cfg: Config, args, y0, t1, ts: tuple, dt0):
    """:func:`integrate` for forward mode (``jax.jvp``, ``jax.jacfwd``)."""
    sol, failed = _diffeqsolve(cfg, args, y0, t1, ts, dt0, adjoint=dfx.ForwardMode())
    return tuple(sol.ys), failed


def _integrate_fwd(cfg, args, y0, t1, ts, dt0):
    sol, failed = _diffeqsolve(cfg, args, y0, t1, ts, dt0, steps=True)
    ys, (step_t, step_y) = tuple(sol.ys[:-1]), (sol.ts[-1], sol.ys[-1])
    n = sol.stats["num_accepted_steps"]
    return (ys, failed), (args, y0, ts, ys, step_t, step_y, n)


def _step(cfg, t0, t1, y0, args):
    y1, _, dense, _, _ = cfg.solver.step(cfg.term, t0, t1, y0, args, None, False)
    return y1, dense["d2"], dense["d3"]


def _integrate_bwd(cfg, res, cts):
    args, y0, ts, ys, step_t, step_y, n = res
    ct_ys, _ = cts
    node_t = jnp.concatenate([jnp.zeros(1, step_t.dtype), step_t])  # step k: node k -> k+1
    node_y = jnp.concatenate([y0[None], step_y])
    zeros = jnp.zeros_like(node_y)
    ct_node, ct_d2, ct_d3 = zeros, zeros[:-1], zeros[:-1]
    ct_ts = []
    for t, y, ct in zip(ts, ys, ct_ys):
        # the output at t is step k's dense output, linear in (y_k, y_k+1, d2, d3)
        k = jnp.clip(jnp.searchsorted(step_t, t, side="left"), 0, step_t.size - 1)
        h = node_t[k + 1] - node_t[k]
        s = jnp.where(h > 0, (t - node_t[k]) / jnp.where(h > 0, h, 1.0), 0.0)[:, None]
        w0, w1, w2, w3 = dense_weights(s)
        ct_node = ct_node.at[k].add(w0 * ct).at[k + 1].add(w1 * ct)
        ct_d2 = ct_d2.at[k].add(w2 * ct)
        ct_d3 = ct_d3.at[k].add(w3 * ct)
        dydt = jax.vmap(lambda ti, yi: cfg.term.vf(ti, yi, args))(t, y)
        ct_ts.append(jnp.sum(ct * dydt, axis=-1))

    def body(carry):
        k, lam, ct_args = carry
        k0 = jnp.maximum(k, 0)  # a finished vmapped lane (k = -1) computes a discarded step
        (_, _, _), vjp = jax.vjp(lambda y, a: _step(cfg, node_t[k0], node_t[k0 + 1], y, a),
                                 node_y[k0], args)
        ct_y, ct_a = vjp((lam + ct_node[k0 + 1], ct_d2[k0], ct_d3[k0]))
        return k - 1, ct_y, jax.tree.map(jnp.add, ct_args, ct_a)

    zero_args = jax.tree.map(jnp.zeros_like, args)
    _, lam, ct_args = jax.lax.while_loop(
        lambda c: c[0] >= 0, body, (n - 1, jnp.zeros_like(y0), zero_args))
    ct_y0 = lam + ct_node[0]
    return ct_args, ct_y0, jnp.zeros_like(node_t[0]), tuple(ct_ts), jnp.zeros_like(node_t[0])


integrate.defvjp(_integrate_fwd, _integrate_bwd)
