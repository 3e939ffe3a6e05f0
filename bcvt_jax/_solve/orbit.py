"""The periodic steady state: the one-revolution map, Newton shooting, and its derivatives.

The settled response at an operating point is a periodic orbit of the
one-revolution map of the reduced state ``x = (th4k - ths, ws, wo)``
(crank-cycle-aligned, :func:`~bcvt_jax._model.dynamics.to_state`). It is
found by Newton shooting from a short run up from rest; the eigenvalues of
the map's Jacobian at the orbit (Floquet multipliers) say whether it is
stable (largest modulus below 1) (docs/model.md section 2).

Anything computed from the orbit is differentiated by the implicit function
theorem, never through Newton's iterations::

    x* = map(x*, theta)  =>  dx* = (I - map_x)^-1 map_theta dtheta

in reverse mode (:func:`orbit`, for ``jax.grad``) and in forward mode
(:func:`orbit_forward`, for the few-parameter Jacobians of fits and designs).
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp

from .._errors import RESULTS, failed
from .._model.dynamics import Drive, rest_state, to_reduced, to_state
from .._model.params import Params
from .solve import Options, period, solve


def cycle_map(x, p: Params, drive: Drive, o: Options, forward_mode: bool = False):
    """One crank revolution from t = 0: ``(next reduced state, output advance [rad],
    result)``."""
    T = period(drive)
    ys, result = solve(p, drive, to_state(p, drive, x, 0.0), T, T[None], o, forward_mode)
    y1 = ys[-1]
    return to_reduced(p, drive, y1, T), y1[2 * p.n_units], result


class Orbit(eqx.Module):
    """The periodic steady state at one operating point.

    Attributes:
        x: reduced state at the start of a steady crank cycle (t = 0): spring
            deflections ``th4k - ths`` [rad] (n), housing speeds [rad/s] (n),
            output speed [rad/s].
        residual: max |map(x) - x| / (1 + |x|) at the solution [-].
        multiplier: largest modulus of the Floquet multipliers [-]; < 1 is a
            stable (settled) orbit.
        newton_steps: Newton iterations used.
        result: :class:`~bcvt_jax.RESULTS` (``no_orbit`` or ``solver_failed`` on failure).
    """

    x: jnp.ndarray
    residual: jnp.ndarray
    multiplier: jnp.ndarray
    newton_steps: jnp.ndarray
    result: RESULTS


def _map_and_jacobian(x, p, drive, o):
    f = lambda z: cycle_map(z, p, drive, o, forward_mode=True)[0]  # noqa: E731
    fx, jac = jax.vmap(lambda v: jax.jvp(f, (x,), (v,)), out_axes=(None, 0))(jnp.eye(x.size))
    return fx, jac.T


def find_orbit(p: Params, drive: Drive, o: Options) -> tuple[Orbit, jnp.ndarray]:
    """Newton shooting from a run up of ``warmup_cycles`` revolutions; returns the
    orbit and the map's Jacobian there (no gradients: see :func:`orbit`).

    The run up only needs to get near the orbit, so it uses loose tolerances.
    The map is only as smooth as the adaptive solver's error (~1e-5 in x at
    rtol 1e-7), so Newton stops at ``newton_tol`` or once it stagnates below
    ``accept_tol``; the best iterate is kept.
    """
    p, drive = jax.lax.stop_gradient((p, drive))
    T = period(drive)
    k = o.warmup_cycles
    loose = Options(rtol=max(o.rtol, 1e-6), atol=max(o.atol, 1e-6), max_steps=o.max_steps)
    ys, warmup = solve(p, drive, rest_state(p, drive), k * T, (k * T)[None], loose)
    x0 = to_reduced(p, drive, ys[-1], k * T)
    scale = 1.0 + jnp.abs(x0)
    n = x0.size

    def cond(c):
        x, res, best, i, bad, stalled = c
        return (i < o.newton_steps) & (best[1] > o.newton_tol) & ~bad & ~stalled

    def body(c):
        x, res_prev, best, i, bad, _ = c
        fx, jac = _map_and_jacobian(x, p, drive, o)
        r = fx - x
        res = jnp.max(jnp.abs(r) / scale)
        better = res < best[1]
        best = jax.tree.map(lambda a, b: jnp.where(better, a, b), (x, res, jac), best)
        # damped least squares: a neutral direction (multiplier 1, e.g. an output
        # coasting on saturated drag through a cycle without engagement) gets no step
        a = jac - jnp.eye(n)
        ata = a.T @ a
        dx = -jnp.linalg.solve(ata + 1e-12 * jnp.trace(ata) * jnp.eye(n), a.T @ r)
        # damp steps much larger than the state's own size (far from the orbit)
        dx = dx * jnp.minimum(1.0, 0.5 / jnp.max(jnp.abs(dx) / scale))
        ok = jnp.all(jnp.isfinite(dx))
        bad = bad | ~ok
        stalled = (res < o.accept_tol) & (res > 0.3 * res_prev)
        # never hand a non-finite state to the solver (vmapped loops keep running)
        return jnp.where(ok, x + dx, x), res, best, i + 1, bad, stalled

    best = (x0, jnp.asarray(jnp.inf), jnp.zeros((n, n)))
    init = (x0, jnp.asarray(jnp.inf), best, jnp.asarray(0), failed(warmup), jnp.asarray(False))
    _, _, (x, res, jac), steps, bad, _ = jax.lax.while_loop(cond, body, init)
    mult = jnp.max(jnp.abs(jnp.linalg.eigvals(jac)))
    result = RESULTS.where(failed(warmup), RESULTS.solver_failed, RESULTS.successful)
    result = RESULTS.where(~failed(result) & (bad | ~(res <= o.accept_tol)), RESULTS.no_orbit,
                           result)
    return Orbit(x=x, residual=res, multiplier=mult, newton_steps=steps, result=result), jac


@functools.partial(jax.custom_vjp, nondiff_argnums=(2,))
def orbit(p: Params, drive: Drive, o: Options) -> Orbit:
    """The periodic orbit, reverse-mode differentiable (implicit function theorem)."""
    return find_orbit(p, drive, o)[0]


def _orbit_fwd(p, drive, o):
    orb, jac = find_orbit(p, drive, o)
    return orb, (p, drive, orb.x, jac)


def _orbit_bwd(o, res, ct):
    # theta_bar = map_theta^T (I - map_x)^-T x_bar
    p, drive, x, jac = res
    lam = jnp.linalg.solve((jnp.eye(x.size) - jac).T, ct.x)
    _, vjp = jax.vjp(lambda pp, dd: cycle_map(x, pp, dd, o)[0], p, drive)
    return vjp(lam)


orbit.defvjp(_orbit_fwd, _orbit_bwd)


@functools.partial(jax.custom_jvp, nondiff_argnums=(2,))
def _orbit_state(p, drive, o: Options):
    """(x*, map Jacobian, the orbit's other fields as floats); only x* has a tangent."""
    orb, jac = find_orbit(p, drive, o)
    status = jnp.stack([orb.residual, orb.multiplier, orb.newton_steps.astype(float),
                        failed(orb.result).astype(float),
                        (orb.result == RESULTS.no_orbit).astype(float)])
    return orb.x, jac, status


@_orbit_state.defjvp
def _orbit_state_jvp(o, primals, tangents):
    p, drive = primals
    # the primal through the custom function itself, so that an outer forward-mode
    # transformation (a Jacobian of something already differentiated) sees this rule
    x, jac, status = _orbit_state(p, drive, o)
    _, dmap = jax.jvp(lambda pp, dd: cycle_map(x, pp, dd, o, forward_mode=True)[0],
                      (p, drive), tangents)
    dx = jnp.linalg.solve(jnp.eye(x.size) - jac, dmap)
    return (x, jac, status), (dx, jnp.zeros_like(jac), jnp.zeros_like(status))


def orbit_forward(p: Params, drive: Drive, o: Options) -> Orbit:
    """The periodic orbit, forward-mode differentiable (implicit function theorem)."""
    x, _, status = _orbit_state(p, drive, o)
    result = RESULTS.where(status[3] > 0, RESULTS.solver_failed, RESULTS.successful)
    result = RESULTS.where(status[4] > 0, RESULTS.no_orbit, result)
    return Orbit(x=x, residual=status[0], multiplier=status[1],
                 newton_steps=status[2].astype(int), result=result)


def settle(p: Params, drive: Drive, o: Options, forward_mode: bool = False):
    """The settled cycle: ``(orbit, full state at its start, speed ratio [-], result)``.

    The speed ratio is the output's advance over one revolution on the orbit
    divided by the crank's; reverse-mode differentiable, or forward-mode with
    ``forward_mode``."""
    orb = orbit_forward(p, drive, o) if forward_mode else orbit(p, drive, o)
    _, advance, result = cycle_map(orb.x, p, drive, o, forward_mode)
    result = RESULTS.where(failed(orb.result), orb.result, result)
    return orb, to_state(p, drive, orb.x, 0.0), advance / (2 * jnp.pi), result
