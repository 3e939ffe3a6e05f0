"""The periodic steady state: the revolution map, shooting, and its derivatives.

The settled response at an operating point is a periodic orbit of the
one-revolution map of the reduced state ``x = (th4k - ths, ws, wo)``
(crank-cycle-aligned, :func:`~bcvt_jax._model.dynamics.to_state`), or, past a
period doubling, of the two-revolution map. It is found by shooting from a
short run up from rest (Newton's method, with Broyden steps from three units
on); the eigenvalues of the map's Jacobian at the orbit (Floquet multipliers)
say whether it is stable (largest modulus below 1) (docs/model.md section 2).

With ``n`` identical units at crank phases ``2 pi i / n`` and a uniform crank
speed, the model is unchanged by a turn of ``1 / n`` revolution that hands each
unit's state to the next. A period-1 orbit with that symmetry is then the fixed
point of the map over ``1 / n`` revolution followed by the relabelling
(:func:`cycle_map`), whose n-th power is the revolution map: the search runs on
that map first, ``n`` times shorter, and on the whole revolution only where it
finds no stable orbit (an orbit that breaks the symmetry).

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
from .._model.dynamics import (
    Drive,
    Motor,
    crank_state,
    make_drive,
    rest_state,
    to_reduced,
    to_state,
    torques,
    vector_field,
)
from .._model.motor import duty_for, speed_for
from .._model.params import Params
from .solve import Options, period, solve


def with_unknown(drive, z):
    """The drive of the orbit vector ``z``: with a :class:`Motor`, the duty (it holds
    the speed) or the mean speed (it holds the duty) is ``z``'s last entry."""
    if not isinstance(drive, Motor):
        return drive
    if drive.hold == "speed":
        return eqx.tree_at(lambda d: d.duty, drive, z[-1])
    return eqx.tree_at(lambda d: d.w2, drive, z[-1])


def orbit_start(p: Params, drive, z):
    """``(drive, full state at t = 0)`` of the orbit vector ``z``."""
    d = with_unknown(drive, z)
    return d, to_state(p, d, z[:-1] if isinstance(drive, Motor) else z, 0.0)


def cycle_map(z, p: Params, drive, o: Options, forward_mode: bool = False, revolutions=1):
    """``revolutions`` crank revolutions from t = 0: ``(next orbit vector, output
    advance [rad], result)``. ``revolutions`` (may be traced) is 1, 2 or, where
    :func:`symmetric`, ``k / n`` (``n`` units): the state of unit ``i`` at the end
    is then that of unit ``i + k`` in the next orbit vector (the units relabelled
    to the crank's new position).

    The orbit vector is the reduced state (:func:`~bcvt_jax._model.dynamics.to_state`);
    with a :class:`Motor` it also holds the crank speed and, last, the unknown of
    the operating point (:func:`with_unknown`), which the map moves by the crank's
    relative miss of its ``revolutions`` turns, ``(1 + |s|) miss``: the map's fixed
    point is a periodic orbit that turns the crank exactly that far in the period
    ``2 pi revolutions / w2``."""
    drive, y0 = orbit_start(p, drive, z)
    t1 = revolutions * period(drive)
    ys, result = solve(p, drive, y0, t1, t1[None], o, forward_mode)
    y1 = ys[-1]
    z1 = _relabel(p, to_reduced(p, drive, y1, t1), revolutions)
    if isinstance(drive, Motor):
        turns = 2 * jnp.pi * revolutions
        miss = (crank_state(p, drive, t1, y1)[0] - drive.phase - turns) / turns
        z1 = jnp.concatenate([z1, z[-1:] - (1.0 + jnp.abs(z[-1:])) * miss])
    return z1, y1[2 * p.n_units], result


def symmetric(p: Params, drive):
    """True where the model is unchanged by a turn of ``1 / n`` revolution with the
    units relabelled (see the module's text): several units and a crank speed
    without ripple (the units' parameters are shared by construction)."""
    if p.n_units == 1:
        return jnp.asarray(False)
    return jnp.asarray(True) if isinstance(drive, Motor) else drive.ripple == 0


def _relabel(p: Params, z, revolutions):
    """The reduced state ``z`` with unit ``i``'s deflection and speed moved to unit
    ``i + k``, ``k = n revolutions`` (mod n): 0 for whole revolutions."""
    n = p.n_units
    if n == 1:
        return z
    k = jnp.round(revolutions * n).astype(int)
    idx = (jnp.arange(n) - k) % n
    return jnp.concatenate([z[:n][idx], z[n : 2 * n][idx], z[2 * n :]])


def floquet_matrix(p: Params, drive, z, jac, revolutions=1):
    """The Jacobian of the Poincare map whose eigenvalues are the orbit's Floquet
    multipliers, from the Jacobian ``jac`` of :func:`cycle_map` at the orbit ``z``.

    With a prescribed drive it is ``jac``. With the motor the system is autonomous
    and the section is the crank angle: ``P_x = Phi_x - xdot (d th2(T) / dx) / w2``,
    ``Phi_x`` the fixed-time map's block of ``jac`` (the unknown held), ``d th2(T)
    / dx`` from its last row, ``xdot`` the reduced state's rate at the orbit's start
    (= at its end)."""
    if not isinstance(drive, Motor):
        return jac
    d, y0 = orbit_start(p, drive, z)
    f0 = vector_field(0.0, y0, (p, d))
    _, xdot = jax.jvp(lambda y: to_reduced(p, d, y, 0.0), (y0,), (f0,))
    turns = 2 * jnp.pi * revolutions
    dth2 = -jac[-1, :-1] * turns / (1.0 + jnp.abs(z[-1]))
    return jac[:-1, :-1] - jnp.outer(xdot, dth2) / y0[-1]


def period_matrix(p: Params, drive, z, jac, span):
    """The Floquet matrix over the orbit's whole period (1 or 2 revolutions) from
    the Jacobian ``jac`` of its map over ``span`` revolutions: that map's
    :func:`floquet_matrix`, raised to the n-th power where ``span`` is ``1 / n``."""
    stab = floquet_matrix(p, drive, z, jac, span)
    if p.n_units == 1:
        return stab
    return jnp.where(span < 1, jnp.linalg.matrix_power(stab, p.n_units), stab)


def _runup_drive(p: Params, drive):
    """The prescribed drive of the run up before the search: the operating point's
    speed, or with a motor that holds its duty the motor's speed at no load."""
    if not isinstance(drive, Motor):
        return drive
    w2 = drive.w2 if drive.hold == "speed" else speed_for(p, drive.duty, 0.0)
    return make_drive(w2 * 30.0 / jnp.pi, phase=drive.phase)


def _motor_guess(p: Params, drive, run: Drive, ts, ys):
    """The motor's unknown (duty or mean speed) that balances the mean crank torque
    of the sampled run up ``ys`` at ``ts`` (last sample one revolution after the first)."""
    need = jnp.mean(jax.vmap(lambda t, y: torques(p, run, t, y).crank)(ts[:-1], ys[:-1]))
    if drive.hold == "speed":
        return duty_for(p, run.w2, need)
    return speed_for(p, drive.duty, need)


class Orbit(eqx.Module):
    """The periodic steady state at one operating point.

    Attributes:
        x: reduced state at the start of a steady crank cycle (t = 0): spring
            deflections ``th4k - ths`` [rad] (n), housing speeds [rad/s] (n),
            output speed [rad/s]; with the motor also the crank speed [rad/s] and,
            last, the duty [-] (it holds the speed) or the mean crank speed
            [rad/s] (it holds the duty).
        residual: max |map(x) - x| / (1 + |x|) at the solution [-].
        multiplier: largest modulus of the Floquet multipliers [-] (of the map
            over ``revolutions``); < 1 is a stable (settled) orbit.
        newton_steps: iterations with an exact Jacobian used.
        result: :class:`~bcvt_jax.RESULTS` (``no_orbit`` or ``solver_failed`` on failure).
        span: crank revolutions of the map ``x`` is the fixed point of (``residual``
            is that map's): the period (:attr:`revolutions`), or ``1 / n`` for a
            period-1 orbit of ``n`` units found with their symmetry (:func:`cycle_map`).
    """

    x: jnp.ndarray
    residual: jnp.ndarray
    multiplier: jnp.ndarray
    newton_steps: jnp.ndarray
    result: RESULTS
    span: jnp.ndarray

    @property
    def revolutions(self):
        """The orbit's period in crank revolutions: 1, or 2 where the period-1 orbit
        lost its stability by period doubling [-]."""
        return jnp.where(self.span > 1, 2, 1)

    @property
    def period(self):
        """1 or 2 for a stable orbit of that many revolutions, 0 where no stable
        periodic orbit was found [-]."""
        return jnp.where(~failed(self.result) & (self.multiplier < 1.0), self.revolutions, 0)


def _map_and_jacobian(x, p, drive, o, revolutions=1):
    f = lambda z: cycle_map(z, p, drive, o, True, revolutions)[0]  # noqa: E731
    fx, jac = jax.vmap(lambda v: jax.jvp(f, (x,), (v,)), out_axes=(None, 0))(jnp.eye(x.size))
    return fx, jac.T


#: From this many sprag units on, Broyden's update carries the orbit search's
#: Jacobian between exact ones: an exact Jacobian of the map costs ``2 n + 1``
#: forward-mode passes through it, a Broyden step one plain map. Below it
#: Newton's method with exact Jacobians is as fast, and the fits' and designs'
#: programs stay without the extra loop.
QUASI_NEWTON_UNITS = 3


def find_orbit(p: Params, drive: Drive, o: Options) -> tuple[Orbit, jnp.ndarray]:
    """Shooting from a run up of ``warmup_cycles`` revolutions; returns the orbit
    and the Jacobian there of the map it is the fixed point of (over
    :attr:`Orbit.span`; no gradients: see
    :func:`orbit`). Where it finds none (and nothing failed), it runs up twice as
    many revolutions more and searches once again: near a resonance the run up
    can end too far from the orbit for Newton's method (the seed unloaded at
    348 rpm: no orbit after 12 revolutions, found after 36). See :func:`_search`."""
    p, drive = jax.lax.stop_gradient((p, drive))
    n = 2 * p.n_units + 1 + 2 * isinstance(drive, Motor)

    def again(c):
        return (c[2] == 0) | ((c[2] < 2) & (c[0].result == RESULTS.no_orbit))

    def attempt(c):
        orb, _, tries, y = c
        cycles = jnp.where(tries == 0, o.warmup_cycles, 2 * o.warmup_cycles)
        new, jac, y1 = _search(p, drive, o, y, cycles)
        new = eqx.tree_at(lambda r: r.newton_steps, new, new.newton_steps + orb.newton_steps)
        return new, jac, tries + 1, y1

    none = Orbit(x=jnp.zeros(n), residual=jnp.asarray(jnp.inf), multiplier=jnp.asarray(0.0),
                 newton_steps=jnp.asarray(0), result=RESULTS.successful,
                 span=jnp.asarray(1.0))
    init = (none, jnp.zeros((n, n)), jnp.asarray(0), rest_state(p, _runup_drive(p, drive)))
    orb, jac, _, _ = jax.lax.while_loop(again, attempt, init)
    return orb, jac


def _search(p: Params, drive: Drive, o: Options, y_start, cycles):
    """One orbit search from a run up of ``cycles`` revolutions from the full state
    ``y_start``: ``(orbit, Jacobian of the map it was found on, the run up's end)``.

    The map is that over ``1 / n`` revolution with the units relabelled where the
    model is :func:`symmetric`, else the revolution's. Each outer iteration
    evaluates the map and its exact Jacobian and takes a Newton step. From
    :data:`QUASI_NEWTON_UNITS` units on, Broyden steps follow (one plain map
    each, the Jacobian updated from the step) until they
    converge or stagnate; the next outer iteration then checks the point with the
    exact Jacobian (which the orbit's stability and derivatives need) and goes on
    from there if it is not yet the orbit. The run up only needs to get near the
    orbit, so it uses loose tolerances. The map is only as smooth as the
    adaptive solver's error (~1e-5 in x at rtol 1e-7), so the search stops at
    ``newton_tol`` or once it stagnates below ``accept_tol``; the best iterate
    (of those with an exact Jacobian) is kept. ``newton_steps`` bounds the
    iterations of either kind.

    Symmetry broken: where the search on the ``1 / n`` revolution map finds no
    stable orbit, it starts again from the run up's end on the revolution's.
    Period doubling: where the period-1 orbit found has a real multiplier
    beyond -1 (``det(I + P) < 0``, ``P`` the Floquet matrix over a revolution:
    :func:`period_matrix`), the search starts again from the run up's end on the
    two-revolution map, with the period-1 orbit deflated (the Newton step divided
    by ``1 - g.dx``, ``g`` the gradient of ``log(1/|x - x1|^2 + 1)``, so that the
    search cannot return to it). Where the search that follows finds nothing, the
    first one's orbit is returned.
    """
    run = _runup_drive(p, drive)
    T = period(run)
    loose = Options(rtol=max(o.rtol, 1e-6), atol=max(o.atol, 1e-6), max_steps=o.max_steps)
    t_up = cycles * T
    ts = t_up + T * jnp.linspace(-1.0, 0.0, 33)
    ys, warmup = solve(p, run, y_start, t_up, ts, loose)
    x0 = to_reduced(p, run, ys[-1], t_up)
    if isinstance(drive, Motor):
        guess = _motor_guess(p, drive, run, ts, ys)
        w2 = run.w2 if drive.hold == "speed" else guess
        x0 = jnp.concatenate([x0, w2[None], guess[None]])
    scale = 1.0 + jnp.abs(x0)
    n = x0.size
    eye = jnp.eye(n)
    residual = lambda x, fx: jnp.max(jnp.abs(fx - x) / scale)  # noqa: E731

    def step(x, fx, b, c):
        # damped least squares: a neutral direction (multiplier 1, e.g. an output
        # coasting on saturated drag through a cycle without engagement) gets no step
        a = b - eye
        ata = a.T @ a
        dx = -jnp.linalg.solve(ata + 1e-12 * jnp.trace(ata) * eye, a.T @ (fx - x))
        # deflation of the period-1 orbit on the two-revolution map
        z = (x - c["root"]) / scale
        zz = jnp.maximum(z @ z, 1e-300)
        g = jnp.where(c["span"] > 1, -2 * z / (scale * zz * (1 + zz)), 0.0)
        den = 1.0 - g @ dx
        dx = dx / jnp.where(jnp.abs(den) < 0.05, jnp.where(den < 0, -0.05, 0.05), den)
        # damp steps much larger than the state's own size (far from the orbit)
        dx = dx * jnp.minimum(1.0, 0.5 / jnp.max(jnp.abs(dx) / scale))
        ok = jnp.all(jnp.isfinite(dx))
        # never hand a non-finite state to the solver (vmapped loops keep running)
        return jnp.where(ok, x + dx, x), dx, ok

    def stalls(res, res_prev):
        return (res < o.accept_tol) & (res > 0.3 * res_prev)

    def broyden(x, fx, jac, outer):
        """Broyden steps from ``x`` (the first Newton's, on the exact ``jac``):
        ``(best iterate, False where no step was finite, whether they stagnated
        near the orbit)``."""
        def going(c):
            x, fx, b, res, res_prev, best, i, ok = c
            return (i < o.newton_steps) & (res > o.newton_tol) & ok & ~stalls(res, res_prev)

        def body(c):
            x, fx, b, res, _, best, i, _ = c
            x1, dx, ok = step(x, fx, b, outer)
            f1 = cycle_map(x1, p, drive, o, revolutions=outer["span"])[0]
            ok = ok & jnp.all(jnp.isfinite(f1))
            b1 = b + jnp.outer(f1 - fx - b @ dx, dx) / jnp.maximum(dx @ dx, 1e-300)
            r1 = jnp.where(ok, residual(x1, f1), jnp.inf)
            best = jax.tree.map(lambda u, v: jnp.where(r1 < best[1], u, v), (x1, r1), best)
            keep = lambda new, old: jnp.where(ok, new, old)  # noqa: E731
            return keep(x1, x), keep(f1, fx), keep(b1, b), r1, res, best, i + 1, ok

        inf, true = jnp.asarray(jnp.inf), jnp.asarray(True)
        c = (x, fx, jac, residual(x, fx), inf, (x, inf), jnp.asarray(0), true)
        c = jax.lax.while_loop(going, body, c)
        (x1, r1), res, res_prev, steps = c[5], c[3], c[4], c[6]
        return x1, jnp.isfinite(r1) | (steps == 0), stalls(res, res_prev)

    def searching(c):
        return ((c["i"] < o.newton_steps) & (c["best"][1] > o.newton_tol) & ~c["bad"]
                & ~c["stalled"])

    def body(c):
        x = c["x"]
        fx, jac = _map_and_jacobian(x, p, drive, o, c["span"])
        res = residual(x, fx)
        best = jax.tree.map(lambda a, b: jnp.where(res < c["best"][1], a, b), (x, res, jac),
                            c["best"])
        # stagnation below accept_tol, from the last exact iterate or in the Broyden
        # steps that led here (``near``)
        stalled = stalls(res, c["res"]) | (c["near"] & (res < o.accept_tol))
        if p.n_units >= QUASI_NEWTON_UNITS:
            x1, ok, near = broyden(x, fx, jac, c)
        else:
            x1, _, ok = step(x, fx, jac, c)
            near = c["near"]
        c = dict(c, x=jnp.where(ok, x1, x), res=res, best=best, i=c["i"] + 1,
                 total=c["total"] + 1, bad=c["bad"] | ~ok, stalled=stalled, near=near)
        # the search on a period-1 map ended: a real multiplier beyond -1 of the
        # orbit found goes on to the two-revolution map; on the 1 / n revolution
        # map, no stable orbit found goes on to the whole revolution's
        x1, res1, jac1 = c["best"]
        whole = period_matrix(p, drive, x1, jac1, c["span"])
        ended = (c["span"] <= 1) & ~searching(c)
        found = ended & ~c["bad"] & (res1 <= o.accept_tol)
        flip = found & (jnp.linalg.det(jnp.eye(whole.shape[0]) + whole) < 0)
        if p.n_units > 1:
            stable = jnp.max(jnp.abs(jnp.linalg.eigvals(whole))) < 1.0
            broken = ended & (c["span"] < 1) & ~flip & ~(found & stable)
        else:
            broken = jnp.asarray(False)
        again = dict(c, x=x0, res=jnp.asarray(jnp.inf), best=(x0, jnp.asarray(jnp.inf), 0 * jac1),
                     i=jnp.asarray(0), stalled=jnp.asarray(False), near=jnp.asarray(False),
                     span=jnp.where(flip, 2.0, 1.0), root=x1, first=c["best"],
                     first_span=c["span"], bad=failed(warmup))
        return jax.tree.map(lambda a, b: jnp.where(flip | broken, a, b), again, c)

    none = (x0, jnp.asarray(jnp.inf), jnp.zeros((n, n)))
    false, zero = jnp.asarray(False), jnp.asarray(0)
    span0 = jnp.where(symmetric(p, drive), 1.0 / p.n_units, 1.0)
    init = dict(x=x0, res=jnp.asarray(jnp.inf), best=none, i=zero, total=zero,
                bad=failed(warmup), stalled=false, near=false, span=span0, root=x0,
                first=none, first_span=span0)
    c = jax.lax.while_loop(searching, body, init)
    # where the search that followed found nothing, the first search's orbit
    lost = ((c["span"] != span0) & (c["bad"] | ~(c["best"][1] <= o.accept_tol))
            & (c["first"][1] <= o.accept_tol))
    (x, res, jac), span = jax.tree.map(lambda a, b: jnp.where(lost, a, b),
                                       (c["first"], c["first_span"]), (c["best"], c["span"]))
    bad = c["bad"] & ~lost
    mult = jnp.max(jnp.abs(jnp.linalg.eigvals(period_matrix(p, drive, x, jac, span))))
    result = RESULTS.where(failed(warmup), RESULTS.solver_failed, RESULTS.successful)
    result = RESULTS.where(~failed(result) & (bad | ~(res <= o.accept_tol)), RESULTS.no_orbit,
                           result)
    if isinstance(drive, Motor) and drive.hold == "speed":  # the duty found must be possible
        result = RESULTS.where(~failed(result) & (x[-1] > 1.0), RESULTS.motor_saturated, result)
    orb = Orbit(x=x, residual=res, multiplier=mult, newton_steps=c["total"], result=result,
                span=span)
    return orb, jac, ys[-1]


@functools.partial(jax.custom_vjp, nondiff_argnums=(2,))
def orbit(p: Params, drive: Drive, o: Options) -> Orbit:
    """The periodic orbit, reverse-mode differentiable (implicit function theorem)."""
    return find_orbit(p, drive, o)[0]


def _orbit_fwd(p, drive, o):
    orb, jac = find_orbit(p, drive, o)
    return orb, (p, drive, orb.x, jac, orb.span)


def _orbit_bwd(o, res, ct):
    # theta_bar = map_theta^T (I - map_x)^-T x_bar
    p, drive, x, jac, span = res
    lam = jnp.linalg.solve((jnp.eye(x.size) - jac).T, ct.x)
    _, vjp = jax.vjp(lambda pp, dd: cycle_map(x, pp, dd, o, revolutions=span)[0], p, drive)
    return vjp(lam)


orbit.defvjp(_orbit_fwd, _orbit_bwd)


@functools.partial(jax.custom_jvp, nondiff_argnums=(2,))
def _orbit_state(p, drive, o: Options):
    """(x*, map Jacobian, the orbit's other fields as floats); only x* has a tangent."""
    orb, jac = find_orbit(p, drive, o)
    status = jnp.stack([orb.residual, orb.multiplier, orb.newton_steps.astype(float),
                        failed(orb.result).astype(float),
                        (orb.result == RESULTS.no_orbit).astype(float), orb.span])
    return orb.x, jac, status


@_orbit_state.defjvp
def _orbit_state_jvp(o, primals, tangents):
    p, drive = primals
    # the primal through the custom function itself, so that an outer forward-mode
    # transformation (a Jacobian of something already differentiated) sees this rule
    x, jac, status = _orbit_state(p, drive, o)
    _, dmap = jax.jvp(lambda pp, dd: cycle_map(x, pp, dd, o, True, status[5])[0], (p, drive),
                      tangents)
    dx = jnp.linalg.solve(jnp.eye(x.size) - jac, dmap)
    return (x, jac, status), (dx, jnp.zeros_like(jac), jnp.zeros_like(status))


def orbit_forward(p: Params, drive: Drive, o: Options) -> Orbit:
    """The periodic orbit, forward-mode differentiable (implicit function theorem)."""
    x, _, status = _orbit_state(p, drive, o)
    result = RESULTS.where(status[3] > 0, RESULTS.solver_failed, RESULTS.successful)
    result = RESULTS.where(status[4] > 0, RESULTS.no_orbit, result)
    return Orbit(x=x, residual=status[0], multiplier=status[1],
                 newton_steps=status[2].astype(int), result=result, span=status[5])


def settle(p: Params, drive: Drive, o: Options, forward_mode: bool = False):
    """The settled cycle: ``(orbit, full state at its start, speed ratio [-], result)``.

    The speed ratio is the output's advance over the orbit's period divided by
    the crank's (over the whole period also for a symmetric orbit found over
    ``1 / n`` of it: the shorter advance would carry the orbit's error ``n`` times
    over); reverse-mode differentiable, or forward-mode with ``forward_mode``."""
    orb = orbit_forward(p, drive, o) if forward_mode else orbit(p, drive, o)
    _, advance, result = cycle_map(orb.x, p, drive, o, forward_mode, orb.revolutions)
    result = RESULTS.where(failed(orb.result), orb.result, result)
    y0 = orbit_start(p, drive, orb.x)[1]
    return orb, y0, advance / (2 * jnp.pi * orb.revolutions), result


def map_derivatives(x, p: Params, drive: Drive, o: Options, revolutions=1,
                    along: str = "rpm"):
    """The revolution map at ``x`` with its derivatives, for continuation:
    ``(map(x), d map / d x (n, n), d map / d lambda (n), output advance [rad],
    result)``, ``lambda`` the crank speed [rev/min] (``along="rpm"``) or the brake
    torque [N m] (``"brake_torque"``); n + 1 forward-mode passes."""
    zero = jax.tree.map(jnp.zeros_like, (p, drive))
    if along == "rpm":
        d_lam = (zero[0], eqx.tree_at(lambda d: d.w2, zero[1], jnp.asarray(2 * jnp.pi / 60.0)))
    else:
        d_lam = (eqx.tree_at(lambda q: q.brake_torque, zero[0], jnp.asarray(1.0)), zero[1])

    def f(z, pp, dd):
        y, advance, result = cycle_map(z, pp, dd, o, True, revolutions)
        return (y, advance), result

    def tangent(v, dp):
        (y, adv), (dy, _), result = jax.jvp(f, (x, p, drive), (v, *dp), has_aux=True)
        return y, adv, dy, result

    basis = jnp.eye(x.size)
    y, adv, dy, result = jax.vmap(tangent, in_axes=(0, None), out_axes=(None, None, 0, None))(
        basis, zero)
    _, _, dlam, _ = tangent(jnp.zeros_like(x), d_lam)
    return y, dy.T, dlam, adv, result
