"""Benchmark (not a test): the curve-only design problem solved two ways, side by
side in one process, to say which optimiser the CLI uses when.

The problem is `bcvt design`'s: the pseudo-static speed ratio of a known design
(crank +20 %, spring +30 %) at six torques as the target, five free values
(r1..r4, k_spring) from the seed, with the constraint penalties of the first
penalty round. It is least squares, so

* Levenberg-Marquardt (``bcvt_jax._optimise.lsq``, what `bcvt design` uses), one
  start, stopping as `bcvt design` does once the loss is that of the target met to
  0.01 % of its range, against
* optax L-BFGS with a zoom line search on half the sum of squares (what
  `bcvt design --minimize` uses for objectives that are not least squares).

Reported: iterations, model evaluations (L-BFGS's line search evaluates more
than once per iteration), wall time warm (the second of two runs) and the
result's RMS error of the target's range.

Run: ``PYTHONPATH=. python benchmarks/bench_design_optimisers.py``
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import optax

import bcvt_jax as bcvt
from bcvt_jax._optimise.design import DEFAULT_FREE, Constraints, _Problem, _residuals_and_ratio
from bcvt_jax._optimise.freeparams import free_set
from bcvt_jax._optimise.lsq import least_squares

SEED = bcvt.Params()
KNOWN = SEED.replace(r2=0.032 * 1.2, k_spring=24.07 * 1.3)
TORQUE = jnp.array([0.0, 1.0, 2.5, 4.0, 5.0, 7.0])
TARGET = bcvt.Target(rpm=jnp.full(6, 60.0), brake_torque=TORQUE,
                     speed_ratio=bcvt.pseudostatic_speed_ratio(KNOWN, TORQUE))


def problem():
    c = Constraints()
    fs = free_set(DEFAULT_FREE, SEED, c.bounds())
    span = float(jnp.ptp(TARGET.speed_ratio))
    return fs, _Problem(fs=fs, start=SEED, target=TARGET, y_start=fs.to_y(SEED),
                        weight=jnp.asarray(1e2), scale=jnp.asarray(span), constraints=c,
                        model="pseudostatic")


def rms_of_range(fs, y):
    got = bcvt.pseudostatic_speed_ratio(fs.to_params(SEED, y), TORQUE)
    return float(jnp.sqrt(jnp.mean((got - TARGET.speed_ratio) ** 2)) / jnp.ptp(TARGET.speed_ratio))


def run_lm(fs, pb):
    res = least_squares(_residuals_and_ratio, fs.to_y(SEED)[None], pb, max_steps=200,
                        has_aux=True, progress=False, stop_loss=0.5 * 1e-4**2)
    return res.y, res.iterations, res.iterations + 1


def run_lbfgs(fs, pb, max_steps=500):
    loss = jax.jit(lambda y: 0.5 * jnp.sum(_residuals_and_ratio(y, pb)[0] ** 2))
    opt = optax.lbfgs()
    value_and_grad = optax.value_and_grad_from_state(loss)

    @jax.jit
    def step(y, state):
        value, grad = value_and_grad(y, state=state)
        updates, state = opt.update(grad, state, y, value=value, grad=grad, value_fn=loss)
        return optax.apply_updates(y, updates), state, value

    y = fs.to_y(SEED)
    state = opt.init(y)
    evaluations = 0
    for it in range(1, max_steps + 1):
        y, state, value = step(y, state)
        info = optax.tree_utils.tree_get(state, "info")
        evaluations += 1 + int(info.num_linesearch_steps) if info is not None else 1
        if rms_of_range(fs, y) < 1e-4:  # the curve met to 0.01 % of its range, as for LM
            return y, it, evaluations
    return y, max_steps, evaluations


def main() -> None:
    fs, pb = problem()
    rows = []
    for name, solver in (("Levenberg-Marquardt (bcvt design)", run_lm),
                         ("optax L-BFGS + zoom line search", run_lbfgs)):
        solver(fs, pb)  # compile
        t0 = time.perf_counter()
        y, iterations, evaluations = solver(fs, pb)
        rows.append((name, iterations, evaluations, time.perf_counter() - t0,
                     rms_of_range(fs, y)))
    print(f"{'optimiser':<36}{'iterations':>11}{'evaluations':>13}{'warm [s]':>10}"
          f"{'RMS of range':>14}")
    for name, it, ev, t, rms in rows:
        print(f"{name:<36}{it:>11}{ev:>13}{t:>10.3f}{100 * rms:>13.4f}%")
    print("(each evaluation: residuals and, for LM, their Jacobian by "
          "forward mode; for L-BFGS the loss and its gradient)")


if __name__ == "__main__":
    main()
