"""Model evaluations differentiated in forward mode, for least squares.

Fits and designs have few free parameters and many residuals, so their
Jacobians are cheapest column by column (``jax.jacfwd``): a handful of
tangents carried through each solve (``diffrax.ForwardMode``). The periodic
orbit's tangent comes from the implicit function theorem, as in
:mod:`._simulate` (which differentiates in reverse mode for ``jax.grad``):

    x* = map(x*, theta)  =>  dx* = (I - map_x)^-1 map_theta dtheta

These functions are jit- and vmap-safe and meant to be called inside the
least-squares residuals; failures come back as a flag, not an exception.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from .._model.dynamics import rest_state
from .._model.params import Params
from .._simulate import (
    Options,
    _cycle_map,
    _find_orbit,
    _make_trace,
    _operating_point,
    _solve,
    _to_state,
)


@functools.partial(jax.custom_jvp, nondiff_argnums=(2,))
def _orbit_state(p, drive, o: Options):
    """(x*, failed, map Jacobian at x*); only x* has a tangent."""
    orbit, jac = _find_orbit(p, drive, o)
    return orbit.x, orbit.failed, jac


@_orbit_state.defjvp
def _orbit_state_jvp(o, primals, tangents):
    p, drive = primals
    # the primal through the custom function itself, so that an outer forward-mode
    # transformation (a Jacobian of something already differentiated) sees this rule
    x, failed, jac = _orbit_state(p, drive, o)
    _, dmap = jax.jvp(lambda pp, dd: _cycle_map(x, pp, dd, o, forward_mode=True)[0],
                      (p, drive), tangents)
    dx = jnp.linalg.solve(jnp.eye(x.size) - jac, dmap)
    return (x, failed, jac), (dx, jnp.zeros_like(failed), jnp.zeros_like(jac))


def steady_ratio(p: Params, rpm, brake_torque, o: Options = Options()):
    """Steady-state speed ratio and a failure flag at one operating point."""
    pp, drive = _operating_point(p, rpm, brake_torque, {})
    x, failed, _ = _orbit_state(pp, drive, o)
    _, advance, bad = _cycle_map(x, pp, drive, o, forward_mode=True)
    return advance / (2 * jnp.pi), (failed > 0) | bad


def trace(p: Params, rpm, brake_torque, ts, *, steady: bool, o: Options = Options()):
    """Model trace at times ``ts`` [s], on the periodic orbit (``steady``; t = 0 at
    a cycle start, output angle 0 there) or from rest at t = 0; with the steady
    speed ratio (NaN from rest) and a failure flag."""
    pp, drive = _operating_point(p, rpm, brake_torque, {})
    ts = jnp.asarray(ts, dtype=float)
    if steady:
        x, failed, _ = _orbit_state(pp, drive, o)
        y0 = _to_state(pp, drive, x, 0.0)
        _, advance, bad = _cycle_map(x, pp, drive, o, forward_mode=True)
        ratio, failed = advance / (2 * jnp.pi), (failed > 0) | bad
    else:
        y0, ratio, failed = rest_state(pp, drive), jnp.nan, jnp.asarray(False)
    ys, bad = _solve(pp, drive, y0, ts[-1], ts, o, forward_mode=True)
    return _make_trace(pp, drive, ts, ys), ratio, failed | bad
