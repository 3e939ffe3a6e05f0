"""Mutation report: which physics tests catch a model that is wrong by 2 %.

    python tests/mutation_report.py [--only NAME,...] [--jobs 2] [--out out/mutations.md]

Each mutation edits one line of the package's model (a parameter as the model
reads it, or one force term, scaled by 1.02; a few sign errors), in a copy of
the repository; the physics tests then run against the copy (PYTHONPATH puts it
ahead of the installed package; the program cache is keyed by the package's
source, so no program of the true model is reused). A mutation is caught when
at least one test fails. The report lists, per mutation, the tests that failed,
and per test, the mutations it caught; the unmutated copy runs first and must
pass. The references the tests compare with (tests/reference, the seed's
published numbers, benchmarks/baseline_scipy.py) are never mutated.

Takes about two minutes per mutation on two cores.
"""

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DYN, SPRING, KIN, PS = ("bcvt_jax/_model/dynamics.py", "bcvt_jax/_model/spring.py",
                        "bcvt_jax/_model/kinematics.py", "bcvt_jax/_model/pseudostatic.py")

#: name -> (file, the line's text as it is, as mutated). Each must match once.
MUTATIONS = {
    # parameters as the dynamic model reads them
    "k_spring x1.02": (SPRING, "elastic = p.k_spring * deflection",
                       "elastic = 1.02 * p.k_spring * deflection"),
    "c_spring x1.02": (SPRING, "return elastic + p.c_spring * rate",
                       "return elastic + 1.02 * p.c_spring * rate"),
    "J_sprag x1.02": (DYN, "dws = (tq.spring - tq.clutch) / p.J_sprag",
                      "dws = (tq.spring - tq.clutch) / (1.02 * p.J_sprag)"),
    "J_out x1.02": (DYN, "+ tq.ground) / (p.J_out + p.J_load)",
                    "+ tq.ground) / (1.02 * p.J_out + p.J_load)"),
    "J_load x1.02": (DYN, "+ tq.ground) / (p.J_out + p.J_load)",
                     "+ tq.ground) / (p.J_out + 1.02 * p.J_load)"),
    "bearing_tau0 x1.02": (DYN, "tau = p.bearing_tau0 + (p.bearing_tau_sat - p.bearing_tau0)",
                           "tau = 1.02 * p.bearing_tau0 + (p.bearing_tau_sat - 1.02 * "
                           "p.bearing_tau0)"),
    "bearing_tau_sat x1.02": (DYN, "(p.bearing_tau_sat - p.bearing_tau0) * frac",
                              "(1.02 * p.bearing_tau_sat - p.bearing_tau0) * frac"),
    "bearing_w_sat x1.02": (DYN, "jnp.abs(wo) / p.bearing_w_sat",
                            "jnp.abs(wo) / (1.02 * p.bearing_w_sat)"),
    "brake_torque x1.02": (DYN, "return (p.brake_torque * jnp.tanh",
                           "return (1.02 * p.brake_torque * jnp.tanh"),
    "load_viscous x1.02": (DYN, "+ p.load_viscous * wo", "+ 1.02 * p.load_viscous * wo"),
    "load_fan x1.02": (DYN, "+ p.load_fan * wo * jnp.abs(wo)",
                       "+ 1.02 * p.load_fan * wo * jnp.abs(wo)"),
    **{f"{r} x1.02 (dynamic model's linkage)": (
        DYN, "th4, k24 = rocker_motion(p, th2 + unit_phases(p.n_units))",
        f"th4, k24 = rocker_motion(p.replace({r}=1.02 * p.{r}), th2 + unit_phases(p.n_units))")
       for r in ("r1", "r2", "r3", "r4")},
    "crank speed x1.02": (DYN, "return Drive(f(rpm) * (2 * jnp.pi / 60.0)",
                          "return Drive(1.02 * f(rpm) * (2 * jnp.pi / 60.0)"),
    # force terms
    "clutch torque on the output x1.02": (DYN, "dwo = (jnp.sum(tq.clutch) - tq.brake",
                                          "dwo = (1.02 * jnp.sum(tq.clutch) - tq.brake"),
    "clutch torque on the housing x1.02": (DYN, "dws = (tq.spring - tq.clutch) / p.J_sprag",
                                           "dws = (tq.spring - 1.02 * tq.clutch) / p.J_sprag"),
    "spring torque on the housing x1.02": (DYN, "dws = (tq.spring - tq.clutch) / p.J_sprag",
                                           "dws = (1.02 * tq.spring - tq.clutch) / p.J_sprag"),
    "bearing drag x1.02": (DYN, "- tq.brake - tq.bearing + tq.ground",
                           "- tq.brake - 1.02 * tq.bearing + tq.ground"),
    "grounded clutch torque x1.02": (DYN, "- tq.brake - tq.bearing + tq.ground",
                                     "- tq.brake - tq.bearing + 1.02 * tq.ground"),
    "grounded clutch sign": (DYN, "- tq.brake - tq.bearing + tq.ground",
                             "- tq.brake - tq.bearing - tq.ground"),
    "damping sign": (SPRING, "return elastic + p.c_spring * rate",
                     "return elastic - p.c_spring * rate"),
    "sprag clutch stiffness kappa_sprag x1.02": (DYN, "clutch=p.kappa_sprag * ramp",
                                                 "clutch=1.02 * p.kappa_sprag * ramp"),
    # the kinematics and the pseudo-static model
    "velocity coefficient k24 x1.02": (KIN, "return phi - branch * alpha, dphi + branch",
                                       "return phi - branch * alpha, 1.02 * (dphi + branch"),
    "pseudo-static torque demand x1.02": (PS, "return brake + p.bearing_tau0",
                                          "return 1.02 * (brake + p.bearing_tau0)"),
}
# "k24 x1.02" needs its closing parenthesis: the line ends "dcos_alpha / sin_alpha"
_CLOSE = {"velocity coefficient k24 x1.02": ("dcos_alpha / sin_alpha\n",
                                            "dcos_alpha / sin_alpha)\n")}

#: What a mutation of the model can show in: the tests of physics, without the
#: command-line and gradient tests (a wrong model is not a wrong derivative), the
#: block-against-dense solve (both sides mutate alike), the kappa sweep and the two-
#: and four-unit grids (more compiled programs for the physics the one-unit grid
#: already checks), to keep a mutation near two minutes.
TESTS = [
    "tests/test_baseline_rhs.py", "tests/test_dynamics.py", "tests/test_kinematics.py",
    "tests/test_pseudostatic.py", "tests/test_reference_grid.py", "tests/test_simulate.py",
]
DESELECT = ("not cli and not gradient and not kappa_grows and not solver_failure "
            "and not vmappable and not 2units and not 4units")


def _copy(dest: Path) -> None:
    for d in ("bcvt_jax", "tests", "data", "benchmarks"):
        shutil.copytree(ROOT / d, dest / d, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", dest / "pyproject.toml")


def _mutate(dest: Path, name: str) -> None:
    file, old, new = MUTATIONS[name]
    path = dest / file
    text = path.read_text()
    if text.count(old) != 1:
        raise SystemExit(f"mutation {name!r}: {old!r} occurs {text.count(old)} times in {file}")
    text = text.replace(old, new)
    if name in _CLOSE:
        a, b = _CLOSE[name]
        text = text.replace(a, b, 1)
    path.write_text(text)


def _run(dest: Path, jobs: int, cache: Path) -> tuple[list[str], int, float]:
    """Failed test ids, number of tests run, seconds."""
    xml = dest / "junit.xml"
    env = dict(os.environ, PYTHONPATH=str(dest), BCVT_QUIET="1", BCVT_CACHE_DIR=str(cache),
               MPLBACKEND="Agg")
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                    "-n", str(jobs), "-k", DESELECT, f"--junitxml={xml}", *TESTS],
                   cwd=dest, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    seconds = time.perf_counter() - t0
    if not xml.exists():
        return ["(pytest did not run)"], 0, seconds
    failed, n = [], 0
    for case in ET.parse(xml).getroot().iter("testcase"):
        n += 1
        if case.find("failure") is not None or case.find("error") is not None:
            failed.append(f"{case.get('classname').split('.')[-1]}::{case.get('name')}")
    return failed, n, seconds


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", help="comma-separated mutation names (default: all)")
    ap.add_argument("--jobs", type=int, default=2, help="pytest-xdist workers")
    ap.add_argument("--out", default="out/mutations.md")
    ap.add_argument("--check", action="store_true",
                    help="only check that every mutation applies to today's source")
    args = ap.parse_args()
    names = args.only.split(",") if args.only else list(MUTATIONS)
    unknown = [n for n in names if n not in MUTATIONS]
    if unknown:
        raise SystemExit(f"unknown mutation(s): {', '.join(unknown)}; "
                         f"known: {', '.join(MUTATIONS)}")
    if args.check:
        for name in names:
            file, old, _ = MUTATIONS[name]
            count = (ROOT / file).read_text().count(old)
            if count != 1:
                raise SystemExit(f"mutation {name!r}: {old!r} occurs {count} times in {file}")
        print(f"all {len(names)} mutations apply")
        return
    rows, caught_by = [], {}
    with tempfile.TemporaryDirectory(prefix="bcvt-mutation-") as tmp:
        cache = Path(tmp) / "cache"
        for k, name in enumerate([None, *names]):
            dest = Path(tmp) / f"m{k}"
            _copy(dest)
            if name is not None:
                _mutate(dest, name)
            failed, n, seconds = _run(dest, args.jobs, cache)
            label = name or "(none: the model as it is)"
            print(f"[{k}/{len(names)}] {label}: {len(failed)} of {n} tests fail "
                  f"({seconds:.0f} s)", flush=True)
            if name is None and failed:
                raise SystemExit(f"the unmutated model fails: {', '.join(failed)}")
            rows.append((label, failed, n))
            for t in failed:
                caught_by.setdefault(t, []).append(label)
            shutil.rmtree(dest)
    lines = ["# Mutation report", "",
             f"`python tests/mutation_report.py` ({time.strftime('%Y-%m-%d')}); tests: "
             f"{', '.join(TESTS)} with `-k \"{DESELECT}\"`.", "",
             "| mutation | caught | tests that fail |", "|---|---|---|"]
    for k, (label, failed, n) in enumerate(rows):
        caught = "the model as it is" if k == 0 else "yes" if failed else "**no**"
        lines.append(f"| {label} | {caught} ({len(failed)} of {n} fail) | "
                     f"{', '.join(failed) or '-'} |")
    lines += ["", "| test | mutations it catches |", "|---|---|"]
    for t in sorted(caught_by):
        lines.append(f"| {t} | {', '.join(caught_by[t])} |")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    missed = [label for label, failed, _ in rows[1:] if not failed]
    print(f"wrote {out}; not caught: {', '.join(missed) or 'none'}")


if __name__ == "__main__":
    main()
