"""Objectives from the dynamic model's settled cycle: efficiency, bearing load and
output ripple, their forward-mode gradients, and a design that raises efficiency."""

import closed_forms as cf
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import bcvt_jax as bcvt
from bcvt_jax import Options
from bcvt_jax._optimise.design import Constraints, Target, model_speed_ratio
from bcvt_jax._optimise.freeparams import free_set
from bcvt_jax._optimise.objectives import (
    BASE_MARGIN,
    bearing_load_max,
    efficiency,
    output_ripple,
    settled_cycles,
)

SEED = bcvt.Params()
KNOWN = SEED.replace(r2=0.032 * 1.2, k_spring=24.07 * 1.3)


def _points(rpm, torque):
    return Target(rpm=jnp.asarray(rpm, float), brake_torque=jnp.asarray(torque, float),
                  speed_ratio=jnp.zeros(len(rpm)))


@pytest.mark.slow
@pytest.mark.parametrize("units", [1, 2])
def test_gradients_of_the_cycle_objectives_match_central_differences(units):
    """Forward-mode derivatives (implicit-function tangents of the orbit, then the
    cycle) of efficiency, peak bearing load and output ripple in three free values
    against central differences combined by Richardson extrapolation, tight solver
    tolerances, at 300 rpm 5 N m. With two units only the efficiency is held: the
    peaks are maxima over the cycle's samples, and the clutches' microsecond
    engagements fall between them (measured 4.8e-3 and 1.1e-3)."""
    tight = Options(rtol=1e-9, atol=1e-8, newton_tol=1e-13)
    known = KNOWN.replace(n_units=units)
    pts = _points([300.0], [5.0])
    fs = free_set(("r2", "r4", "k_spring"), known, Constraints().bounds())

    def objectives(y):
        p = fs.to_params(known, y)
        c = settled_cycles(p, pts, tight)
        return jnp.stack([efficiency(p, pts, c), bearing_load_max(p, pts, c),
                          output_ripple(p, pts, c)])

    # the derivative and the differences' values from one vmapped program (one model
    # to compile): central differences at h and 2 h, (4 D(h) - D(2 h)) / 3
    y, h = fs.to_y(known), 2e-3
    e = h * jnp.eye(y.size)
    both = jax.jacfwd(lambda v: (objectives(v),) * 2, has_aux=True)
    jacs, vals = jax.jit(jax.vmap(both))(y + jnp.concatenate([0 * e[:1], e, -e, 2 * e, -2 * e]))
    jac, (plus, minus, plus2, minus2) = np.asarray(jacs[0]), np.split(np.asarray(vals[1:]), 4)
    fd = ((4 * (plus - minus) / (2 * h) - (plus2 - minus2) / (4 * h)) / 3).T
    # each objective's error as a fraction of its largest derivative. Measured, one
    # unit: 1.3e-3 (efficiency), 4.9e-7 (bearing load), 4.5e-6 (ripple); two units:
    # 4.3e-4 (efficiency; 1.3e-2 while its powers were means of the cycle's samples).
    # The efficiency's derivative is a difference of its powers' 15 times smaller, so
    # 1e-3 of it is 7e-5 of theirs. Bounds 3x, 20x, 20x; two units 3.5x.
    err = np.max(np.abs(jac - fd), axis=1) / np.max(np.abs(fd), axis=1)
    print("gradient error of efficiency, bearing_load_max, output_ripple:", err)
    if units == 1:
        assert np.all(err < [4e-3, 1e-5, 1e-4]), err
    else:
        assert err[0] < 1.5e-3, err


@pytest.mark.slow
def test_maximising_efficiency_keeps_the_curve_and_the_constraints():
    """From a known design, on its own dynamic curve at 300 rpm (2.5 and 7 N m):
    the efficiency rises, the curve stays within 2 % and every constraint holds, each
    re-evaluated outside the optimiser (bcvt.simulate's settled cycles, the closed
    forms of tests/closed_forms.py)."""
    pts = _points([300.0, 300.0], [2.5, 7.0])
    target = Target(rpm=pts.rpm, brake_torque=pts.brake_torque,
                    speed_ratio=model_speed_ratio(KNOWN, pts))
    r = bcvt.improve(target, KNOWN, maximize="efficiency", free=("r2", "r4", "k_spring"),
                     model="dynamic", rounds=3, inner_steps=10, progress=False)
    sims = [bcvt.simulate(p, pts.rpm, pts.brake_torque, duration=0.2) for p in (KNOWN, r.params)]
    eff = [float(jnp.sum(s.output_power) / jnp.sum(s.input_power)) for s in sims]
    print(f"efficiency {eff[0]:.6f} -> {eff[1]:.6f}")
    assert BASE_MARGIN not in r.margins  # no base modelled: no constraint for it
    assert abs(eff[1] - r.objectives["efficiency"]) < 1e-6
    assert eff[1] > eff[0] + 2e-6  # measured +6.3e-6 (see the README: bearing drag dominates)
    want = np.asarray(target.speed_ratio)
    miss = np.sqrt(np.mean((np.asarray(sims[1].speed_ratio) - want) ** 2)) / np.ptp(want)
    assert miss < 0.02
    assert cf.violated_constraints(r.params, 7.0, Constraints()) == []


@pytest.mark.slow
def test_improve_keeps_the_housings_off_the_base():
    """The base's travel stops as a design constraint. The known design with a base
    whose stops sit 0.1 rad beyond the rocker's reach presses past them at 7 N m
    (bcvt.simulate), which also pulls its curve off the known one; with the stops'
    clearance free, the design returned keeps off them at both points, the margin it
    reports being simulate's least distance over the clearance."""
    pts = _points([300.0, 300.0], [2.5, 7.0])
    target = Target(rpm=pts.rpm, brake_torque=pts.brake_torque,
                    speed_ratio=model_speed_ratio(KNOWN, pts))
    start = KNOWN.replace(base_stiffness=50.0, base_clearance=0.1)
    before = bcvt.simulate(start, pts.rpm, pts.brake_torque, duration=0.2)
    assert float(jnp.min(before.base_margin)) < -0.03  # measured -0.035 rad at 7 N m
    r = bcvt.improve(target, start, minimize="link_force_max", free=("base_clearance",),
                     model="dynamic", rounds=2, inner_steps=5, progress=False)
    after = bcvt.simulate(r.params, pts.rpm, pts.brake_torque, duration=0.2)
    margin = float(jnp.min(after.base_margin)) / float(r.params.base_clearance)
    assert margin > 0.0  # measured 0.56 (the clearance 0.29 rad)
    assert r.margins[BASE_MARGIN] == pytest.approx(margin, rel=1e-5)
    want = np.asarray(target.speed_ratio)
    miss = np.sqrt(np.mean((np.asarray(after.speed_ratio) - want) ** 2)) / np.ptp(want)
    assert miss < 0.02
