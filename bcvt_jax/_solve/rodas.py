"""Rodas4: an L-stable Rosenbrock method of order 4(3), as a diffrax solver.

The Beale CVT's clutches make its vector field stiff (clutch engaged:
``kappa / J ~ 1e6 /s``) and sharply non-linear at every engagement, on a state
of only ``2 n + 2`` numbers. Rosenbrock methods suit that case: each step
linearises once (one Jacobian, one LU factorisation) and solves six linear
systems, with no Newton iterations, where an implicit Runge-Kutta method
(Kvaerno5) iterates a Newton solve at every stage. On the seed grid this is
several times less work per step for the same number of steps.

Method: Hairer and Wanner, *Solving Ordinary Differential Equations II*
(2nd ed., 1996), section IV.7, RODAS (``rodas.f``): stiffly accurate, L-stable,
order 4 with an embedded order-3 solution for the error estimate and a
third-order dense output. Coefficients in the transformed form of that code
(stage unknowns ``u_i = sum_j gamma_ij h k_j``)::

    W = I / (h gamma) - df/dy(t0, y0)
    W u_i = f(t0 + c_i h, y0 + sum_j a_ij u_j) + sum_j (C_ij / h) u_j + h d_i df/dt(t0, y0)
    y1 = y0 + a_6j u_j (j < 6) + u_6;  error estimate u_6

It is a drop-in ``diffrax`` solver (``diffeqsolve(term, Rodas4(), ...)``):
step-size control, dense output at ``SaveAt(ts=...)``, and every adjoint
work as with diffrax's own solvers.
"""

from __future__ import annotations

from typing import ClassVar

import diffrax as dfx
import jax
import jax.numpy as jnp

from .linear import Arrowhead, Dense, WithIntegrals

# Hairer-Wanner RODAS coefficients (rodas.f, ROCOE with METH = 1).
_GAMMA = 0.25
_C = (0.0, 0.386, 0.21, 0.63, 1.0, 1.0)
_D = (0.25, -0.1043, 0.1035, -0.0362, 0.0, 0.0)
_A = (
    (),
    (1.544,),
    (0.9466785280815826, 0.2557011698983284),
    (3.314825187068521, 2.896124015972201, 0.9986419139977817),
    (1.221224509226641, 6.019134481288629, 12.53708332932087, -0.6878860361058950),
)
_CC = (
    (),
    (-5.6688,),
    (-2.430093356833875, -0.2063599157091915),
    (-0.1073529058151375, -9.594562251023355, -20.47028614809616),
    (7.496443313967647, -10.24680431464352, -33.99990352819905, 11.70890893206160),
    (8.083246795921522, -7.981132988064893, -31.52159432874371, 16.31930543123136,
     -6.058818238834054),
)
# dense output y(s) = y0 + s (y1 - y0) + s (1 - s) (D2 + s D3), D = H u (first five u).
_H2 = (10.12623508344586, -7.487995877610167, -34.80091861555747, -7.992771707568823,
       1.025137723295662)
_H3 = (-0.6762803392801253, 6.087714651680015, 16.43084320892478, 24.76722511418386,
       -6.594389125716872)


def dense_weights(s):
    """Weights of the step's ``(y0, y1, d2, d3)`` in its dense output at
    ``s = (t - t0) / (t1 - t0)`` in [0, 1] (linear in them)."""
    return 1 - s, s, s * (1 - s), s * s * (1 - s)


class RodasInterpolation(dfx.AbstractLocalInterpolation):
    """Third-order dense output of one Rodas4 step."""

    t0: jax.Array
    t1: jax.Array
    y0: jax.Array
    y1: jax.Array
    d2: jax.Array
    d3: jax.Array

    def _at(self, t):
        dt = self.t1 - self.t0
        s = (t - self.t0) / jnp.where(dt > 0, dt, 1.0)  # dt = 0: a finished vmapped lane
        w0, w1, w2, w3 = dense_weights(s)
        return w0 * self.y0 + w1 * self.y1 + w2 * self.d2 + w3 * self.d3

    def evaluate(self, t0, t1=None, left=True):
        del left
        if t1 is None:
            return self._at(t0)
        return self._at(t1) - self._at(t0)


def _combine(coeffs, us):
    return sum(c * u for c, u in zip(coeffs, us))


class Rodas4(dfx.AbstractAdaptiveSolver):
    """L-stable Rosenbrock method of order 4(3) (Hairer-Wanner RODAS) for an
    ``ODETerm`` whose state is a 1-D array. Exact Jacobians by forward-mode
    autodiff; one factorisation per step, in the structure ``linear`` of the
    Jacobian (:mod:`.linear`: dense, or the model's arrowhead)."""

    term_structure: ClassVar = dfx.AbstractTerm
    interpolation_cls: ClassVar = RodasInterpolation
    linear: Dense | Arrowhead | WithIntegrals = Dense()

    def order(self, terms):
        return 4

    def error_order(self, terms):
        return 4

    def init(self, terms, t0, t1, y0, args):
        return None

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        del solver_state, made_jump
        # a vmapped lane that has finished is stepped with t1 = t0; its result is
        # discarded, but 1 / h would make its (zero) cotangents NaN in reverse mode
        h = jnp.where(t1 > t0, t1 - t0, 1.0)
        f = lambda t, y: terms.vf(t, y, args)  # noqa: E731
        # f(t0, y0) and df/dt, then df/dy (state tangents only: the time-only
        # parts of f, such as the drive, are not differentiated n times)
        f0, f_t = jax.jvp(lambda t: f(t, y0), (t0,), (jnp.ones_like(t0),))
        jac = self.linear.jacobian(lambda y: f(t0, y), y0)
        solve = self.linear.solver(jac, 1.0 / (h * _GAMMA))

        us = [solve(f0 + h * _D[0] * f_t)]
        for i in range(1, 5):
            yi = y0 + _combine(_A[i], us)
            ti = t1 if _C[i] == 1.0 else t0 + _C[i] * h  # t1: shared with stage 6
            rhs = f(ti, yi) + _combine(_CC[i], us) / h + h * _D[i] * f_t
            us.append(solve(rhs))
        y5 = y0 + _combine(_A[4], us[:4]) + us[4]  # embedded order-3 solution
        us.append(solve(f(t1, y5) + _combine(_CC[5], us) / h))
        y1 = y5 + us[5]
        dense = dict(y0=y0, y1=y1, d2=_combine(_H2, us), d3=_combine(_H3, us))
        return y1, us[5], dense, None, dfx.RESULTS.successful
