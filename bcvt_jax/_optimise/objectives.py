"""Design beyond the curve: among the linkages that meet a target, the one that
serves the machine best.

A torque-speed-ratio curve fixes the transmission's swing and spring, not its
proportions: a whole family of linkages meets it. :func:`improve` moves along
that family from a design that meets the target, lowering (or, for
:data:`MAXIMISED`, raising) a chosen quantity (:data:`OBJECTIVES`) while the
curve stays within its tolerance and every constraint of
:func:`~bcvt_jax.constraint_margins` holds (with the dynamic model and a base, the
housings also stay off its travel stops, read from the settled cycles).

Two kinds of objective. The pseudo-static ones (:data:`PSEUDOSTATIC`) are the
design constraints' loads in closed form, at the largest target torque. The
dynamic ones are read from the settled cycle at every target point
(:func:`settled_cycles`): efficiency, bearing loads and output-speed ripple come
from inertia, damping and clutch slip, which the pseudo-static model leaves out
(with one unit its bearing load is the link force, and it has no output inertia
to smooth the ripple). They need the dynamic model, and are differentiated in
forward mode (implicit-function tangents of the orbit, one per free value).

It is not least squares, so it is solved with optax: an augmented-Lagrangian
loop (Powell-Hestenes-Rockafellar, for inequality constraints ``g >= 0``) around
L-BFGS with a zoom line search, in the free set's unbounded coordinates (bounds
hold by the transform), from one or several starts at once (vmapped, and split
over every device as a sweep's designs are, :func:`~bcvt_jax.device_mesh`). Each
inner solve is one jitted ``lax`` loop.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

from .._errors import RESULTS, FitError, failed
from .._model.dynamics import base_gap, to_state
from .._model.kinematics import fourbar
from .._model.params import Params
from .._model.pseudostatic import torque_demand
from .._simulate import bearing_loads
from .._solve.orbit import orbit_forward
from .._solve.solve import Options, operating_point, period, run_cycle
from .._sweep import device_mesh
from .design import (
    DEFAULT_FREE,
    Constraints,
    DesignResult,
    Target,
    _result,
    _target_scale,
    constraint_margins,
    model_speed_ratio,
    simulable,
)
from .freeparams import free_set

#: Samples of a settled cycle, as :func:`~bcvt_jax.simulate`'s default
#: ``samples_per_cycle`` (so that the powers and loads are the same numbers).
CYCLE_SAMPLES = 360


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


class Cycles(eqx.Module):
    """The settled cycle at each target point, shape (n,) each; NaN where the
    point failed or the linkage is not a crank-rocker.

    Attributes:
        speed_ratio: output / crank rotation over the cycle [-].
        input_power, output_power: mean power into the crank and into the load
            [W] (as :class:`~bcvt_jax.Simulation`'s).
        lost_power: mean power dissipated in spring damping, clutch slip and
            bearing drag [W] (``input_power - output_power`` over the orbit).
        bearing_load: peak radial load on the crank bearing O2 or the output-axis
            bearing O4, whichever is larger, over the cycle [N].
        output_ripple: the output speed's swing over the cycle, (max - min) /
            mean [-].
        base_margin: the housings' least distance to the base's travel stops
            over the cycle [rad] (negative: pressed past a stop; as
            :class:`~bcvt_jax.Simulation`'s).
    """

    speed_ratio: jnp.ndarray
    input_power: jnp.ndarray
    output_power: jnp.ndarray
    lost_power: jnp.ndarray
    bearing_load: jnp.ndarray
    output_ripple: jnp.ndarray
    base_margin: jnp.ndarray


def settled_cycles(p: Params, target: Target, options: Options = Options()) -> Cycles:
    """The dynamic model's settled cycle at every target point (one vmapped solve,
    :data:`CYCLE_SAMPLES` samples), forward-mode differentiable."""
    safe, ok = simulable(p)

    def one(rpm, torque):
        q, drive = operating_point(safe, rpm, torque)
        orb = orbit_forward(q, drive, options)
        tc = jnp.linspace(0.0, orb.revolutions * period(drive), CYCLE_SAMPLES + 1)
        cyc, powers, result = run_cycle(q, drive, to_state(q, drive, orb.x, 0.0), tc, options,
                                        forward_mode=True)
        wo = cyc.wo[:-1]
        o2, o4, _ = bearing_loads(q, cyc)
        out = Cycles(
            speed_ratio=cyc.tho[-1] / (2 * jnp.pi * orb.revolutions),
            input_power=powers.input, output_power=powers.output, lost_power=powers.lost,
            bearing_load=jnp.maximum(jnp.max(o2), jnp.max(o4)),
            output_ripple=(jnp.max(wo) - jnp.min(wo)) / jnp.mean(wo),
            base_margin=jnp.min(base_gap(q, cyc.ths[:-1])),
        )
        bad = failed(orb.result) | failed(result) | ~ok
        return jax.tree.map(lambda v: jnp.where(bad, jnp.nan, v), out)

    return jax.vmap(one)(target.rpm, target.brake_torque)


def efficiency(p: Params, target: Target, cycles: Cycles | None = None):
    """Efficiency [-] of a duty cycle spending equal time at every target point:
    the settled cycles' output energy over their input energy, the latter as the
    output's plus the dissipated (bearing drag, spring damping, clutch slip; equal
    over an orbit), ``sum P_out / sum (P_out + P_lost)``. Its derivative is then
    the losses', not a small difference of the two powers' derivatives, in which
    their errors would count a thousandfold. ``cycles``: :func:`settled_cycles` of
    ``p``, when the caller has them."""
    c = settled_cycles(p, target) if cycles is None else cycles
    out = jnp.sum(c.output_power)
    return out / (out + jnp.sum(c.lost_power))


def bearing_load_max(p: Params, target: Target, cycles: Cycles | None = None):
    """Peak radial bearing load [N] (crank bearing O2 or output-axis bearing O4)
    over the settled cycles of every target point, inertia and the spring's
    overshoot included."""
    c = settled_cycles(p, target) if cycles is None else cycles
    return jnp.max(c.bearing_load)


def output_ripple(p: Params, target: Target, cycles: Cycles | None = None):
    """Output-speed ripple [-]: ``(max - min) / mean`` of the output speed over the
    settled cycle, at the worst target point (with several units their strokes
    overlap and the output inertia smooths what is left)."""
    c = settled_cycles(p, target) if cycles is None else cycles
    return jnp.max(c.output_ripple)


#: What :func:`improve` can lower or raise, by name: ``f(params, target)`` (the
#: dynamic ones also take ``cycles``, :func:`settled_cycles` of ``params``).
OBJECTIVES = {"link_force_max": link_force_max, "input_torque_max": input_torque_max,
              "bearing_load_max": bearing_load_max, "output_ripple": output_ripple,
              "efficiency": efficiency}
#: The margin of the base's travel stops among a design's constraints (dynamic model,
#: ``base_stiffness > 0``): the least distance of a housing to a stop over every target
#: point's settled cycle, over ``base_clearance``.
BASE_MARGIN = "housings off the base's travel stops"
#: Objectives the pseudo-static model gives; the others need the dynamic model.
PSEUDOSTATIC = ("link_force_max", "input_torque_max")
#: Objectives that are raised, not lowered.
MAXIMISED = ("efficiency",)
#: Each objective's unit, for tables and figures.
UNITS = {"link_force_max": "N", "input_torque_max": "N m", "bearing_load_max": "N",
         "output_ripple": "-", "efficiency": "-"}


def _values(p: Params, target: Target, cycles: Cycles | None) -> dict:
    """Every objective available (the dynamic ones only with ``cycles``)."""
    return {n: f(p, target) if n in PSEUDOSTATIC else f(p, target, cycles)
            for n, f in OBJECTIVES.items() if n in PSEUDOSTATIC or cycles is not None}


@functools.partial(jax.jit, static_argnames=("model", "options"))
def _values_program(p, target, model, options):
    cycles = settled_cycles(p, target, options) if model == "dynamic" else None
    return _values(p, target, cycles)


def objective_values(p: Params, target: Target, model: str = "dynamic",
                     options: Options = Options()) -> dict[str, float]:
    """The value of every objective ``model`` gives for design ``p`` (the
    pseudo-static model: those of :data:`PSEUDOSTATIC`), by name."""
    return {k: float(v) for k, v in _values_program(p, target, model, options).items()}


def _forward_gradient(fn):
    """``fn(y, *args)`` (a scalar) with its gradient in ``y`` computed in forward
    mode, one tangent per free value, for solvers that ask ``jax.grad`` (the
    dynamic model's solves are differentiated forward); ``args`` get none."""

    @jax.custom_vjp
    def f(y, *args):
        return fn(y, *args)

    def fwd(y, *args):
        grad, value = jax.jacfwd(lambda v: (fn(v, *args),) * 2, has_aux=True)(y)
        return value, (grad, args)

    def bwd(res, ct):
        grad, args = res
        return (ct * grad, *jax.tree.map(jnp.zeros_like, args))

    f.defvjp(fwd, bwd)
    return f


def improve(
    target: Target,
    start: Params,
    *,
    minimize: str | None = None,
    maximize: str | None = None,
    weights: Mapping[str, float] | None = None,
    limits: dict[str, float] | None = None,
    free: Sequence[str] = DEFAULT_FREE,
    constraints: Constraints = Constraints(),
    model: str = "pseudostatic",
    tolerance: float = 0.02,
    n_starts: int = 1,
    seed: int = 0,
    rounds: int = 8,
    inner_steps: int = 40,
    options: Options = Options(),
    progress: bool = True,
) -> DesignResult:
    """Lower ``OBJECTIVES[minimize]`` (or raise ``OBJECTIVES[maximize]``, one of
    :data:`MAXIMISED`) from ``start`` (a design that meets ``target``, e.g. from
    :func:`~bcvt_jax.design`) with the curve held within ``tolerance`` (RMS,
    fraction of the target's range), every constraint met (those of
    :func:`~bcvt_jax.constraint_margins`, and with the dynamic model and a base,
    ``base_stiffness > 0``, every housing off the base's travel stops at every target
    point: :data:`BASE_MARGIN`) and each objective named
    in ``limits`` on the right side of its value there (at most, or for a
    maximised one at least).

    ``n_starts``: ``start`` and ``n_starts - 1`` normal perturbations of it (0.3 in
    the free set's coordinates, ``seed``), solved together (vmapped, split over every
    device); the best feasible one is returned. ``weights`` (instead of one objective): several at
    once, ``{name: weight > 0}``; their weighted sum is lowered, each objective
    relative to its value at ``start`` and a maximised one counting negatively (so
    ``{"link_force_max": 1, "efficiency": 1}`` trades a 1 % lower force for a 1 %
    lower efficiency). ``options``: the dynamic model's solver settings.
    Returns the design as :func:`~bcvt_jax.design` does, with its objectives'
    values; raises :class:`~bcvt_jax.FitError` when the result breaks the curve or
    a constraint.
    """
    if sum(x is not None for x in (minimize, maximize, weights)) != 1:
        raise FitError("give one objective: minimize=NAME, maximize=NAME or weights={NAME: W}")
    if weights is None:
        name = minimize if maximize is None else maximize
        if name in OBJECTIVES and (name in MAXIMISED) != (maximize is not None):
            raise FitError(f"{name!r} is {'maximised' if name in MAXIMISED else 'minimised'}: "
                           f"pass {'maximize' if name in MAXIMISED else 'minimize'}={name!r}")
        weights = {name: 1.0}
    bad = [n for n, w in weights.items() if not (np.isfinite(w) and w > 0)]
    if bad or not weights:
        raise FitError(f"objective weights must be positive numbers, got {dict(weights)}")
    if n_starts < 1:
        raise FitError("n_starts must be at least 1")
    limits = dict(limits or {})
    solve = _Improver(target, start, tuple((n, float(w)) for n, w in weights.items()),
                      tuple(limits), tuple(free), constraints, model, tolerance, rounds,
                      inner_steps, options)
    return solve(solve.fs.starts(start, n_starts, seed, spread=0.3), limits, progress)


def pareto_front(target: Target, start: Params, objectives: tuple[str, str], *,
                 n_designs: int = 20, free: Sequence[str] = DEFAULT_FREE,
                 constraints: Constraints = Constraints(), model: str = "pseudostatic",
                 tolerance: float = 0.02, rounds: int = 8, inner_steps: int = 40,
                 options: Options = Options(), progress: bool = True) -> list[DesignResult]:
    """Designs along the trade-off between two objectives with the curve held: the
    first objective at its best (least, or most for :data:`MAXIMISED`), then at its
    best under ``n_designs - 2`` evenly spaced limits on the second, then the second
    at its best. Each starts from its neighbour, and all but the last share one
    compiled solve (the first is the limited problem with no limit)."""
    a, b = objectives
    sense = lambda n: {"maximize" if n in MAXIMISED else "minimize": n}  # noqa: E731
    solve = _Improver(target, start, ((a, 1.0),), (b,), tuple(free), constraints, model,
                      tolerance, rounds, inner_steps, options)
    y0 = solve.fs.to_y(start)[None]
    end_a = solve(y0, {b: np.inf}, False)
    end_b = improve(target, start, **sense(b), free=free, constraints=constraints,
                    model=model, tolerance=tolerance, rounds=rounds, inner_steps=inner_steps,
                    options=options, progress=False)
    front, y = [end_a], solve.fs.to_y(end_a.params)
    limits = np.linspace(end_a.objectives[b], end_b.objectives[b], n_designs)[1:-1]
    for k, limit in enumerate(limits, start=2):
        r = solve(y[None], {b: float(limit)}, False, throw=False)
        if progress:
            side = ">=" if b in MAXIMISED else "<="
            print(f"pareto: design {k}/{n_designs}: {b} {side} {limit:.4g}: {a} "
                  f"{r.objectives[a]:.4g}", flush=True)
        if bool(r.result == RESULTS.successful):
            front.append(r)
            y = solve.fs.to_y(r.params)
    return front + [end_b]


class _Improver:
    """The augmented-Lagrangian solve of one problem, compiled once and run from any
    starts with any limits (see :func:`improve`)."""

    def __init__(self, target, start, terms, limited, free, constraints, model,
                 tolerance, rounds, inner_steps, options):
        import optax

        names = (*(n for n, _ in terms), *limited)
        for name in names:
            if name not in OBJECTIVES:
                raise FitError(f"unknown objective {name!r} (known: {', '.join(OBJECTIVES)})")
            if model != "dynamic" and name not in PSEUDOSTATIC:
                raise FitError(f"objective {name!r} comes from the settled cycle: it needs "
                               "the dynamic model")
        self.target, self.start, self.terms, self.limited = target, start, terms, limited
        self.names = names
        self.constraints, self.model, self.tolerance = constraints, model, tolerance
        self.rounds, self.inner_steps = rounds, inner_steps
        self.fs = fs = free_set(free, start, constraints.bounds())
        # the base's travel stops: a constraint where the model has them (dynamic, a base)
        base = model == "dynamic" and float(start.base_stiffness) > 0
        self.scale = scale = _target_scale(target)
        # +1 lowers, -1 raises; a limit holds where sign * (limit - value) >= 0
        sign = jnp.asarray([-1.0 if n in MAXIMISED else 1.0 for n in names])
        m = len(terms)
        weight = jnp.asarray([w for _, w in terms]) / sum(w for _, w in terms)

        def parts(y, caps, ref):
            """(objective, constraints g >= 0, achieved ratios, every objective's value,
            the dynamic constraints' margins); the objective (the weighted sum of its
            terms) and the limits relative to ``ref``, their values at the start."""
            p = fs.to_params(start, y)
            if model == "dynamic":
                cycles = settled_cycles(p, target, options)
                achieved = cycles.speed_ratio
            else:
                cycles, achieved = None, model_speed_ratio(p, target, model)
            values = _values(p, target, cycles)
            v = jnp.stack([values[n] for n in names])
            rms = jnp.sqrt(jnp.mean((achieved - target.speed_ratio) ** 2)) / scale
            # aim inside each limit, so that the result holds it, not just touches it
            g = [jnp.atleast_1d(0.95 - rms / tolerance)]
            g.append(jnp.stack(list(constraint_margins(p, target, constraints).values())) - 1e-3)
            g.append(jnp.where(jnp.isinf(caps), 1.0, sign[m:] * (caps - v[m:]) / ref[m:]))
            dyn = {}
            if base:  # every target point's housings off the stops, relative to the clearance
                at = cycles.base_margin / p.base_clearance
                dyn[BASE_MARGIN] = jnp.min(at)
                g.append(at - 1e-3)
            f = jnp.sum(weight * sign[:m] * v[:m] / ref[:m])
            return f, jnp.concatenate(g), achieved, values, dyn

        def lagrangian(y, caps, ref, lam, rho):
            f, g = parts(y, caps, ref)[:2]
            return f + jnp.sum(jnp.maximum(0.0, lam - rho * g) ** 2 - lam**2) / (2 * rho)

        if model == "dynamic":
            lagrangian = _forward_gradient(lagrangian)
            # each trial settles every target point, and the solver's error (rtol) puts a
            # floor under the decrease a line search can see: fewer trials per step
            opt = optax.lbfgs(linesearch=optax.scale_by_zoom_linesearch(
                max_linesearch_steps=6, initial_guess_strategy="one"))
        else:
            opt = optax.lbfgs()

        def inner(y, caps, ref, lam, rho):
            """L-BFGS for ``inner_steps`` steps, or until the gradient's norm is below
            1e-6 (the objective is 1 at the start). A step that raised the Lagrangian,
            or made it not finite, is undone and ends the loop (on the nearly flat
            efficiency objective one went to a non-Grashof linkage, likely a line search
            that ran out of trials); the step taken from there is kept if it came back
            below the best."""
            fn = lambda v: lagrangian(v, caps, ref, lam, rho)  # noqa: E731
            value_and_grad = optax.value_and_grad_from_state(fn)

            def step(carry):
                i, y, state, _, best, _ = carry
                value, grad = value_and_grad(y, state=state)
                worse = ~(value <= best[1])  # also where it is not finite
                updates, state = opt.update(grad, state, y, value=value, grad=grad,
                                            value_fn=fn)
                best = jax.tree.map(lambda a, b: jnp.where(worse, a, b), best, (y, value))
                return i + 1, optax.apply_updates(y, updates), state, jnp.linalg.norm(grad), \
                    best, worse

            going = lambda c: (c[0] < inner_steps) & (c[3] > 1e-6) & ~c[5]  # noqa: E731
            init = (0, y, opt.init(y), jnp.inf, (y, jnp.asarray(jnp.inf)), jnp.asarray(False))
            _, y, state, _, (y_best, v_best), _ = jax.lax.while_loop(going, step, init)
            # the last step's value, from its line search
            last = optax.tree_utils.tree_get(state, "value")
            return jnp.where(last <= v_best, y, y_best)

        def evaluate(y, caps, ref):
            """``parts`` and d(achieved)/dy (forward mode, for the tolerances)."""
            def both(v):
                out = parts(v, caps, ref)
                return out[2], out

            d_achieved, out = jax.jacfwd(both, has_aux=True)(y)
            return out, d_achieved

        mesh = device_mesh()
        self.n_devices = mesh.devices.size
        self.inner = _over_starts(inner, (0, None, None, 0, 0), mesh)
        self.evaluate = _over_starts(evaluate, (0, None, None), mesh)

    def describe(self) -> str:
        """What is lowered or raised, for progress lines."""
        if len(self.terms) == 1:
            name = self.terms[0][0]
            return f"{'maximize' if name in MAXIMISED else 'minimize'} {name}"
        return "weighted " + " ".join(f"{'-' if n in MAXIMISED else '+'}{w:g} {n}"
                                      for n, w in self.terms)

    def __call__(self, y, limits: dict, progress: bool, throw: bool = True) -> DesignResult:
        """Solve from the starts ``y`` (shape (n_starts, n_free)); the best feasible."""
        k = len(y)
        # as many rows as a multiple of the device count: the first start repeated
        pad = -k % self.n_devices
        y = jnp.asarray(np.concatenate([y, np.repeat(np.asarray(y)[:1], pad, axis=0)]), float)
        caps = jnp.asarray([limits[n] for n in self.limited], float)
        ones = jnp.ones(len(self.names))
        (_, g, _, values, _), _ = self.evaluate(y[:self.n_devices], caps, ones)
        # the start's values, as positive scales (a limit's scale: its limit, if given)
        ref = np.abs([float(values[n][0]) for n in self.names])
        ref = jnp.asarray(np.where(ref > 0, ref, 1.0))
        lam = jnp.zeros((k + pad, g.shape[1]))
        rho = np.full(k + pad, 10.0)
        worst, last = np.full(k + pad, np.inf), np.full(k + pad, np.inf)
        for r in range(self.rounds):
            y = self.inner(y, caps, ref, lam, jnp.asarray(rho))
            (f, g, achieved, values, dyn), d_achieved = self.evaluate(y, caps, ref)
            f, g = np.asarray(f), np.asarray(g)
            lam = jnp.maximum(0.0, lam - jnp.asarray(rho)[:, None] * g)
            violation = np.max(np.maximum(0.0, -g), axis=1)
            violation = np.where(np.isfinite(violation), violation, np.inf)
            best = _best(f[:k], violation[:k])
            if progress:
                score = abs if len(self.terms) == 1 else float  # a weighted sum may be < 0
                print(f"improve ({self.describe()}, {k} start{'s' * (k > 1)}): "
                      f"round {r + 1}  objective {score(f[best]):.4f} of the start's  "
                      f"worst violation {violation[best]:.2e}", flush=True)
            rho = np.where(violation > 0.25 * worst, 4.0 * rho, rho)
            worst = np.minimum(worst, violation)
            if np.all(((violation == 0.0) & (np.abs(last - f) < 1e-4))[:k]):  # feasible, settled
                break
            last = f
        pick = lambda a: jax.tree.map(lambda v: v[best], a)  # noqa: E731
        result = _result(self.fs, self.start, self.target, self.constraints, y[best],
                         achieved[best], k * (r + 1) * self.inner_steps, self.scale,
                         self.tolerance, throw, d_achieved[best],
                         {n: float(v) for n, v in pick(values).items()},
                         {n: float(v) for n, v in pick(dyn).items()})
        return result


def _over_starts(fn, in_axes, mesh):
    """``fn`` vmapped over the starts (the arguments of ``in_axes`` 0) and jitted; over
    several devices the starts are split between them, as a sweep's designs, and the
    other arguments replicated. On one device it takes no shardings: with them the
    efficiency design of the tests ran 1.7x longer, side by side with plain ``jit``."""
    batched = jax.vmap(fn, in_axes=in_axes)
    if mesh.devices.size == 1:
        return jax.jit(batched)
    split = NamedSharding(mesh, PartitionSpec(*mesh.axis_names))
    same = NamedSharding(mesh, PartitionSpec())
    return jax.jit(batched, in_shardings=tuple(same if a is None else split for a in in_axes),
                   out_shardings=split)


def _best(f, violation) -> int:
    """The start with the best objective among the feasible, else the least violation."""
    feasible = violation == 0.0
    if feasible.any():
        return int(np.argmin(np.where(feasible, f, np.inf)))
    return int(np.argmin(violation))
