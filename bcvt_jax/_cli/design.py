"""``bcvt design``: link lengths and spring for a target torque-speed-ratio curve."""

from __future__ import annotations

import sys

from . import _common


def add_parser(sub) -> None:
    p = sub.add_parser(
        "design",
        help="optimise link lengths and spring to follow a target speed-ratio curve",
        description="Find link lengths and spring stiffness (or any free parameters) whose "
        "steady-state speed ratio follows a target table (rpm,brake_torque,speed_ratio), "
        "within the constraints of a buildable crank-rocker. Constraint limits come from the "
        "[constraints] table of --params and from --constraint NAME=VALUE.",
    )
    _common.add_params_option(p)
    p.add_argument("--target", required=True, metavar="CURVE.csv",
                   help="target table with columns rpm,brake_torque,speed_ratio")
    p.add_argument("--free", default="r1,r2,r3,r4,k_spring", metavar="NAMES",
                   help="comma-separated parameters to optimise (default r1,r2,r3,r4,k_spring); "
                   "spring_curve frees every point of a tabulated spring's torque (the start's "
                   "--params gives the table; spring_torque[i] frees point i)")
    p.add_argument("--out", required=True, metavar="DESIGN.toml",
                   help="write the design here (only on success)")
    p.add_argument("--model", choices=("dynamic", "pseudostatic"), default="dynamic",
                   help="speed-ratio model: the dynamic steady state (default) or the fast "
                   "pseudo-static one, for a first design")
    p.add_argument("--starts", type=int, default=4,
                   help="starting points (default 4), vmapped: of the curve's least squares, "
                        "and of --minimize/--maximize (the design found and perturbations of "
                        "it; the best feasible is kept)")
    p.add_argument("--max-steps", type=int, default=60,
                   help="solver steps per penalty round (default 60)")
    p.add_argument("--tolerance", type=float, default=0.02,
                   help="accepted RMS error as a fraction of the target's range (default 0.02)")
    p.add_argument("--minimize", default=None, choices=("link_force_max", "input_torque_max",
                                                        "bearing_load_max", "output_ripple"),
                   help="once the target is met, move along the family of linkages that "
                        "meet it to lower this, the curve held within --tolerance and every "
                        "constraint met (optax L-BFGS in an augmented-Lagrangian loop): "
                        "link_force_max, peak coupler force [N], or input_torque_max, peak "
                        "crank torque [N m], both pseudo-static at the largest target torque; "
                        "bearing_load_max, peak load on the crank or output bearing [N], or "
                        "output_ripple, (max - min) / mean output speed at the worst target "
                        "point [-], both over the settled cycle (--model dynamic)")
    p.add_argument("--maximize", default=None, choices=("efficiency",),
                   help="as --minimize, but raise this: efficiency, output over input energy "
                        "of the settled cycles with equal time at every target point "
                        "(sum of output powers / sum of input powers; --model dynamic)")
    p.add_argument("--weights", metavar="NAME=W,...", default=None,
                   help="instead of --minimize/--maximize, several objectives at once: lower "
                        "the weighted sum of them, each relative to its value in the plain "
                        "design and the maximised efficiency counting negatively, e.g. "
                        "link_force_max=1,input_torque_max=0.5")
    p.add_argument("--pareto", metavar="A,B", default=None,
                   help="instead of one design, the trade-off between two objectives (of "
                        "the --minimize and --maximize names, e.g. link_force_max,efficiency) "
                        "with the curve held: --designs designs from A at its best to B at "
                        "its best, written as a CSV table to --out (FRONT.csv) with a figure")
    p.add_argument("--designs", type=int, default=20, metavar="N",
                   help="designs along the --pareto front (default 20)")
    p.add_argument("--rounds", type=int, default=8,
                   help="augmented-Lagrangian rounds of --minimize/--maximize/--pareto "
                        "(default 8; it stops sooner once feasible and no longer improving)")
    p.add_argument("--inner-steps", type=int, default=40,
                   help="L-BFGS steps per round (default 40)")
    p.add_argument("--constraint", action="append", default=[], metavar="NAME=VALUE",
                   help="override a constraint limit, e.g. transmission_angle_min_deg=45")
    _common.add_figure_options(p)
    p.set_defaults(run=run, inputs=("params", "target"))


def _constraint_table(base: dict, overrides: list[str]) -> dict:
    table = dict(base)
    for item in overrides:
        name, sep, value = item.partition("=")
        _common.require(bool(sep), f"--constraint {item!r} must look like NAME=VALUE")
        try:
            table[name.strip()] = float(value)
        except ValueError:
            raise _common.BcvtError(f"--constraint {item!r}: {value!r} is not a number") from None
    return table


def run(args) -> int | None:
    import matplotlib

    matplotlib.use("Agg")

    from .. import (
        RESULTS,
        Constraints,
        design,
        design_figure,
        improve,
        objective_values,
        read_target,
        save_params,
    )
    from .._optimise.freeparams import expand_free, param_value
    from .._optimise.objectives import PSEUDOSTATIC

    start, tables = _common.read_params(args)
    constraints = Constraints.from_table(_constraint_table(tables.get("constraints", {}),
                                                           args.constraint))
    target = read_target(args.target)
    _common.require(args.starts >= 1, "--starts must be at least 1")
    _common.require(args.minimize is None or args.maximize is None,
                    "give --minimize or --maximize, not both")
    _common.require(args.rounds >= 1 and args.inner_steps >= 1,
                    "--rounds and --inner-steps must be at least 1")
    pareto = _pareto_names(args) if args.pareto else None
    weights = _weights(args) if args.weights else None
    named = pareto or list(weights or ()) or [n for n in (args.minimize, args.maximize) if n]
    dynamic = [n for n in named if n not in PSEUDOSTATIC]
    _common.require(args.model == "dynamic" or not dynamic,
                    f"{', '.join(dynamic)} comes from the settled cycle: it needs --model dynamic")
    free = list(expand_free(args.free.split(","), start))
    print(f"design: {len(free)} free parameters ({', '.join(free)}), {target.rpm.size} target "
          f"points, {args.model} model, {args.starts} starts")
    result = design(target, start, free=free, constraints=constraints, model=args.model,
                    n_starts=args.starts, max_steps=args.max_steps, tolerance=args.tolerance,
                    throw=False)
    met = bool(result.result == RESULTS.successful)
    if pareto and met:
        return _front(args, target, result.params, pareto, free, constraints)
    improved = {}
    name = args.minimize or args.maximize
    if met and weights:
        plain = result
        result = improve(target, plain.params, weights=weights, free=free,
                         constraints=constraints, model=args.model, tolerance=args.tolerance,
                         n_starts=args.starts, rounds=args.rounds, inner_steps=args.inner_steps)
        before = objective_values(plain.params, target, args.model)
        improved = {"weights": weights,
                    "objectives_of_plain_design": {n: before[n] for n in weights},
                    "objectives": {n: result.objectives[n] for n in weights}}
        for n in weights:
            b, a = before[n], result.objectives[n]
            print(f"{n}: {b:.4g} -> {a:.4g} ({100 * (a / b - 1):+.2f} %)")
        print(f"curve within {100 * result.rms_error:.2f} % of the target's range")
    elif met and name:
        plain = result
        result = improve(target, plain.params, **{"maximize" if args.maximize else "minimize":
                                                  name}, free=free, constraints=constraints,
                         model=args.model, tolerance=args.tolerance, n_starts=args.starts,
                         rounds=args.rounds, inner_steps=args.inner_steps)
        before = objective_values(plain.params, target, args.model)[name]
        after = result.objectives[name]
        key = "maximized" if args.maximize else "minimized"
        improved = {key: name, "objective_of_plain_design": before, "objective": after}
        print(f"{name}: {before:.4g} -> {after:.4g} ({100 * (after / before - 1):+.2f} %), "
              f"curve within {100 * result.rms_error:.2f} % of the target's range")
    summary = {
        "target": str(args.target), "model": args.model, "free": free,
        "rms_error_of_range": result.rms_error, "steps": result.steps,
        "binding_constraints": list(result.binding), "feasible": met, **improved,
    }
    if result.dimension_tolerance:
        summary["dimension_tolerance"] = dict(result.dimension_tolerance)
    if not met:  # the best design found, to look at: marked so that no one builds it unread
        summary["infeasible"] = result.shortfall(args.tolerance)
        summary["violated_constraints"] = [k for k, v in result.margins.items() if v < 0]
    save_params(args.out, result.params, design=summary,
                constraints=constraints.__dict__)
    for name in free:
        print(f"  {name:>12} = {float(param_value(result.params, name)):.6g}"
              f"   (start {float(param_value(start, name)):.6g})")
    print(f"RMS error {100 * result.rms_error:.2f} % of the target's range; binding: "
          f"{', '.join(result.binding) or 'none'}; {result.steps} iterations")
    if met and result.dimension_tolerance:
        rel = {k: v / float(param_value(result.params, k))
               for k, v in result.dimension_tolerance.items()}
        print("tolerances (each value alone, to stay within --tolerance; tightest first):")
        for k in sorted(rel, key=rel.get):
            unit = ("mm" if k in ("r1", "r2", "r3", "r4") else "N m/rad" if k == "k_spring"
                    else "N m" if k.startswith("spring_torque") else "")
            v = result.dimension_tolerance[k] * (1e3 if unit == "mm" else 1.0)
            print(f"  {k:>12} ± {v:.3g} {unit} ({100 * rel[k]:.2g} %)")
    print(f"wrote {args.out}" + ("" if met else " (the best design found, marked infeasible)"))
    fig_path = _common.figure_path(args)
    if fig_path:
        curve = _curve(result.params, target, args.model)
        _common.save_figure(design_figure(target, result.achieved, result.params, start,
                                          curve=curve), fig_path)
        print(f"wrote {fig_path}")
    if not met:
        print(f"bcvt: error: {result.shortfall(args.tolerance)}; the best design found is in "
              f"{args.out}, marked infeasible", file=sys.stderr)
        return 3
    return None


def _curve(p, target, model: str, n: int = 25):
    """The design's speed ratio over the target's torque range, per target rpm."""
    import numpy as np

    from .. import pseudostatic_speed_ratio, steady_speed_ratio

    rpm = np.unique(np.asarray(target.rpm))
    t = np.asarray(target.brake_torque)
    torque = np.linspace(t.min(), t.max(), n)
    rr, tt = (a.reshape(-1) for a in np.meshgrid(rpm, torque, indexing="ij"))
    if model == "pseudostatic":
        ratio = np.asarray(pseudostatic_speed_ratio(p, tt))
    else:  # a point that fails leaves a gap in the curve, not the figure
        ratio = np.asarray(steady_speed_ratio(p, rr, tt, throw=False))
    return rr, tt, ratio


def _weights(args) -> dict[str, float]:
    """``--weights NAME=W,...`` as ``{name: weight}``; alone, weights > 0, known names."""
    from .. import OBJECTIVES

    _common.require(args.minimize is None and args.maximize is None and args.pareto is None,
                    "give --weights or one of --minimize, --maximize, --pareto")
    out = {}
    for item in args.weights.split(","):
        name, _, value = item.partition("=")
        name = name.strip()
        _common.require(name in OBJECTIVES, f"--weights: unknown objective {name!r} (known: "
                        f"{', '.join(OBJECTIVES)})")
        try:
            w = float(value) if value.strip() else 1.0
        except ValueError:
            w = float("nan")
        _common.require(w > 0 and w != float("inf"),
                        f"--weights: {item!r} needs a positive weight, like {name}=1")
        out[name] = w
    return out


def _pareto_names(args) -> tuple[str, str]:
    from .. import OBJECTIVES

    names = tuple(n.strip() for n in args.pareto.split(",") if n.strip())
    _common.require(len(names) == 2 and names[0] != names[1] and all(
        n in OBJECTIVES for n in names), f"--pareto needs two different objectives of "
        f"{', '.join(OBJECTIVES)}, like link_force_max,efficiency; got {args.pareto!r}")
    _common.require(3 <= args.designs <= 200, "--designs must be 3 .. 200")
    _common.require(str(args.out).endswith(".csv"), "--pareto writes a table: give --out "
                    "FRONT.csv")
    _common.require(args.minimize is None and args.maximize is None,
                    "give --pareto or --minimize/--maximize, not both")
    return names


def _front(args, target, plain, names, free, constraints) -> None:
    import time

    import numpy as np

    from .. import pareto_figure, pareto_front
    from .._optimise.freeparams import param_value

    print(f"pareto: {args.designs} designs between {names[0]} and {names[1]} at their best")
    t0 = time.perf_counter()
    front = pareto_front(target, plain, names, n_designs=args.designs, free=free,
                         constraints=constraints, model=args.model, tolerance=args.tolerance,
                         rounds=args.rounds, inner_steps=args.inner_steps)
    header = ["design", *names, "rms_error_of_range", *free]
    rows = [[k, *(r.objectives[n] for n in names), r.rms_error,
             *(float(param_value(r.params, n)) for n in free)] for k, r in enumerate(front)]
    _common.write_csv(args.out, header, np.array(rows))
    print(f"{len(front)} designs on the front in {time.perf_counter() - t0:.1f} s; {names[0]} "
          f"{min(r[1] for r in rows):.4g} .. {max(r[1] for r in rows):.4g}, {names[1]} "
          f"{min(r[2] for r in rows):.4g} .. {max(r[2] for r in rows):.4g}")
    print(f"wrote {args.out}")
    fig_path = _common.figure_path(args)
    if fig_path:
        _common.save_figure(pareto_figure(front, names), fig_path)
        print(f"wrote {fig_path}")
