"""Event-driven hard-switching reference of the Beale CVT (docs/model.md section 2, ideal limit).

Written for the tests, independently of the JAX model: numpy and scipy only, its
own closed-form four-bar, ideal clutches instead of smoothed ones.

Model. The crank turns at ``w2`` (optionally with a once-per-turn speed ripple,
``th2(t) = w2 t + ripple sin(w2 t)``); unit ``i`` sits at crank angle
``th2(t) + 2 pi i / n_units`` and its clevis follows the rigid linkage,
``th4k_i(t)`` (assembly with the clevis B above the x-axis). Each sprag housing
``(ths_i, ws_i)`` [rad, rad/s] hangs on its beam spring,
``T_spring_i = k_spring d_i + c_spring (w4k_i - ws_i)`` [N m] with the deflection
``d_i = th4k_i - ths_i`` (or the tabulated curve for ``k d_i``: mirrored, odd in ``d_i``,
when it starts at 0, else over both sides); the
output shaft is ``(tho, wo)``. The modes are

* unit LOCKED: ``ws_i = wo``, same acceleration; its clutch torque
  ``T_spring_i - J_sprag dwo/dt`` must stay >= 0 (it releases when it would go
  negative);
* unit FREE: clutch torque 0, ``J_sprag dws_i/dt = T_spring_i``; it engages when
  ``ws_i`` reaches ``wo`` from below;
* output MOVING: ``(J_out + J_load + n_locked J_sprag) dwo/dt = sum_locked T_spring
  - load(wo) - tau(wo)``, the load ``brake_torque + load_viscous wo + load_fan wo²``
  (the parameters' loads beyond the brake default to 0), bearing drag ``tau`` =
  ``bearing_tau0`` at rest, linear to ``bearing_tau_sat`` at ``bearing_w_sat``, flat
  above; it stops when
  ``wo`` falls to 0 (the grounded one-way clutch never lets it turn backwards);
* output STUCK: ``wo = 0``, held by the brake's static friction and the bearing
  (capacity ``brake_torque + bearing_tau0``) or the grounded clutch; it breaks
  away when the locked springs' torque exceeds that capacity.

Each mode is integrated with ``scipy.integrate.solve_ivp`` (DOP853) up to the
first mode switch, found as a terminal event and restarted exactly there; after
each switch the next mode is chosen as the one whose clutch torques and relative
accelerations are consistent (enumerated: at most 2**n_units * 2 candidates), so
zero-length modes (an output stuck while a locked spring winds up, a release at
the instant of a stop) are handled without chattering. The transmission base's travel stops
(``base_stiffness`` > 0) push on a housing past ``base_clearance`` beyond the rigid
rocker's extremes (found here by maximising the clevis angle over the crank's turn)
with ``K w log(1 + exp(overlap / w))``, added to its spring torque (smooth, so no
event). The velocities are
continuous through every switch (engagement at equal speeds, no impacts), so no
energy is lost in the clutches: the energy balance of :meth:`HardResult.energy`
closes to the integration tolerance.

Motor (optional, ``simulate_hard(..., motor={"duty": d})``). The crank angle
and speed become states, driven by a DC motor through rigid, massless links:
``J_c dw2/dt = T_m - T_in`` with ``J_c = motor_rotor_inertia + crank_inertia``
and the crank torque the clevises need, ``T_in = sum_i k24_i T_spring_i``
(``k24_i = d th4k / d th2`` at unit ``i``'s crank angle; the spring torque
includes the backstop, the base's torque acts on the housing from ground and
does not enter). The motor is ideal with friction: ``i = (V - k w2) / R``
[A], clipped to ``+-motor_current_limit`` when that is > 0, ``V = d
motor_voltage`` (PWM duty ``d``), shaft torque ``T_m = k i - T_f`` with
``T_f = k motor_no_load_current``; ``k`` and ``R`` are fitted to the
full-voltage torque-speed line (:func:`motor_constants`). The spring torques
depend on states and velocities only, so the crank acceleration is explicit in
every clutch mode and the mode logic is the prescribed crank's. The crank
must keep turning forward (the run stops with an error if ``w2`` reaches 0).
"""

from __future__ import annotations

import bisect
import dataclasses
import itertools
import math

import numpy as np
from scipy.integrate import solve_ivp

_TOL_TORQUE = 1e-9  # N m: slack in the mode-consistency checks at a switch
_TOL_SPEED = 1e-9  # rad/s: speeds this close count as equal at a switch
_MAX_ZERO_LENGTH = 50  # consecutive zero-length modes before giving up


@dataclasses.dataclass(frozen=True)
class Mode:
    """Which units are locked to the output, and whether the output is stuck."""

    locked: tuple[bool, ...]
    stuck: bool


@dataclasses.dataclass(frozen=True)
class Switch:
    """One mode switch: time [s], kind, unit (-1 for the output), crank angle [deg].

    Kinds: ``engage``/``release`` (a unit's sprag clutch), ``stop`` (output held
    at rest), ``breakaway`` (output starts to turn). ``crank_deg`` is the unit's
    own crank angle in [0, 360) (unit 0's for output switches).
    """

    t: float
    kind: str
    unit: int
    crank_deg: float


@dataclasses.dataclass(frozen=True)
class EnergyBalance:
    """Energy flows over a time window [J].

    ``crank_work`` is what the rigid clevises put into the springs; it equals
    the dissipation in the load (``brake``: brake, viscous and fan), bearing and
    spring damping plus the change in stored energy (spring potential + kinetic
    energy of housings and output).

    With a motor (``motor`` true) the energy supplied is ``electrical``, the
    energy in at the motor's terminals (``V i``; the terminal voltage ``R i + k
    w2`` while the current limit holds); it equals ``copper`` (``R i**2``),
    ``friction`` (``T_f w2``), ``crank_kinetic`` (the change of ``J_c w2**2 /
    2``) and ``crank_work``. Without a motor these four are 0.
    """

    crank_work: float
    brake: float
    bearing: float
    damping: float
    stored_change: float
    electrical: float = 0.0
    copper: float = 0.0
    friction: float = 0.0
    crank_kinetic: float = 0.0
    motor: bool = False

    @property
    def supplied(self) -> float:
        """Energy put in [J]: ``electrical`` less the motor's losses and the crank's
        kinetic energy with a motor, else ``crank_work``."""
        if self.motor:
            return self.electrical - (self.copper + self.friction + self.crank_kinetic)
        return self.crank_work

    @property
    def residual(self) -> float:
        return self.supplied - (self.brake + self.bearing + self.damping + self.stored_change)

    @property
    def relative_residual(self) -> float:
        """``residual`` over the energy put in (``electrical`` with a motor)."""
        scale = self.electrical if self.motor else self.crank_work
        return self.residual / max(abs(scale), 1e-300)


@dataclasses.dataclass(frozen=True)
class CrankAverages:
    """Means over whole crank revolutions from ``t0`` to ``t1`` [s].

    ``rpm``: mean crank speed [rev/min]; ``speed_ratio``: output over crank
    advance; ``crank_power``: mean power into the springs through the clevises
    [W] (over the mean crank speed: the mean crank torque of a steady crank);
    ``current`` [A] and ``electrical_power`` [W]: the motor's means (NaN
    without a motor).
    """

    t0: float
    t1: float
    rpm: float
    speed_ratio: float
    crank_power: float
    current: float
    electrical_power: float


@dataclasses.dataclass(frozen=True)
class MotorConstants:
    """The ideal DC motor fitted to a torque-speed line.

    ``k`` torque constant [N m/A], ``R`` resistance [ohm], ``T_f`` friction
    torque [N m] (``k`` times the no-load current).
    """

    k: float
    R: float
    T_f: float


def motor_constants(params: dict) -> MotorConstants:
    """Torque constant, resistance and friction of the ideal DC motor in ``params``.

    ``motor_stall_torque`` ``Ts`` [N m] and ``motor_no_load_speed`` ``wnl``
    [rad/s] are the full-voltage (``motor_voltage`` ``V`` [V]) torque-speed line,
    ``motor_no_load_current`` ``i0`` [A] the internal friction ``T_f = k i0``. With
    ``i = (V - k w) / R`` and ``T_m = k i - T_f``, ``T_m(0) = Ts`` and ``T_m(wnl) =
    0`` give ``R = (V - k wnl) / i0`` and ``wnl i0 k**2 + Ts wnl k - Ts V = 0``, whose
    positive root is ``k`` (defaults: 12 V, 4.97 N m, 2045 rpm, 2.1 A).
    """
    V = float(params.get("motor_voltage", 12.0))
    Ts = float(params.get("motor_stall_torque", 4.97))
    wnl = float(params.get("motor_no_load_speed", 214.15189))
    i0 = float(params.get("motor_no_load_current", 2.1))
    if min(V, Ts, wnl, i0) <= 0.0:
        raise ValueError("the reference's motor needs positive voltage, stall torque, "
                         "no-load speed and no-load current")
    b = Ts * wnl
    k = 2.0 * Ts * V / (b + math.sqrt(b * b + 4.0 * wnl * i0 * Ts * V))  # no cancellation
    return MotorConstants(k=k, R=(V - k * wnl) / i0, T_f=k * i0)


class _Model:
    """Parameters and the mode-wise equations; state
    ``y = [ths (n), ws (n), tho, wo, crank_work, brake, bearing, damping]``, with a
    motor followed by ``[th2, w2, charge, electrical, copper, friction]`` (crank
    angle of unit 0 [rad] and speed [rad/s], the integrals of the current [C] and
    of the powers [J] of :class:`EnergyBalance`)."""

    def __init__(self, params: dict, rpm: float, brake_torque: float, n_units: int,
                 ripple: float = 0.0, motor: dict | None = None):
        f = {k: float(params[k]) for k in (
            "r1", "r2", "r3", "r4", "J_sprag", "J_out", "k_spring", "c_spring",
            "bearing_tau0", "bearing_tau_sat", "bearing_w_sat")}
        self.r1, self.r2, self.r3, self.r4 = f["r1"], f["r2"], f["r3"], f["r4"]
        self.J_s = f["J_sprag"]
        self.J_o = f["J_out"] + float(params.get("J_load", 0.0))  # the driven machine's too
        # loads beyond the brake: viscous c_v wo and fan c_f wo |wo| (zero at rest)
        self.c_v = float(params.get("load_viscous", 0.0))
        self.c_f = float(params.get("load_fan", 0.0))
        self.k, self.c = f["k_spring"], f["c_spring"]
        curve = params.get("spring_deflection")
        self.curve = None
        if curve is not None:  # over both sides: a table from 0 is mirrored (odd)
            xs, ts = np.asarray(curve, float), np.asarray(params["spring_torque"], float)
            if not np.any((xs == 0.0) & (ts == 0.0)) or xs[0] > 0.0:
                raise ValueError("the reference's spring table must pass through (0, 0)")
            if xs[0] == 0.0:
                xs, ts = np.concatenate([-xs[:0:-1], xs]), np.concatenate([-ts[:0:-1], ts])
            self.curve = (xs, ts)
        # the backstop: K w log(1 + exp((d - gap) / w)) on the driving side
        self.bs_k = float(params.get("backstop_stiffness", 0.0))
        self.bs_gap = float(params.get("backstop_gap", 0.1))
        self.bs_w = float(params.get("backstop_width", 0.005))
        # the base's travel stops: K w log(1 + exp(overlap / w)) on the housing
        self.base_k = float(params.get("base_stiffness", 0.0))
        self.base_w = float(params.get("base_width", 0.005))
        self.ripple = float(ripple)
        self.tau0, self.tau_sat, self.w_sat = (
            f["bearing_tau0"], f["bearing_tau_sat"], f["bearing_w_sat"])
        self.brake = float(brake_torque)
        self.n = int(n_units)
        self.w2 = float(rpm) * 2.0 * math.pi / 60.0
        self.phase = 2.0 * math.pi * np.arange(self.n) / self.n
        self.motor = motor is not None
        self.m = 2 * self.n + 6  # index of th2 in the state (with a motor)
        self.size = self.m + (6 if self.motor else 0)
        if self.motor:
            duty = float(motor["duty"])
            if not 0.0 <= duty <= 1.0 or self.w2 <= 0.0 or self.ripple != 0.0:
                raise ValueError("the reference's motor needs 0 <= duty <= 1, a positive "
                                 "starting crank speed and no prescribed ripple")
            c = motor_constants(params)
            self.k_m, self.R, self.T_f = c.k, c.R, c.T_f
            self.V = duty * float(params.get("motor_voltage", 12.0))
            self.i_lim = float(params.get("motor_current_limit", 0.0))
            self.J_c = (float(params.get("motor_rotor_inertia", 1.774e-4))
                        + float(params.get("crank_inertia", 2.0e-3)))
        self.capacity = self.brake + self.tau0  # static holding torque of the output
        if self.base_k != 0.0:
            clearance = float(params.get("base_clearance", 0.3))
            lo, hi = self._rocker_range()
            self.base_lo, self.base_hi = lo - clearance, hi + clearance

    def _rocker_range(self):
        """Least and greatest rigid rocker angle [rad] over a crank turn."""
        from scipy.optimize import minimize_scalar

        def th4(a, sign):
            return sign * float(self._clevis_at(np.asarray([a]), 1.0)[0][0])

        grid = np.linspace(0.0, 2 * math.pi, 721)
        values = self._clevis_at(grid, 1.0)[0]
        out = []
        for sign, k in ((1.0, int(np.argmin(values))), (-1.0, int(np.argmax(values)))):
            r = minimize_scalar(th4, bounds=(grid[max(k - 1, 0)], grid[min(k + 1, 720)]),
                                args=(sign,), method="bounded", options={"xatol": 1e-12})
            out.append(sign * r.fun)
        return out[0], out[1]

    def base(self, ths):
        """Torque of the base's travel stops on each housing [N m] at angles ``ths``."""
        if self.base_k == 0.0:
            return 0.0 * ths
        w = self.base_w
        return self.base_k * w * (np.logaddexp(0.0, (self.base_lo - ths) / w)
                                  - np.logaddexp(0.0, (ths - self.base_hi) / w))

    def base_energy(self, ths) -> float:
        """Energy stored in the base's contacts [J] (by quadrature from inside the stops)."""
        if self.base_k == 0.0:
            return 0.0
        from scipy.integrate import quad

        mid = 0.5 * (self.base_lo + self.base_hi)
        return sum(-quad(lambda a: float(self.base(np.asarray(a))), mid, x, epsabs=1e-14,
                         epsrel=1e-12, limit=200)[0] for x in np.atleast_1d(ths))

    # --- kinematics (circle intersection, velocity by projection on the coupler) ---
    def crank(self, t, y=None):
        """Crank angle of unit 0 [rad] and crank speed [rad/s] at time ``t``, state ``y``:
        the motor's states, or prescribed, ``w2 (1 + ripple cos(w2 t))``."""
        if self.motor:
            return y[self.m], y[self.m + 1]
        return (self.w2 * t + self.ripple * np.sin(self.w2 * t),
                self.w2 * (1.0 + self.ripple * np.cos(self.w2 * t)))

    def linkage(self, t, y=None):
        """Rigid rocker angle th4k [rad] and ratio ``k24 = d th4k / d th2`` of every
        unit, and the crank speed w2 [rad/s]."""
        th2_0, w2 = self.crank(t, y)
        th4, k24 = self._clevis_at(th2_0 + self.phase, 1.0)
        return th4, k24, w2

    def clevis(self, t, y=None):
        """Rigid rocker angle th4k [rad] and speed w4k [rad/s] of every unit."""
        th4, k24, w2 = self.linkage(t, y)
        return th4, k24 * w2

    def _clevis_at(self, th2, w2):
        """Rocker angle [rad] and speed [rad/s] at crank angles ``th2``, speed ``w2``."""
        ax, ay = self.r2 * np.cos(th2), self.r2 * np.sin(th2)
        dx, dy = self.r1 - ax, -ay
        d = np.sqrt(dx * dx + dy * dy)
        ux, uy = dx / d, dy / d
        along = (self.r3**2 - self.r4**2 + d * d) / (2.0 * d)  # from A toward O4
        h = np.sqrt(self.r3**2 - along * along)
        bx = ax + along * ux - h * uy  # the intersection left of A -> O4: B above the axis
        by = ay + along * uy + h * ux
        th4 = np.arctan2(by, bx - self.r1)
        # v_B = v_A + w3 x AB with v_B = w4 x O4B; project on AB to drop w3.
        abx, aby = bx - ax, by - ay
        w4 = w2 * (-ay * abx + ax * aby) / (-by * abx + (bx - self.r1) * aby)
        return th4, w4

    def elastic(self, d):
        """Spring torque [N m] at deflection ``d`` [rad]: ``k d``, or the table over both
        sides (linear between its points and past its ends), plus the backstop."""
        return self._beam(d) + self._backstop(d)

    def _backstop(self, d):
        if self.bs_k == 0.0:
            return 0.0 * d
        return self.bs_k * self.bs_w * np.logaddexp(0.0, (d - self.bs_gap) / self.bs_w)

    def _beam(self, d):
        if self.curve is None:
            return self.k * d
        xs, ts = self.curve  # linear, carried on along the end segments
        hi = (ts[-1] - ts[-2]) / (xs[-1] - xs[-2])
        lo = (ts[1] - ts[0]) / (xs[1] - xs[0])
        return np.where(d > xs[-1], ts[-1] + hi * (d - xs[-1]),
                        np.where(d < xs[0], ts[0] + lo * (d - xs[0]), np.interp(d, xs, ts)))

    def elastic_energy(self, d) -> float:
        """Energy stored in the springs [J] at deflections ``d``: the beam's curve's
        integral, exact for the piecewise-linear table, and the backstop's (by
        quadrature from far below the gap, where its torque vanishes)."""
        stored = self._beam_energy(d)
        if self.bs_k != 0.0:
            from scipy.integrate import quad

            lo = self.bs_gap - 40 * self.bs_w
            stored += sum(quad(self._backstop, lo, x, epsabs=1e-14, epsrel=1e-12,
                               limit=200)[0] for x in np.atleast_1d(d))
        return stored

    def _beam_energy(self, d) -> float:
        if self.curve is None:
            return float(0.5 * self.k * np.sum(d**2))
        from scipy.integrate import quad

        total = 0.0
        for a in np.atleast_1d(d):  # the curve's integral from 0, its kinks as break points
            kinks = [x for x in self.curve[0] if min(a, 0.0) < x < max(a, 0.0)]
            total += quad(lambda x: float(self._beam(np.asarray(x))), 0.0, a, epsabs=1e-14,
                          epsrel=1e-12, points=kinks or None, limit=200)[0]
        return total

    def load(self, w: float) -> float:
        """Brake, viscous and fan load on the turning output [N m] (``w > 0``)."""
        return self.brake + self.c_v * w + self.c_f * w * abs(w)

    def tau(self, w: float) -> float:
        """Bearing drag magnitude [N m] at speed ``w``."""
        return self.tau0 + (self.tau_sat - self.tau0) * min(abs(w) / self.w_sat, 1.0)

    def current(self, w2):
        """Motor current [A] at crank speed ``w2`` [rad/s], within the limit if any."""
        i = (self.V - self.k_m * w2) / self.R
        return np.clip(i, -self.i_lim, self.i_lim) if self.i_lim > 0.0 else i

    # --- mode equations ---
    def forces(self, t, y, mode: Mode):
        """Torques on the housings (spring and base), clevis state, output
        acceleration, clutch torques, the spring torques alone and the crank
        torque they need ``sum k24 T_spring`` [N m]."""
        n = self.n
        th4, k24, w2 = self.linkage(t, y)
        w4 = k24 * w2
        spring = self.elastic(th4 - y[:n]) + self.c * (w4 - y[n:2 * n])
        T = spring + self.base(y[:n])
        L = np.asarray(mode.locked)
        if mode.stuck:
            a = 0.0
        else:
            a = (T[L].sum() - self.load(y[2 * n + 1]) - self.tau(y[2 * n + 1])) / (
                self.J_o + L.sum() * self.J_s)
        Tc = np.where(L, T - self.J_s * a, 0.0)
        return T, th4, w4, a, Tc, spring, float(np.dot(k24, spring))

    def rhs(self, t, y, mode: Mode):
        n = self.n
        T, _, w4, a, _, spring, T_in = self.forces(t, y, mode)
        ws, wo = y[n:2 * n], y[2 * n + 1]
        dy = np.empty_like(y)
        dy[:n] = ws
        dy[n:2 * n] = np.where(np.asarray(mode.locked), a, T / self.J_s)
        dy[2 * n] = wo
        dy[2 * n + 1] = a
        dy[2 * n + 2] = np.dot(spring, w4)
        dy[2 * n + 3] = self.load(wo) * wo
        dy[2 * n + 4] = self.tau(wo) * wo
        dy[2 * n + 5] = self.c * np.dot(w4 - ws, w4 - ws)
        if self.motor:
            m, w2 = self.m, y[self.m + 1]
            i = self.current(w2)
            dy[m] = w2
            dy[m + 1] = (self.k_m * i - self.T_f - T_in) / self.J_c
            dy[m + 2] = i
            dy[m + 3] = (self.R * i + self.k_m * w2) * i  # V i unless limited
            dy[m + 4] = self.R * i * i
            dy[m + 5] = self.T_f * w2
        return dy

    def stored(self, t, y) -> float:
        """Spring and base potential plus kinetic energy [J]."""
        n = self.n
        th4, _ = self.clevis(t, y)
        return float(self.elastic_energy(th4 - y[:n]) + self.base_energy(y[:n])
                     + 0.5 * self.J_s * np.sum(y[n:2 * n] ** 2)
                     + 0.5 * self.J_o * y[2 * n + 1] ** 2)

    def events(self, mode: Mode, t, y):
        """Terminal event functions of a mode started at ``(t, y)``, and their meaning."""
        n = self.n
        evs, kinds = [], []

        def add(fun, direction, kind):
            fun.terminal, fun.direction = True, direction
            evs.append(fun)
            kinds.append(kind)

        for i in range(n):
            if mode.locked[i]:
                add(lambda t, y, i=i: self.forces(t, y, mode)[4][i], -1, ("release", i))
            else:
                add(lambda t, y, i=i: y[n + i] - y[2 * n + 1], 1, ("engage", i))
        if mode.stuck:
            if any(mode.locked):
                L = np.asarray(mode.locked)
                add(lambda t, y: self.forces(t, y, mode)[0][L].sum() - self.capacity, 1,
                    ("breakaway", -1))
        else:
            add(lambda t, y: y[2 * n + 1], -1, ("stop", -1))
            # the corner of the bearing law: the next crossing is back across it
            above = y[2 * n + 1] - self.w_sat
            if abs(above) < 1e-9 * self.w_sat:  # started on it
                above = self.forces(t, y, mode)[3]  # about to be on this side
            add(lambda t, y: y[2 * n + 1] - self.w_sat, -1 if above > 0 else 1, ("kink", -1))
        if self.motor:
            m = self.m
            add(lambda t, y: y[m + 1], -1, ("crank_stop", -1))
            if self.i_lim > 0.0:  # the corners of the clipped current, as the bearing's
                for w_c in ((self.V - self.i_lim * self.R) / self.k_m,
                            (self.V + self.i_lim * self.R) / self.k_m):
                    above = y[m + 1] - w_c
                    if abs(above) < 1e-9 * abs(w_c):
                        above = self.rhs(t, y, mode)[m + 1]
                    add(lambda t, y, w_c=w_c: y[m + 1] - w_c, -1 if above > 0 else 1,
                        ("kink", -1))
        return evs, kinds

    def consistent(self, t, y, mode: Mode, candidates) -> bool:
        """Clutch torques >= 0, free candidates not overtaking, output law obeyed."""
        T, _, _, a, Tc, _, _ = self.forces(t, y, mode)
        for i in candidates:
            if mode.locked[i] and Tc[i] < -_TOL_TORQUE:
                return False
            if not mode.locked[i] and T[i] - self.J_s * a > _TOL_TORQUE:
                return False
        if mode.stuck:
            return T[np.asarray(mode.locked)].sum() - self.capacity <= _TOL_TORQUE
        return y[2 * self.n + 1] > 0.0 or a * self.J_o >= -_TOL_TORQUE

    def settle(self, t, y, hint: Mode) -> tuple[Mode, np.ndarray]:
        """Snap speeds that meet at a switch and choose the consistent next mode.

        Speeds the ``hint`` (the mode the event asked for) makes equal are
        snapped exactly, others within ``_TOL_SPEED``. Among consistent modes
        the one closest to ``hint`` wins; ties only arise where the choice does
        not change the accelerations.
        """
        n = self.n
        y = y.copy()
        if hint.stuck or y[2 * n + 1] <= _TOL_SPEED:
            y[2 * n + 1] = 0.0
        wo = y[2 * n + 1]
        candidates = [i for i in range(n)
                      if hint.locked[i] or y[n + i] >= wo - _TOL_SPEED]
        y[[n + i for i in candidates]] = wo
        options = []
        for sub in itertools.product((False, True), repeat=len(candidates)):
            locked = [False] * n
            for i, s in zip(candidates, sub):
                locked[i] = s
            for stuck in ((True, False) if wo == 0.0 else (False,)):
                m = Mode(tuple(locked), stuck)
                if self.consistent(t, y, m, candidates):
                    options.append(m)
        if not options:
            raise RuntimeError(f"hard-switching reference: no consistent mode at t = {t:.9g} s")

        def distance(m):
            return sum(a != b for a, b in zip(m.locked, hint.locked)) + (m.stuck != hint.stuck)

        return min(options, key=distance), y


@dataclasses.dataclass
class HardResult:
    """Trajectory of the reference.

    Attributes:
        t: times [s], shape (m,).
        ths, ws: housing angles [rad] and speeds [rad/s], shape (m, n_units).
        tho, wo: output angle [rad] and speed [rad/s], shape (m,).
        th2, w2: crank angle of unit 0 [rad] and crank speed [rad/s], shape (m,)
            (the motor's states, or the prescribed motion).
        switches: mode switches in time order (:class:`Switch`).
        rpm, n_units: the operating point (with a motor ``rpm`` is the starting
            crank speed).
    """

    t: np.ndarray
    ths: np.ndarray
    ws: np.ndarray
    tho: np.ndarray
    wo: np.ndarray
    th2: np.ndarray
    w2: np.ndarray
    switches: list[Switch]
    rpm: float
    n_units: int
    _model: _Model = dataclasses.field(repr=False)
    _segments: list = dataclasses.field(repr=False)  # (t0, t1, dense output), t1 > t0

    def state_at(self, t: float) -> np.ndarray:
        """Full state vector at time ``t`` (dense output of the mode containing it)."""
        starts = [s[0] for s in self._segments]
        j = max(bisect.bisect_right(starts, t) - 1, 0)
        return self._segments[j][2](min(max(t, self._segments[0][0]), self._segments[-1][1]))

    def output_angle(self, t: float) -> float:
        return float(self.state_at(t)[2 * self.n_units])

    def crank_angle(self, t: float) -> float:
        """Crank angle of unit 0 [rad]."""
        return float(self._model.crank(t, self.state_at(t))[0])

    @property
    def period(self) -> float:
        """One crank revolution at ``rpm`` [s] (with a motor: at the starting speed)."""
        return 60.0 / self.rpm

    def crank_revolution_times(self) -> np.ndarray:
        """Times [s] at which unit 0's crank angle passes 0, 2 pi, 4 pi, ... (from
        ``t = 0``, crank angle 0), found on the dense output (the crank turns forward)."""
        from scipy.optimize import brentq

        t_end = self._segments[-1][1]
        th2_end = self.crank_angle(t_end)
        times = [self._segments[0][0]]
        for k in range(1, int(math.floor(th2_end / (2.0 * math.pi) + 1e-9)) + 1):
            target = 2.0 * math.pi * k
            if th2_end <= target:  # the last turn ends at t_end (rounding)
                times.append(t_end)
            else:
                times.append(brentq(lambda s: self.crank_angle(s) - target, times[-1], t_end,
                                    xtol=1e-14, rtol=4 * np.finfo(float).eps))
        return np.asarray(times)

    def revolution_averages(self, k: int) -> CrankAverages:
        """Means over the last ``k`` whole crank revolutions (:class:`CrankAverages`)."""
        times = self.crank_revolution_times()
        if not 1 <= k < len(times):
            raise ValueError(f"{k} revolutions asked for, {len(times) - 1} in the run")
        t0, t1 = float(times[-k - 1]), float(times[-1])
        y0, y1 = self.state_at(t0), self.state_at(t1)
        dt, d = t1 - t0, y1 - y0
        advance = self.crank_angle(t1) - self.crank_angle(t0)
        model = self._model
        m = model.m
        return CrankAverages(
            t0=t0, t1=t1, rpm=advance / dt * 60.0 / (2.0 * math.pi),
            speed_ratio=float(d[2 * self.n_units]) / advance,
            crank_power=float(d[2 * self.n_units + 2]) / dt,
            current=float(d[m + 2]) / dt if model.motor else math.nan,
            electrical_power=float(d[m + 3]) / dt if model.motor else math.nan)

    def speed_ratio(self, t0: float, t1: float) -> float:
        """Output rotation over crank rotation between ``t0`` and ``t1``."""
        return (self.output_angle(t1) - self.output_angle(t0)) / (
            self.crank_angle(t1) - self.crank_angle(t0))

    def cycle_speed_ratios(self) -> np.ndarray:
        """Speed ratio of each whole crank revolution from t = 0."""
        tho = np.array([self.output_angle(s) for s in self.crank_revolution_times()])
        return np.diff(tho) / (2.0 * math.pi)

    def energy(self, t0: float, t1: float) -> EnergyBalance:
        """Energy flows between ``t0`` and ``t1`` (see :class:`EnergyBalance`)."""
        n, model = self.n_units, self._model
        y0, y1 = self.state_at(t0), self.state_at(t1)
        d = y1 - y0
        motor = {}
        if model.motor:
            m = model.m
            motor = dict(electrical=float(d[m + 3]), copper=float(d[m + 4]),
                         friction=float(d[m + 5]), motor=True,
                         crank_kinetic=0.5 * model.J_c * float(y1[m + 1]**2 - y0[m + 1]**2))
        return EnergyBalance(
            crank_work=float(d[2 * n + 2]), brake=float(d[2 * n + 3]),
            bearing=float(d[2 * n + 4]), damping=float(d[2 * n + 5]),
            stored_change=model.stored(t1, y1) - model.stored(t0, y0), **motor)


def rigid_clevis(params: dict, rpm: float, t, n_units: int = 1):
    """Rigid rocker angle th4k [rad] and speed w4k [rad/s] of each unit at times ``t`` [s].

    ``t`` of shape (m, 1) gives arrays of shape (m, n_units).
    """
    return _Model(params, rpm, 0.0, n_units).clevis(np.asarray(t, dtype=float))


def simulate_hard(params: dict, rpm: float, brake_torque: float, t_end: float,
                  n_units: int = 1, rtol: float = 1e-10, atol: float = 1e-12,
                  t_save=None, ripple: float = 0.0, start=None,
                  motor: dict | None = None) -> HardResult:
    """Run the ideal-clutch reference from rest (docs/model.md section 2) to ``t_end`` [s].

    Args:
        params: plain parameter values by canonical name (e.g.
            ``bcvt_jax.Params().to_dict()``); ``brake_torque`` and ``n_units``
            in it are ignored in favour of the arguments.
        rpm: crank speed [rev/min] (the starting one with a motor). brake_torque:
            brake sliding torque [N m].
        n_units: sprag units at crank phases ``2 pi i / n_units``.
        rtol, atol: DOP853 tolerances.
        t_save: times [s] to report the state at; default: every solver step.
        ripple: relative crank-speed ripple once per turn, ``dth2/dt = w2 (1 +
            ripple cos(w2 t))``. A tabulated spring is taken from ``params``
            (``spring_deflection``, ``spring_torque``: through (0, 0), from 0 mirrored or from a
            negative deflection over both sides).
        start: ``(ths, ws, wo)`` to start from instead of rest (housings at the
            clevis, still output); with a motor optionally ``(ths, ws, wo, w2)``.
        motor: ``{"duty": d}`` to drive the crank by the DC motor (module
            docstring) at PWM duty ``0 <= d <= 1`` from crank angle 0 at ``rpm``;
            its constants from ``params``: ``motor_voltage`` [V, 12],
            ``motor_stall_torque`` [N m, 4.97], ``motor_no_load_speed`` [rad/s,
            214.15189], ``motor_no_load_current`` [A, 2.1], ``motor_rotor_inertia``
            [kg m^2, 1.774e-4], ``crank_inertia`` [kg m^2, 2e-3],
            ``motor_current_limit`` [A, 0: none]; no ``ripple`` with it.
    """
    model = _Model(params, rpm, brake_torque, n_units, ripple, motor)
    n, m = model.n, model.m
    y = np.zeros(model.size)
    if model.motor:
        y[m + 1] = model.w2
    y[:n] = model.clevis(0.0, y)[0]
    if start is not None:
        if len(start) not in ((3, 4) if model.motor else (3,)):
            raise ValueError("start is (ths, ws, wo), or (ths, ws, wo, w2) with a motor")
        y[:n], y[n:2 * n], y[2 * n + 1] = (np.asarray(a, float) for a in start[:3])
        if len(start) == 4:
            y[m + 1] = float(start[3])
    t = 0.0
    mode, y = model.settle(t, y, Mode((False,) * n, bool(y[2 * n + 1] <= 0.0)))
    segments, switches, steps = [], [], []
    zero_length = 0
    while True:
        evs, kinds = model.events(mode, t, y)
        sol = solve_ivp(lambda s, x: model.rhs(s, x, mode), (t, t_end), y, method="DOP853",
                        rtol=rtol, atol=atol, events=evs, dense_output=True)
        if sol.status < 0:
            raise RuntimeError(f"hard-switching reference: {sol.message} at t = {t:.9g} s")
        t_new = float(sol.t[-1])
        if t_new > t:
            segments.append((t, t_new, sol.sol))
            steps.append((sol.t, sol.y))
            zero_length = 0
        else:
            zero_length += 1
            if zero_length > _MAX_ZERO_LENGTH:
                raise RuntimeError(f"hard-switching reference: chattering at t = {t:.9g} s")
        t, y = t_new, sol.y[:, -1]
        if sol.status == 0:
            break
        kind, unit = next(k for k, te in zip(kinds, sol.t_events) if len(te))
        if kind == "crank_stop":
            raise RuntimeError(f"hard-switching reference: the motor stalls at t = {t:.9g} s")
        locked, stuck = list(mode.locked), mode.stuck
        if kind in ("engage", "release"):
            locked[unit] = kind == "engage"
        elif kind in ("stop", "breakaway"):
            stuck = kind == "stop"
        new, y = model.settle(t, y, Mode(tuple(locked), stuck))
        crank = [math.degrees(model.crank(t, y)[0] + model.phase[i]) % 360.0
                 for i in range(n)]
        for i in range(n):
            if new.locked[i] != mode.locked[i]:
                switches.append(Switch(t, "engage" if new.locked[i] else "release", i, crank[i]))
        if new.stuck != mode.stuck:
            switches.append(Switch(t, "stop" if new.stuck else "breakaway", -1, crank[0]))
        mode = new

    result = HardResult(t=np.empty(0), ths=np.empty((0, n)), ws=np.empty((0, n)),
                        tho=np.empty(0), wo=np.empty(0), th2=np.empty(0), w2=np.empty(0),
                        switches=switches, rpm=float(rpm), n_units=n, _model=model,
                        _segments=segments)
    if t_save is None:
        ts = np.concatenate([s[0] for s in steps])
        ys = np.concatenate([s[1] for s in steps], axis=1)
    else:
        ts = np.asarray(t_save, dtype=float)
        ys = np.stack([result.state_at(s) for s in ts], axis=1) if ts.size else np.empty(
            (model.size, 0))
    result.t, result.ths, result.ws = ts, ys[:n].T, ys[n:2 * n].T
    result.tho, result.wo = ys[2 * n], ys[2 * n + 1]
    result.th2, result.w2 = model.crank(ts, ys)
    return result
