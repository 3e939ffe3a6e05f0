"""The periodic steady state: the one-revolution map, Newton shooting, and its derivatives.

The settled response at an operating point is a periodic orbit of the
one-revolution map of the reduced state ``x = (th4k - ths, ws, wo)``
(crank-cycle-aligned, :func:`~bcvt_jax._model.dynamics.to_state`). It is
found by (quasi-)Newton shooting from a short run up from rest; the eigenvalues of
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
    """Quasi-Newton shooting from a run up of ``warmup_cycles`` revolutions; returns
    the orbit and the map's Jacobian there (no gradients: see :func:`orbit`).

    The map's exact Jacobian (one forward-mode pass per state) is computed at
    the start; Broyden's update keeps it current from each step, so an
    iteration costs one plain revolution whatever the number of sprag units.
    The exact Jacobian is computed again at the end; where Broyden's method did
    not converge, Newton's (an exact Jacobian every iteration) takes over from
    the best iterate, at a cost only where that happens. The run up only
    needs to get near the orbit, so it uses loose tolerances. The map is only as
    smooth as the adaptive solver's error (~1e-5 in x at rtol 1e-7), so the
    iteration stops at ``newton_tol`` or once it stagnates below ``accept_tol``;
    the best iterate is kept.
    """
    p, drive = jax.lax.stop_gradient((p, drive))
    T = period(drive)
    k = o.warmup_cycles
    loose = Options(rtol=max(o.rtol, 1e-6), atol=max(o.atol, 1e-6), max_steps=o.max_steps)
    ys, warmup = solve(p, drive, rest_state(p, drive), k * T, (k * T)[None], loose)
    x0 = to_reduced(p, drive, ys[-1], k * T)
    scale = 1.0 + jnp.abs(x0)
    n = x0.size
    residual = lambda x, fx: jnp.max(jnp.abs(fx - x) / scale)  # noqa: E731

    def step(x, fx, b):
        # damped least squares: a neutral direction (multiplier 1, e.g. an output
        # coasting on saturated drag through a cycle without engagement) gets no step
        a = b - jnp.eye(n)
        ata = a.T @ a
        dx = -jnp.linalg.solve(ata + 1e-12 * jnp.trace(ata) * jnp.eye(n), a.T @ (fx - x))
        # damp steps much larger than the state's own size (far from the orbit)
        dx = dx * jnp.minimum(1.0, 0.5 / jnp.max(jnp.abs(dx) / scale))
        ok = jnp.all(jnp.isfinite(dx))
        # never hand a non-finite state to the solver (vmapped loops keep running)
        return jnp.where(ok, x + dx, x), dx, ok

    def going(c):
        x, fx, b, res, best, i, bad, stalled = c
        return (i < o.newton_steps) & (best[1] > o.newton_tol) & ~bad & ~stalled

    def finish(c, x1, f1, b1, ok):
        x, fx, b, res_prev, best, i, bad, _ = c
        ok = ok & jnp.all(jnp.isfinite(f1))
        res = residual(x1, f1)
        best = jax.tree.map(lambda u, v: jnp.where(res < best[1], u, v), (x1, res, b1), best)
        stalled = (res < o.accept_tol) & (res > 0.3 * res_prev)
        return x1, f1, jnp.where(ok, b1, b), res, best, i + 1, bad | ~ok, stalled

    def broyden(c):  # one revolution a step, the map's Jacobian updated from it
        x, fx, b = c[:3]
        x1, dx, ok = step(x, fx, b)
        f1 = cycle_map(x1, p, drive, o)[0]
        b1 = b + jnp.outer(f1 - fx - b @ dx, dx) / jnp.maximum(dx @ dx, 1e-300)
        return finish(c, x1, f1, b1, ok)

    def newton(c):  # the exact Jacobian at every iterate
        x1, _, ok = step(*c[:3])
        f1, jac1 = _map_and_jacobian(x1, p, drive, o)
        return finish(c, x1, f1, jac1, ok)

    def start(x, fx, jac, steps, bad):
        res = residual(x, fx)
        return x, fx, jac, res, (x, res, jac), steps, bad, jnp.asarray(False)

    f0, jac0 = _map_and_jacobian(x0, p, drive, o)
    c = jax.lax.while_loop(going, broyden, start(x0, f0, jac0, jnp.asarray(0), failed(warmup)))
    x, steps, bad = c[4][0], c[5], c[6]
    fx, jac = _map_and_jacobian(x, p, drive, o)  # exact, for stability and derivatives
    # where Broyden's method did not converge (an orbit near neutral stability seen
    # from afar), Newton's takes over; elsewhere this loop does not run
    done = bad | (residual(x, fx) <= o.accept_tol)
    c = jax.lax.while_loop(going, newton, start(x, fx, jac, jnp.asarray(0), done))
    (x, res, jac), steps, bad = c[4], steps + c[5], jnp.where(done, bad, c[6])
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
