"""The Jacobian of a Rosenbrock step and its linear solves, ``W x = b`` with
``W = I / (h gamma) - J``, in the structure of the model's Jacobian.

Each sprag unit's housing (angle, speed) couples only to itself and to the
output shaft, so ``W`` is block diagonal in the units' 2 x 2 blocks with a
border of the shaft's states (the last ``border`` rows and columns): an
arrowhead. :class:`Arrowhead` gets ``J`` from ``2 + 2 border`` passes of
automatic differentiation, whatever the number of units (a dense Jacobian
takes one pass per state, and its own derivative, needed when the orbit's
Newton solve differentiates a step, one per state squared), eliminates the
blocks, solves the border's small Schur complement and substitutes back:
O(units) work in operations vectorised over the units, so neither the cost
of a step nor the size of the compiled program grows with their number beyond
the arrays' length. :class:`Dense` (``jacfwd``, LU with partial pivoting)
serves any other state.

The state layout is :mod:`bcvt_jax._model.dynamics`'s: ``[ths_0..ths_{u-1},
ws_0..ws_{u-1}, border...]``; unit ``i``'s block is rows and columns ``i``
and ``u + i``.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg

#: Largest matrix for the unrolled LU (:func:`lu_factor`): faster there and it
#: vectorises over a vmapped batch; beyond it LAPACK's LU is faster per matrix
#: and compiles in a fraction of the time (unrolled at 10 states: 416 us against
#: 289 us a factorisation, 26 s against 1.5 s to compile).
UNROLL_MAX = 6


class Dense(eqx.Module):
    """Any Jacobian: ``jax.jacfwd``, then LU with partial pivoting (unrolled up to
    :data:`UNROLL_MAX` states, LAPACK beyond)."""

    def jacobian(self, fn, y):
        """``d fn / dy`` at ``y``, as an (n, n) matrix."""
        return jax.jacfwd(fn)(y)

    def solver(self, jac, shift):
        """``b -> (shift I - jac)^-1 b``."""
        a = shift * jnp.eye(jac.shape[0], dtype=jac.dtype) - jac
        if a.shape[0] <= UNROLL_MAX:
            lu = lu_factor(a)
            return lambda rhs: lu_solve(lu, rhs)
        lu = jax.scipy.linalg.lu_factor(a)
        return lambda rhs: jax.scipy.linalg.lu_solve(lu, rhs)


class Blocks(eqx.Module):
    """An arrowhead Jacobian in pieces: unit ``i``'s block ``[[d00, d01], [d10, d11]]``
    (each (u,)), unit rows against border columns ``b0``, ``b1`` (u, k), border
    rows against unit columns ``c0``, ``c1`` (k, u), and the border block ``a`` (k, k)."""

    d00: jax.Array
    d01: jax.Array
    d10: jax.Array
    d11: jax.Array
    b0: jax.Array
    b1: jax.Array
    c0: jax.Array
    c1: jax.Array
    a: jax.Array


class Arrowhead(eqx.Module):
    """A Jacobian of ``units`` 2 x 2 blocks (rows and columns ``i``, ``units + i``)
    that couple to each other only through the last ``border`` rows and columns."""

    units: int = eqx.field(static=True)
    border: int = eqx.field(static=True, default=2)

    def jacobian(self, fn, y) -> Blocks:
        """The pieces of ``d fn / dy`` at ``y`` from ``2 + border`` forward passes
        (the units' first and second columns all at once, as no two units share a
        row outside the border; each border column) and ``border`` reverse passes
        (the border rows), whatever the number of units."""
        u, k = self.units, self.border
        n = 2 * u + k
        if y.shape != (n,):
            raise ValueError(f"an arrowhead of {u} units and a border of {k} has {n} "
                             f"states, not {y.shape}")
        seeds = jnp.zeros((2 + k, n), y.dtype)
        seeds = seeds.at[0, :u].set(1.0).at[1, u:2 * u].set(1.0)
        seeds = seeds.at[2 + jnp.arange(k), 2 * u + jnp.arange(k)].set(1.0)
        cols = jax.vmap(lambda v: jax.jvp(fn, (y,), (v,))[1])(seeds)  # (2 + k, n)
        _, pull = jax.vjp(fn, y)
        rows = jax.vmap(lambda w: pull(w)[0])(jnp.eye(n, dtype=y.dtype)[2 * u:])  # (k, n)
        return Blocks(d00=cols[0, :u], d10=cols[0, u:2 * u], d01=cols[1, :u],
                      d11=cols[1, u:2 * u], b0=cols[2:, :u].T, b1=cols[2:, u:2 * u].T,
                      c0=rows[:, :u], c1=rows[:, u:2 * u], a=cols[2:, 2 * u:].T)

    def solver(self, jac: Blocks, shift):
        """``b -> (shift I - jac)^-1 b`` by block elimination."""
        u = self.units
        d00, d01, d10, d11 = shift - jac.d00, -jac.d01, -jac.d10, shift - jac.d11
        det = d00 * d11 - d01 * d10
        e00, e01, e10, e11 = d11 / det, -d01 / det, -d10 / det, d00 / det  # the blocks' inverses
        b0, b1, c0, c1 = -jac.b0, -jac.b1, -jac.c0, -jac.c1
        g0 = e00[:, None] * b0 + e01[:, None] * b1  # D^-1 B, (u, k) per block row
        g1 = e10[:, None] * b0 + e11[:, None] * b1
        a = shift * jnp.eye(self.border, dtype=jac.a.dtype) - jac.a
        lu = lu_factor(a - c0 @ g0 - c1 @ g1)  # the Schur complement, (k, k)

        def solve(rhs):
            r0, r1, rb = rhs[:u], rhs[u:2 * u], rhs[2 * u:]
            y0, y1 = e00 * r0 + e01 * r1, e10 * r0 + e11 * r1
            xb = lu_solve(lu, rb - c0 @ y0 - c1 @ y1)
            return jnp.concatenate([y0 - g0 @ xb, y1 - g1 @ xb, xb])

        return solve


class WithIntegrals(eqx.Module):
    """The Jacobian of a state extended by ``count`` integrals of it (the last
    entries, such as work): their rows depend on the state, no row depends on
    them. ``W`` is then block lower triangular: the state's part is solved by
    ``inner`` (at the state's own size), the integrals' by substitution."""

    inner: Dense | Arrowhead
    count: int = eqx.field(static=True)

    def jacobian(self, fn, y):
        """``(inner's Jacobian of the state's rows, the integrals' rows (count, n))``,
        the latter from ``count`` reverse passes through the integrands alone."""
        n = y.size - self.count
        extend = lambda z: jnp.concatenate([z, y[n:]])  # noqa: E731
        state = self.inner.jacobian(lambda z: fn(extend(z))[:n], y[:n])
        _, pull = jax.vjp(lambda z: fn(extend(z))[n:], y[:n])
        rows = jax.vmap(lambda w: pull(w)[0])(jnp.eye(self.count, dtype=y.dtype))
        return state, rows

    def solver(self, jac, shift):
        """``b -> (shift I - jac)^-1 b``: the state's part, then the integrals'."""
        state, rows = jac
        solve = self.inner.solver(state, shift)
        n = rows.shape[1]

        def both(rhs):
            x = solve(rhs[:n])
            return jnp.concatenate([x, (rhs[n:] + rows @ x) / shift])

        return both


def lu_factor(a):
    """LU factorisation with partial pivoting of a small (n, n) matrix, unrolled
    into elementwise operations: row exchanges are selects, so a vmapped batch
    of matrices vectorises (LAPACK's getrf loops over a batch one matrix at a
    time, and was half of a step's cost). Returns (lu, swaps) for :func:`lu_solve`."""
    n = a.shape[0]
    m = [[a[i, j] for j in range(n)] for i in range(n)]
    swaps = []
    for k in range(n - 1):
        for i in range(k + 1, n):  # bring the largest |m[i][k]| to row k
            s = jnp.abs(m[i][k]) > jnp.abs(m[k][k])
            swaps.append(s)
            m[k], m[i] = ([jnp.where(s, b, a) for a, b in zip(m[k], m[i])],
                          [jnp.where(s, a, b) for a, b in zip(m[k], m[i])])
        inv = 1.0 / m[k][k]
        for i in range(k + 1, n):
            m[i][k] = m[i][k] * inv
            for j in range(k + 1, n):
                m[i][j] = m[i][j] - m[i][k] * m[k][j]
    return m, swaps


def lu_solve(factors, b):
    """Solve ``a x = b`` from :func:`lu_factor`'s factors."""
    m, swaps = factors
    n = len(m)
    b = [b[i] for i in range(n)]
    s = iter(swaps)
    for k in range(n - 1):
        for i in range(k + 1, n):
            sw = next(s)
            b[k], b[i] = jnp.where(sw, b[i], b[k]), jnp.where(sw, b[k], b[i])
    for i in range(n):  # forward: unit lower triangle
        b[i] = b[i] - sum((m[i][j] * b[j] for j in range(i)), 0.0)
    for i in reversed(range(n)):  # back: upper triangle
        b[i] = (b[i] - sum((m[i][j] * b[j] for j in range(i + 1, n)), 0.0)) / m[i][i]
    return jnp.stack(b)
