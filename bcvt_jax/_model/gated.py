"""``k * f(x)`` that does not evaluate ``f`` where the factor ``k`` is zero.

The backstop's and the base's contact torques are a stiffness times a softplus
of the state, and the stiffness is 0 (no backstop, no base) in most models:
evaluated anyway and multiplied by 0, they were about 40 % of a Rosenbrock
step at eight sprag units (the base's stops also cost the linkage's toggle
positions at every evaluation). :func:`scaled` evaluates ``f`` in a branch taken
where ``k != 0``; with ``k`` batched under ``vmap`` the branch becomes a select,
both sides are computed and the value is the same.

Derivatives are those of ``k * f(x)`` at ``k = 0`` too (``d/dk = f(x)``): the
rule below is told by JAX's symbolic zeros which inputs carry no tangent, and
evaluates ``f`` for ``k``'s only where ``k`` has one (a fit or design that frees
the stiffness), not where the solver differentiates along the state. The
tangent along ``x`` is gated the same way (the step's Jacobian), and its own
derivatives are the plain product's (the implicit-function and adjoint passes
through a step's Jacobian; gating them too cost 2 s of tracing a program).
Measured: the settled ratio's derivative along ``backstop_stiffness`` at 0
equals central differences' limit to 1e-4 (without the Jacobian's share of the
stiffness, 80 % off). One order is not right: a reverse-mode derivative along
``x`` differentiated again along ``k`` at ``k = 0`` (``jax.hessian``'s order)
is 0, as JAX transposes the tangent's branch as a plain ``cond``. The solver
never takes it: its reverse passes inside a step are the shaft's rows of the
Jacobian, which no contact torque enters.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero


def _zero(t) -> bool:
    return isinstance(t, SymbolicZero)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def scaled(f, k, x):
    """``k * f(x)`` for a scalar ``k`` and a pytree ``x`` of arrays whose first leaf
    has ``f``'s shape; ``f`` (a function of ``x`` alone, closing over no traced
    values) is not evaluated where ``k == 0``."""
    return _branch(f, k, x)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _scaled_once(f, k, x):
    """:func:`scaled` whose own derivatives are the plain product's."""
    return _branch(f, k, x)


def _branch(f, k, x):
    return jax.lax.cond(k != 0, _times(f), _nothing, k, x)


@functools.cache
def _times(f):
    # one function object per ``f``, so that ``cond`` traces each branch once
    return lambda k, x: k * f(x)


def _nothing(k, x):
    first = jax.tree.leaves(x)[0]
    return jnp.zeros_like(first, dtype=jnp.result_type(k, first))


@functools.cache
def _along(f):
    """The tangent of ``f`` at ``x`` along ``dx``, a function of ``(x, dx)``."""
    return lambda xdx: jax.jvp(f, (xdx[0],), (xdx[1],))[1]


def _tangents(f, primals, tangents, along_x):
    k, x = primals
    dk, dx = tangents
    tangent = None
    if not all(_zero(t) for t in jax.tree.leaves(dx, is_leaf=_zero)):
        dx = jax.tree.map(lambda t, v: jnp.zeros_like(v) if _zero(t) else t, dx, x,
                          is_leaf=_zero)
        tangent = along_x(k, x, dx)
    if not _zero(dk):
        tangent = dk * f(x) if tangent is None else tangent + dk * f(x)
    return tangent


def _scaled_jvp(f, primals, tangents):
    out = scaled(f, *primals)
    t = _tangents(f, primals, tangents, lambda k, x, dx: _scaled_once(_along(f), k, (x, dx)))
    return out, jnp.zeros_like(out) if t is None else t


def _scaled_once_jvp(f, primals, tangents):
    out = _scaled_once(f, *primals)
    t = _tangents(f, primals, tangents, lambda k, x, dx: k * jax.jvp(f, (x,), (dx,))[1])
    return out, jnp.zeros_like(out) if t is None else t


scaled.defjvp(_scaled_jvp, symbolic_zeros=True)
_scaled_once.defjvp(_scaled_once_jvp, symbolic_zeros=True)
