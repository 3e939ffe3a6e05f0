"""Parameters of the Beale CVT: one pytree, seed defaults, validation, TOML files.

Every name is a canonical name of ``docs/model.md`` section 4 (or one of the
documented extensions below) and every value is in SI units. :class:`Params`
is an ``equinox.Module``: its floating-point fields are JAX leaves, so a whole
parameter set can be passed through ``jit``, differentiated with ``grad`` and
stacked for ``vmap``; ``n_units`` changes array shapes and is static.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import tomli_w

from .._errors import LinkageError, ParameterError
from .._io import atomic_write


def _scalar(x):
    return jnp.asarray(x, dtype=float)


def _curve(x):
    return None if x is None else jnp.asarray(x, dtype=float)


def _p(default: float):
    return eqx.field(default=default, converter=_scalar)


class Params(eqx.Module):
    """One parameter set of the transmission (SI units throughout).

    Attributes:
        r1, r2, r3, r4: ground link O2-O4, crank, coupler, rocker (beam) [m].
        J_sprag: inertia of one sprag unit (housing + outer race) [kg m^2].
        J_out: inertia of the output shaft with brake hub [kg m^2].
        k_spring: rotational stiffness of the beam spring [N m/rad].
        c_spring: viscous damping of the beam spring [N m s/rad].
        kappa_sprag: Leamy-Wasfy coefficient of the sprag clutch [N m s/rad].
        kappa_ground: the same for the grounded one-way clutch [N m s/rad].
        sprag_eps: corner width of the smoothed clutch ramp [rad/s].
        w_reg: speed below which Coulomb brake and bearing drag are
            regularised (tanh) [rad/s].
        brake_torque: sliding torque of the disc brake [N m].
        load_viscous: viscous load on the output, torque ``load_viscous * wo``
            [N m s/rad] (a generator, a viscous coupling).
        load_fan: fan or pump load, torque ``load_fan * wo |wo|`` [N m s^2/rad^2].
        J_load: inertia of the driven machine, on the output shaft [kg m^2].
        bearing_tau0, bearing_tau_sat: bearing drag at rest and above
            ``bearing_w_sat`` [N m]; linear in between.
        bearing_w_sat: speed where bearing drag saturates [rad/s].
        joint_friction, joint_radius: lumped friction coefficient and bearing
            radius [m] of the coupler joints (seed eqs. 8-9); they bound the
            mechanical advantage at the toggle positions.
        beam_E, beam_width, beam_thickness, beam_length: the beam spring as
            built [Pa, m, m, m], for bending stress.
        sprag_mass, sprag_com_offset: mass [kg] and centre-of-mass offset [m]
            of a sprag unit from its axis, for bearing loads.
        backstop_stiffness, backstop_gap, backstop_width: the beam's backstop,
            on the driving side (positive deflection): a smooth one-sided contact
            adding ``backstop_stiffness * w * softplus((d - backstop_gap) / w)``
            [N m/rad, rad, rad] to the spring torque, ``w = backstop_width``;
            0 stiffness (the default) is no backstop.
        base_stiffness, base_clearance, base_width: the transmission base, the
            housing's travel stops ``base_clearance`` beyond the rigid rocker's
            extremes on both sides: a smooth one-sided contact of stiffness
            ``base_stiffness`` and width ``base_width`` [N m/rad, rad, rad]
            (:func:`~bcvt_jax._model.dynamics.base_torque`); 0 stiffness (the
            default) is no base, the housing swings freely.
        motor_voltage, motor_stall_torque, motor_no_load_speed,
            motor_no_load_current: the crank's DC motor (seed Table 2) [V, N m,
            rad/s, A]: its full-voltage torque-speed line and internal friction
            (:mod:`~bcvt_jax._model.motor`); used only with the motor drive.
        motor_rotor_inertia, crank_inertia: the motor's rotor and the crankshaft
            with its flywheel [kg m^2] (the crank's is not in the seed: set
            from the crank-speed ripple it measured: docs/model.md, "The DC
            motor drive").
        motor_current_limit: the PWM controller's current limit [A] (0: none).
        spring_deflection, spring_torque: optional tabulated torque-deflection
            curve of the spring [rad, N m] (both or neither; through (0, 0):
            from there one side, mirrored, or from a negative deflection both
            sides); replaces the linear ``k_spring`` where a model supports it.
        n_units: number of sprag units, at crank phase offsets ``360/n_units``
            degrees on one output shaft (static: it sets array shapes).
    """

    r1: jnp.ndarray = _p(0.229)
    r2: jnp.ndarray = _p(0.032)
    r3: jnp.ndarray = _p(0.178)
    r4: jnp.ndarray = _p(0.178)
    J_sprag: jnp.ndarray = _p(0.004371)
    J_out: jnp.ndarray = _p(0.00161289)
    k_spring: jnp.ndarray = _p(24.07)
    c_spring: jnp.ndarray = _p(0.00175)
    # Smoothed-clutch defaults (see dynamics.py): slip while engaged T/kappa
    # <= 2.3 mrad/s at 7 N m (within ~0.2 % of the ideal clutch in speed ratio);
    # corners smooth enough (eps, w_reg) for gradients that match finite differences.
    kappa_sprag: jnp.ndarray = _p(3.0e3)
    kappa_ground: jnp.ndarray = _p(3.0e3)
    sprag_eps: jnp.ndarray = _p(1e-4)
    w_reg: jnp.ndarray = _p(1e-3)
    brake_torque: jnp.ndarray = _p(0.0)
    load_viscous: jnp.ndarray = _p(0.0)
    load_fan: jnp.ndarray = _p(0.0)
    J_load: jnp.ndarray = _p(0.0)
    bearing_tau0: jnp.ndarray = _p(0.09)
    bearing_tau_sat: jnp.ndarray = _p(0.1787)
    bearing_w_sat: jnp.ndarray = _p(8.0)
    joint_friction: jnp.ndarray = _p(0.0015)
    joint_radius: jnp.ndarray = _p(0.005)
    beam_E: jnp.ndarray = _p(22.2e9)
    beam_width: jnp.ndarray = _p(0.0308)
    beam_thickness: jnp.ndarray = _p(0.0019)
    beam_length: jnp.ndarray = _p(0.1418)
    sprag_mass: jnp.ndarray = _p(0.0)
    sprag_com_offset: jnp.ndarray = _p(0.0)
    backstop_stiffness: jnp.ndarray = _p(0.0)
    backstop_gap: jnp.ndarray = _p(0.1)
    backstop_width: jnp.ndarray = _p(0.005)
    base_stiffness: jnp.ndarray = _p(0.0)
    base_clearance: jnp.ndarray = _p(0.3)
    base_width: jnp.ndarray = _p(0.005)
    motor_voltage: jnp.ndarray = _p(12.0)
    motor_stall_torque: jnp.ndarray = _p(4.97)
    motor_no_load_speed: jnp.ndarray = _p(2045.0 * math.pi / 30.0)
    motor_no_load_current: jnp.ndarray = _p(2.1)
    motor_rotor_inertia: jnp.ndarray = _p(1.774e-4)
    # not in the seed: set so that the crank speed varies +-3 % over a cycle at
    # 350 rpm / 2.5 N m with a constant duty, as the seed measured (Figure 74)
    crank_inertia: jnp.ndarray = _p(1.0e-2)
    motor_current_limit: jnp.ndarray = _p(0.0)
    spring_deflection: jnp.ndarray | None = eqx.field(default=None, converter=_curve)
    spring_torque: jnp.ndarray | None = eqx.field(default=None, converter=_curve)
    n_units: int = eqx.field(default=1, static=True)

    def replace(self, **changes: Any) -> Params:
        """A copy with some values changed, e.g. ``p.replace(k_spring=30.0)``."""
        unknown = [k for k in changes if k not in PARAMETER_NAMES]
        if unknown:
            raise ParameterError(f"unknown parameter {unknown[0]!r}{suggest_name(unknown[0])}")
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain Python values, as written to a parameter file."""
        out: dict[str, Any] = {}
        for name in PARAMETER_NAMES:
            v = getattr(self, name)
            if v is None:
                continue
            if name == "n_units":
                out[name] = int(v)
            elif name in CURVE_NAMES:
                out[name] = [float(x) for x in np.asarray(v)]
            else:
                out[name] = float(v)
        return out


PARAMETER_NAMES: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(Params))
CURVE_NAMES = ("spring_deflection", "spring_torque")
#: Most sprag units a model may have: the state grows as 2 n + 2 and the orbit
#: search's Jacobian as its square, so beyond this memory and time run away.
MAX_UNITS = 32
SCALAR_NAMES: tuple[str, ...] = tuple(
    n for n in PARAMETER_NAMES if n not in CURVE_NAMES and n != "n_units"
)

# Units and sources, for files, tables and messages.
UNITS = {
    **dict.fromkeys(["r1", "r2", "r3", "r4", "joint_radius", "beam_width", "beam_thickness",
                     "beam_length", "sprag_com_offset"], "m"),
    "J_sprag": "kg m^2", "J_out": "kg m^2", "k_spring": "N m/rad", "c_spring": "N m s/rad",
    "kappa_sprag": "N m s/rad", "kappa_ground": "N m s/rad", "sprag_eps": "rad/s",
    "w_reg": "rad/s", "brake_torque": "N m", "load_viscous": "N m s/rad",
    "load_fan": "N m s^2/rad^2", "J_load": "kg m^2", "bearing_tau0": "N m",
    "bearing_tau_sat": "N m",
    "bearing_w_sat": "rad/s", "joint_friction": "-", "beam_E": "Pa", "sprag_mass": "kg",
    "backstop_stiffness": "N m/rad", "backstop_gap": "rad", "backstop_width": "rad",
    "base_stiffness": "N m/rad", "base_clearance": "rad", "base_width": "rad",
    "motor_voltage": "V", "motor_stall_torque": "N m", "motor_no_load_speed": "rad/s",
    "motor_no_load_current": "A", "motor_rotor_inertia": "kg m^2", "crank_inertia": "kg m^2",
    "motor_current_limit": "A",
    "spring_deflection": "rad", "spring_torque": "N m", "n_units": "-",
}

_POSITIVE = {"r1", "r2", "r3", "r4", "J_sprag", "J_out", "k_spring", "kappa_sprag",
             "kappa_ground", "sprag_eps", "w_reg", "bearing_w_sat", "beam_E", "beam_width",
             "beam_thickness", "beam_length", "backstop_gap", "backstop_width",
             "base_clearance", "base_width", "motor_voltage", "motor_stall_torque",
             "motor_no_load_speed", "motor_rotor_inertia"}
_NONNEGATIVE = {"c_spring", "brake_torque", "load_viscous", "load_fan", "J_load",
                "bearing_tau0", "bearing_tau_sat", "joint_friction", "joint_radius",
                "sprag_mass", "sprag_com_offset", "backstop_stiffness", "base_stiffness",
                "motor_no_load_current", "crank_inertia", "motor_current_limit"}

# Tables a parameter file may hold besides [params]; their contents belong to
# the modules that use them (rig calibration, fit results, design settings).
KNOWN_TABLES = ("params", "sources", "rig", "uncertainty", "correlation", "fit", "design",
                "constraints", "synthetic")


def suggest_name(name: str) -> str:
    import difflib

    close = difflib.get_close_matches(name, PARAMETER_NAMES, n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _number(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"parameter {name!r} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ParameterError(f"parameter {name!r} must be finite, got {value!r}")
    return float(value)


def params_from_dict(values: Mapping[str, Any], base: Params | None = None) -> Params:
    """Build and validate :class:`Params` from plain values (a ``[params]`` table).

    Missing names keep the value of ``base`` (the seed defaults if ``None``).
    Raises :class:`ParameterError` naming the first bad key.
    """
    base = Params() if base is None else base
    changes: dict[str, Any] = {}
    for name, value in values.items():
        if name not in PARAMETER_NAMES:
            raise ParameterError(f"unknown parameter {name!r}{suggest_name(name)}")
        if name == "n_units":
            if isinstance(value, bool) or not isinstance(value, int):
                raise ParameterError(f"parameter 'n_units' must be a whole number, got {value!r}")
            changes[name] = value
        elif name in CURVE_NAMES:
            if not isinstance(value, Sequence) or isinstance(value, str):
                raise ParameterError(f"parameter {name!r} must be a list of numbers")
            changes[name] = [_number(name, v) for v in value]
        else:
            changes[name] = _number(name, value)
    p = dataclasses.replace(base, **changes)
    validate(p)
    return p


def validate(p: Params) -> Params:
    """Check that ``p`` is physical; raise :class:`ParameterError` naming the key.

    Works on concrete values only (call it at the boundary, not under ``jit``).
    """
    for name in SCALAR_NAMES:
        v = float(getattr(p, name))
        if not math.isfinite(v):
            raise ParameterError(f"parameter {name!r} must be finite, got {v}")
        if name in _POSITIVE and v <= 0:
            raise ParameterError(f"parameter {name!r} must be positive, got {v:g} {UNITS[name]}")
        if name in _NONNEGATIVE and v < 0:
            raise ParameterError(
                f"parameter {name!r} must not be negative, got {v:g} {UNITS[name]}"
            )
    if not 1 <= p.n_units <= MAX_UNITS:
        raise ParameterError(f"parameter 'n_units' must be 1 .. {MAX_UNITS}, got {p.n_units}")
    _validate_curve(p)
    check_linkage(p)
    return p


def _validate_curve(p: Params) -> None:
    d, t = p.spring_deflection, p.spring_torque
    if d is None and t is None:
        return
    if d is None or t is None:
        missing = "spring_torque" if t is None else "spring_deflection"
        raise ParameterError(f"parameter {missing!r} is needed with the other spring curve list")
    d, t = np.asarray(d), np.asarray(t)
    if d.ndim != 1 or d.shape != t.shape or d.size < 2:
        raise ParameterError(
            "parameters 'spring_deflection' and 'spring_torque' must be lists of equal length >= 2"
        )
    zero = np.flatnonzero(d == 0)
    if d[0] > 0 or zero.size == 0 or t[zero[0]] != 0:
        raise ParameterError("parameters 'spring_deflection' and 'spring_torque' must pass "
                             "through 0 rad at 0 N m (starting there, or at a negative "
                             "deflection for a curve over both sides)")
    if np.any(np.diff(d) <= 0):
        raise ParameterError("parameter 'spring_deflection' must be strictly increasing")
    if np.any(np.diff(t) <= 0):
        raise ParameterError("parameter 'spring_torque' must be strictly increasing")


def check_linkage(p: Params) -> None:
    """Refuse link lengths that are not an assemblable Grashof crank-rocker.

    The crank ``r2`` must be the shortest link and ``S + L < P + Q`` (strictly:
    a change-point linkage locks up). Raises :class:`LinkageError`.
    """
    r = {k: float(getattr(p, k)) for k in ("r1", "r2", "r3", "r4")}
    shortest = min(r, key=r.get)
    if r[shortest] < r["r2"]:
        raise LinkageError(
            f"parameter 'r2' = {r['r2']:g} m must be the shortest link for a crank-rocker, "
            f"but {shortest} = {r[shortest]:g} m is shorter"
        )
    name_l = max(r, key=r.get)
    s_l = r["r2"] + r[name_l]
    p_q = sum(v for k, v in r.items() if k not in ("r2", name_l))
    if s_l >= p_q * (1 - 1e-12):
        raise LinkageError(
            f"links are not Grashof: r2 + {name_l} = {s_l:g} m must be less than the "
            f"other two ({p_q:g} m); the crank cannot turn fully"
        )


def read_parameter_file(path: str | os.PathLike) -> tuple[Params, dict[str, Any]]:
    """Read a TOML parameter file: the validated ``[params]`` and its other tables."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            doc = tomllib.load(f)
    except FileNotFoundError:
        raise ParameterError(f"parameter file {str(path)!r} not found") from None
    except tomllib.TOMLDecodeError as e:
        raise ParameterError(f"parameter file {str(path)!r} is not valid TOML: {e}") from None
    except UnicodeDecodeError as e:
        raise ParameterError(f"parameter file {str(path)!r} is not UTF-8 text (byte "
                             f"{e.start}); save it as UTF-8") from None
    for table in doc:
        if table not in KNOWN_TABLES:
            raise ParameterError(
                f"{path.name}: unknown table [{table}] (known: {', '.join(KNOWN_TABLES)})"
            )
    values = doc.get("params", {})
    if not isinstance(values, dict):
        raise ParameterError(f"{path.name}: 'params' must be a table")
    try:
        p = params_from_dict(values)
    except ParameterError as e:
        raise type(e)(f"{path.name}: {e}") from None
    return p, {k: v for k, v in doc.items() if k != "params"}


def load_params(path: str | os.PathLike | None = None) -> Params:
    """The parameters of a TOML file (``None``: the seed defaults)."""
    return Params() if path is None else read_parameter_file(path)[0]


def save_params(path: str | os.PathLike, p: Params, **tables: Mapping[str, Any]) -> None:
    """Write ``p`` as ``[params]`` plus any further tables (``fit=...``, ...)."""
    for name in tables:
        if name not in KNOWN_TABLES:
            raise ParameterError(f"unknown table [{name}]")
    doc = {"params": p.to_dict(), **{k: dict(v) for k, v in tables.items()}}
    atomic_write(path, tomli_w.dumps(doc))
