"""Design optimisation (pseudo-static model here; the dynamic model in test_design_dynamic)."""

import json

import closed_forms as cf
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from fresh_python import run_python

import bcvt_jax as bcvt
from bcvt_jax._cli import main
from bcvt_jax._optimise.design import (
    DEFAULT_FREE,
    Constraints,
    Target,
    _Problem,
    _residuals_and_ratio,
    constraint_margins,
    design,
)
from bcvt_jax._optimise.freeparams import free_set

SEED = bcvt.Params()
TORQUE = jnp.array([0.0, 1.0, 2.5, 4.0, 5.0, 7.0])
KNOWN = SEED.replace(r2=0.032 * 1.2, k_spring=24.07 * 1.3)


def _target(p, model="pseudostatic"):
    rpm = jnp.full(TORQUE.shape, 60.0)
    t = Target(rpm=rpm, brake_torque=TORQUE, speed_ratio=jnp.zeros_like(TORQUE))
    from bcvt_jax._optimise.design import model_speed_ratio

    return Target(rpm=rpm, brake_torque=TORQUE, speed_ratio=model_speed_ratio(p, t, model))


def _known_curve_file(tmp_path):
    """The known design's pseudo-static table, as `bcvt pseudostatic` writes it."""
    known = tmp_path / "known.toml"
    bcvt.save_params(known, KNOWN)
    curve = tmp_path / "curve.csv"
    assert main(["pseudostatic", "--params", str(known), "--torque", "0,1,2.5,4,5,7",
                 "--out", str(curve), "--no-figure"]) == 0
    return curve


def _curve_error(p) -> float:
    """RMS of ``p``'s pseudo-static curve against the target (the known design's curve
    as the package computes it, and as `bcvt pseudostatic` writes it), as a fraction
    of its range; ``p``'s curve from the closed form in tests/closed_forms.py, not
    from the package that designed ``p``: a model error common to target and design
    shows here."""
    want = np.asarray(bcvt.pseudostatic_speed_ratio(KNOWN, TORQUE))
    got = cf.pseudostatic_ratio(p, TORQUE)
    return float(np.sqrt(np.mean((got - want) ** 2)) / np.ptp(want))


def test_recovers_a_known_design_from_the_seed():
    target = _target(KNOWN)
    r = design(target, SEED, model="pseudostatic", progress=False)
    assert float(r.params.k_spring) == pytest.approx(float(KNOWN.k_spring), rel=1e-4)
    # the design's curve from the closed form (tests/closed_forms.py) follows the
    # target: measured 3.6e-7 of its range (the optimiser stops once within 1 % of
    # its 2 % tolerance); 10x
    assert _curve_error(r.params) < 4e-6
    # every constraint, re-evaluated from the link lengths and the spring
    assert cf.violated_constraints(r.params, 7.0, Constraints()) == []
    # it stopped once met (the loss reaches 1e-11 within a few iterations), not after
    # all 60 iterations of the first penalty round
    assert r.steps < 30
    # each dimension's tolerance, moved alone, uses up the 2 % of the curve's range
    # (first order; checked by re-evaluating the curve at the moved dimension)
    span = float(jnp.ptp(target.speed_ratio))
    for name, tol in r.dimension_tolerance.items():
        moved = r.params.replace(**{name: float(getattr(r.params, name)) + tol})
        miss = cf.pseudostatic_ratio(moved, TORQUE) - target.speed_ratio
        used = float(np.sqrt(np.mean(miss**2))) / span
        assert used == pytest.approx(0.02 - r.rms_error, rel=0.05), name


def test_an_impossible_target_names_the_binding_constraint():
    rpm = jnp.full(TORQUE.shape, 60.0)
    target = Target(rpm=rpm, brake_torque=TORQUE, speed_ratio=0.45 - 0.01 * TORQUE)
    with pytest.raises(bcvt.FitError, match="cannot be met.*transmission angle") as e:
        design(target, SEED, model="pseudostatic", progress=False)
    # the best design breaks no constraint, re-evaluated from its link lengths and
    # spring, each allowed 1e-6 of its limit (4e-5 deg of the transmission angle); and
    # the transmission angle holds it back at both ends of its range (law of cosines:
    # measured 40.0007 and 139.963 deg, limits 40 and 140)
    best = e.value.result.params
    assert cf.violated_constraints(best, 7.0, Constraints(), slack=1e-6) == []
    mu_lo, mu_hi = cf.transmission_angle_range(best)
    assert mu_lo - 40.0 < 0.01 and 140.0 - mu_hi < 0.2


def test_seed_margins_and_a_violation():
    target = _target(SEED)
    m = constraint_margins(SEED, target, Constraints())
    assert all(float(v) > 0 for v in m.values())
    tight = constraint_margins(SEED, target, Constraints(beam_stress_max=300e6))
    assert float(tight["beam bending stress"]) < 0  # 6 T / (b h^2) = 378 MPa at 7.09 N m
    assert 6 * 7.09 / (0.0308 * 0.0019**2) == pytest.approx(
        300e6 * (1 - float(tight["beam bending stress"])), rel=1e-9)


def test_objective_gradient_matches_finite_differences():
    target = _target(KNOWN)
    fs = free_set(("r1", "r2", "r3", "r4", "k_spring"), SEED, Constraints().bounds())
    pb = _Problem(fs=fs, start=SEED, target=target, y_start=fs.to_y(SEED),
                  weight=jnp.asarray(1e4), scale=jnp.asarray(0.03), constraints=Constraints(),
                  model="pseudostatic")

    def loss(y):
        return 0.5 * jnp.sum(_residuals_and_ratio(y, pb)[0] ** 2)

    y = fs.to_y(SEED) + 0.05
    g = jax.grad(loss)(y)
    for i in range(y.size):
        e = jnp.zeros_like(y).at[i].set(1e-6)
        fd = (loss(y + e) - loss(y - e)) / 2e-6
        assert float(g[i]) == pytest.approx(float(fd), rel=1e-4)


def test_cli_design_then_kinematics(tmp_path):
    """A known design's pseudo-static table, as `bcvt pseudostatic` writes it, is the
    target; the design found for it is a parameter file the other commands read."""
    curve = _known_curve_file(tmp_path)
    out = tmp_path / "design.toml"
    assert main(["design", "--target", str(curve), "--model", "pseudostatic",
                 "--minimize", "link_force_max", "--out", str(out)]) == 0
    p, tables = bcvt.read_parameter_file(out)
    # the family of linkages that meet the curve holds one with a much lower link force
    # (measured: 59.2 N for the plain design, 18.9 N after, by a longer rocker)
    d = tables["design"]
    assert d["minimized"] == "link_force_max"
    assert d["objective"] < 0.9 * d["objective_of_plain_design"]
    # spring torque over the lever arm, at the transmission angle furthest from 90 deg
    # (law of cosines, tests/closed_forms.py); the package samples 361 crank angles
    # that include both extremes: measured 2e-16
    lever = float(p.r4) * min(np.sin(np.radians(cf.transmission_angle_range(p))))
    assert (7.0 + float(p.bearing_tau0)) / lever == pytest.approx(d["objective"], rel=1e-12)
    # ... with the curve, recomputed here, within the 2 % tolerance of its range, and
    # every constraint re-evaluated from the link lengths and the spring
    assert _curve_error(p) < 0.02
    assert cf.violated_constraints(p, 7.0, bcvt.Constraints()) == []
    assert (tmp_path / "design.png").exists()
    assert main(["kinematics", "--params", str(out), "--out", str(tmp_path / "k.csv")]) == 0


def _toml(path):
    import tomllib

    return tomllib.loads(path.read_text())


def test_cli_writes_an_unmet_design_marked_and_refuses_bad_input(tmp_path, capsys):
    curve = tmp_path / "curve.csv"
    curve.write_text("rpm,brake_torque,speed_ratio\n60,0,0.45\n60,7,0.40\n")
    out = tmp_path / "design.toml"
    # a target no crank-rocker can follow: the best design is written, marked, and
    # the command says so and exits 3 (ran, but the result is not what was asked)
    assert main(["design", "--target", str(curve), "--model", "pseudostatic",
                 "--out", str(out), "--starts", "2"]) == 3
    err = capsys.readouterr().err
    assert "cannot be met" in err and "marked infeasible" in err and err.count("\n") == 1
    tables = _toml(out)
    assert tables["design"]["feasible"] is False
    assert tables["design"]["violated_constraints"] or tables["design"]["binding_constraints"]
    assert "cannot be met" in tables["design"]["infeasible"]
    assert (tmp_path / "design.png").exists()
    out.unlink()
    bad = tmp_path / "bad.csv"
    bad.write_text("rpm,torque,speed_ratio\n60,0,0.05\n")
    assert main(["design", "--target", str(bad), "--out", str(out)]) == 2
    assert "missing column 'brake_torque'" in capsys.readouterr().err
    assert main(["design", "--target", str(curve), "--free", "r2,k_sprng",
                 "--out", str(out)]) == 2
    assert "k_sprng" in capsys.readouterr().err
    for objective in (["--maximize", "efficiency"], ["--pareto", "link_force_max,efficiency"]):
        assert main(["design", "--target", str(curve), "--model", "pseudostatic",
                     *objective, "--out", str(tmp_path / "front.csv")]) == 2
        assert "efficiency comes from the settled cycle: it needs --model dynamic" in (
            capsys.readouterr().err)


def test_a_design_whose_optimum_sits_on_a_constraint():
    """Lowering the peak crank torque along the linkages that meet the curve runs
    into the minimum transmission angle: the optimum holds that constraint with no
    margin to spare (the optimiser aims 1e-3 of its 90-degree scale inside), and no
    other binds."""
    from bcvt_jax._optimise.objectives import input_torque_max

    target = _target(KNOWN)
    plain = design(target, SEED, model="pseudostatic", progress=False)
    r = bcvt.improve(target, plain.params, minimize="input_torque_max", progress=False)
    assert r.binding == ("transmission angle minimum",)
    # the smallest transmission angle from the law of cosines (tests/closed_forms.py):
    # measured 40.0901 deg; 9x
    assert cf.transmission_angle_range(r.params)[0] == pytest.approx(40.0 + 0.09, abs=1e-3)
    assert cf.violated_constraints(r.params, 7.0, Constraints()) == []
    assert _curve_error(r.params) < 0.02
    assert float(input_torque_max(r.params, target)) < 0.97 * float(
        input_torque_max(plain.params, target))


SHARDED_IMPROVE = """
import json, sys
sys.path.insert(0, "tests")
import jax, bcvt_jax as bcvt
from test_design import DEFAULT_FREE, _improve_three_starts
r = _improve_three_starts()
print(json.dumps({"devices": len(jax.devices()), "force": r.objectives["link_force_max"],
                  "ok": bool(r.result == bcvt.RESULTS.successful),
                  "dims": [float(getattr(r.params, n)) for n in DEFAULT_FREE]}))
"""


def _improve_three_starts():
    return bcvt.improve(_target(KNOWN), KNOWN, minimize="link_force_max", n_starts=3, seed=1,
                        progress=False)


def test_improve_from_several_starts_keeps_the_best_feasible():
    """Three starts solved together (vmapped): the design given and two perturbations
    of it; the one returned meets the curve and every constraint (re-evaluated here),
    its link force that of the closed form, well below the start's."""
    three = _improve_three_starts()
    # the best feasible of the three at the last round: measured 17.73 N (the given start
    # alone 17.65 N) against the known design's 44.0 N
    start_force = (7.0 + float(SEED.bearing_tau0)) / (float(KNOWN.r4) * min(np.sin(
        np.radians(cf.transmission_angle_range(KNOWN)))))
    assert three.objectives["link_force_max"] < 0.5 * start_force
    assert three.result == bcvt.RESULTS.successful
    lever = float(three.params.r4) * min(np.sin(np.radians(
        cf.transmission_angle_range(three.params))))
    assert (7.0 + float(SEED.bearing_tau0)) / lever == pytest.approx(
        three.objectives["link_force_max"], rel=1e-9)
    assert _curve_error(three.params) < 0.02
    assert cf.violated_constraints(three.params, 7.0, Constraints()) == []
    with pytest.raises(bcvt.FitError, match="'efficiency' is maximised: pass maximize"):
        bcvt.improve(_target(KNOWN), KNOWN, minimize="efficiency", model="dynamic")


@pytest.mark.slow
def test_improve_split_over_four_devices_is_as_good():
    """The same three starts over four host devices (one row of padding, dropped): as
    good a design, not the same one: the batch's shape on a device changes XLA's
    vectorisation, the 320 L-BFGS steps with their line searches amplify it, and
    many linkages meet the curve with about the same force (measured: 18.07 N against
    17.66 N on one machine; on another, r3 0.261 against 0.221 m, k_spring 30.6 against
    32.7 N m/rad)."""
    three = _improve_three_starts()
    four = json.loads(run_python(SHARDED_IMPROVE, devices=4).splitlines()[-1])
    assert four["devices"] == 4 and four["ok"]
    assert four["force"] == pytest.approx(three.objectives["link_force_max"], rel=0.05)
    other = KNOWN.replace(**dict(zip(DEFAULT_FREE, four["dims"])))
    assert _curve_error(other) < 0.02
    assert cf.violated_constraints(other, 7.0, Constraints()) == []


def test_cli_pareto_front_of_link_force_and_crank_torque(tmp_path, capsys):
    """Designs that all meet the curve, trading peak link force against peak crank
    torque: along the front one objective falls as the other rises."""
    curve = _known_curve_file(tmp_path)
    out = tmp_path / "front.csv"
    assert main(["design", "--target", str(curve), "--model", "pseudostatic", "--pareto",
                 "link_force_max,input_torque_max", "--designs", "5", "--out", str(out)]) == 0
    assert out.read_text().startswith("design,link_force_max,input_torque_max,"
                                      "rms_error_of_range,r1,r2,r3,r4,k_spring\n")
    rows = np.loadtxt(out, delimiter=",", skiprows=1)
    assert 3 <= len(rows) <= 5
    force, torque = rows[:, 1], rows[:, 2]
    assert np.all(np.diff(torque) < 0)  # each design asks less crank torque ...
    assert force[-1] > 1.5 * force[0]  # ... for more link force (measured 18 -> 55 N)
    for row in rows:  # every design meets the curve and the constraints, recomputed here
        p = SEED.replace(**dict(zip(["r1", "r2", "r3", "r4", "k_spring"], row[4:])))
        assert _curve_error(p) < 0.02
        assert cf.violated_constraints(p, 7.0, bcvt.Constraints()) == []
    assert (tmp_path / "front.png").stat().st_size > 20_000
    assert main(["design", "--target", str(curve), "--model", "pseudostatic", "--pareto",
                 "link_force_max", "--out", str(out)]) == 2
    assert "--pareto needs two different objectives" in capsys.readouterr().err


def test_a_shaped_spring_meets_what_no_linear_spring_can():
    """A target made by a stiffening spring: with a linear spring the pseudo-static
    ratio is affine in the torque for every linkage (docs/model.md section 3), so no
    linear design can come closer than the best straight line through the target;
    freeing the points of a tabulated spring (``spring_curve``) meets it."""
    truth = SEED.replace(r2=0.034, spring_deflection=[0.0, 0.03, 0.06, 0.12],
                         spring_torque=[0.0, 0.8, 3.0, 14.0])
    target = _target(truth)
    t, sr = np.asarray(TORQUE), np.asarray(target.speed_ratio)
    span = sr.max() - sr.min()
    np.testing.assert_allclose(sr, cf.pseudostatic_ratio(truth, t), rtol=1e-9)
    line = np.polyval(np.polyfit(t, sr, 1), t)
    bound = np.sqrt(np.mean((sr - line) ** 2)) / span
    assert bound > 0.05  # measured 0.112: over five times the 2 % tolerance
    linear = design(target, SEED, model="pseudostatic", throw=False, progress=False)
    assert linear.result == bcvt.RESULTS.infeasible and linear.rms_error >= bound
    d = np.array([0.0, 0.025, 0.05, 0.075, 0.1, 0.15])
    start = SEED.replace(spring_deflection=d, spring_torque=24.07 * d)
    shaped = design(target, start, free=("r2", "spring_curve"), model="pseudostatic",
                    throw=False, progress=False)
    p = shaped.params
    assert shaped.result == bcvt.RESULTS.successful
    got = cf.pseudostatic_ratio(p, t)  # the design re-evaluated from the closed form
    assert np.sqrt(np.mean((got - sr) ** 2)) / span < 0.02
    assert cf.violated_constraints(p, float(t.max()), Constraints()) == []
    assert set(shaped.dimension_tolerance) >= {f"spring_torque[{i}]" for i in range(1, 4)}


def test_spring_points_as_free_parameters():
    tab = SEED.replace(spring_deflection=[0.0, 0.1, 0.2], spring_torque=[0.0, 2.4, 6.0])
    fs = free_set(["r2", "spring_curve"], tab, None)
    assert fs.names == ("r2", "spring_torque[1]", "spring_torque[2]")
    y = np.asarray(fs.to_y(tab)) + np.array([0.0, 0.1, -0.2])
    p = fs.to_params(tab, y)
    np.testing.assert_allclose(np.asarray(fs.to_y(p)), y, rtol=1e-12)
    assert float(p.spring_torque[0]) == 0.0 and float(p.r2) == pytest.approx(float(tab.r2))
    assert float(p.spring_torque[1]) > 2.4 and float(p.spring_torque[2]) < 6.0
    for names, message in ((["spring_curve"], "needs a tabulated spring"),
                           (["spring_torque[1]"], "has no points")):
        with pytest.raises(bcvt.ParameterError, match=message):
            free_set(names, SEED, None)
    for bad in ("spring_torque[0]", "spring_torque[3]"):
        with pytest.raises(bcvt.ParameterError, match=r"points 0\.\.2; point 0 \(unloaded\)"):
            free_set([bad], tab, None)
    with pytest.raises(bcvt.ParameterError, match="spring_curve or spring_torque"):
        free_set(["spring_torque"], tab, None)


@pytest.mark.slow
def test_weighted_objectives_find_the_compromise(tmp_path, capsys):
    """Peak link force and peak crank torque trade off along the linkages that meet the
    curve: weighted equally (each relative to the plain design's), the optimum lies
    between the two single-objective optima and beats both on the weighted sum."""
    target = _target(KNOWN)
    plain = design(target, SEED, model="pseudostatic", progress=False)
    names = ("link_force_max", "input_torque_max")
    ref = bcvt.objective_values(plain.params, target, "pseudostatic")
    ends = [bcvt.improve(target, plain.params, minimize=n, progress=False) for n in names]
    both = bcvt.improve(target, plain.params, weights=dict.fromkeys(names, 1.0), progress=False)

    def weighted(r):
        return sum(r.objectives[n] / ref[n] for n in names) / 2

    # measured: 0.655 of the plain design's against 0.715 (force alone) and 0.980
    # (torque alone); force 17.6 < 20.1 < 60.3 N, crank torque 1.61 > 1.38 > 1.34 N m
    assert weighted(both) < min(weighted(e) for e in ends) - 1e-3
    force = [r.objectives["link_force_max"] for r in (ends[0], both, ends[1])]
    torque = [r.objectives["input_torque_max"] for r in (ends[0], both, ends[1])]
    assert force[0] < force[1] < force[2] and torque[0] > torque[1] > torque[2]
    assert _curve_error(both.params) < 0.02
    assert cf.violated_constraints(both.params, 7.0, Constraints()) == []
    curve = _known_curve_file(tmp_path)
    for bad, says in (("link_force_max=0", "positive weight"), ("link_force=1", "unknown")):
        assert main(["design", "--target", str(curve), "--model", "pseudostatic",
                     "--weights", bad, "--out", str(tmp_path / "d.toml")]) == 2
        assert says in capsys.readouterr().err
