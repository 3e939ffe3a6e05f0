"""Following the periodic orbit along the crank speed (or the brake torque): folds,
coexisting orbits, period doublings (docs/model.md section 2, continuation).

Point-by-point solves find one orbit at each speed. Where the response curve
folds over, two stable orbits coexist with an unstable one between them, and
which one the rig shows depends on how it got there: the "jumps" of the seed's
measured speed ratio. :func:`continue_orbits` follows the branch of periodic
orbits through such folds by pseudo-arclength continuation of the fixed point
of the revolution map ``P(x, lambda) = x``:

- predictor: a step ``ds`` along the branch's tangent, the null vector of
  ``[P_x - I, P_lambda]`` (in variables scaled by the orbit's size and by the
  range of ``lambda``), oriented as the last one;
- corrector: Newton's method on ``P(x, lambda) - x = 0`` together with
  ``t . (z - z_predicted) = 0``, with exact derivatives (:func:`map_derivatives`);
- step control: ``ds`` grows after quick corrections, halves after slow or
  failed ones or where the tangent turns too far in one step.

Along the branch the Floquet multipliers (eigenvalues of ``P_x``) give its
stability, and sign changes between accepted points locate the bifurcations:
``det(P_x - I)`` (a real multiplier through +1: a **fold** where ``lambda``
turns back, a branch point otherwise), ``det(P_x + I)`` (through -1: a
**period doubling**), the largest modulus through 1 with neither (a complex
pair: a **torus**, Neimark-Sacker). Each is placed by linear interpolation of
its test function between the two points. From each period doubling the
period-2 branch is followed on the two-revolution map, started from the
point-wise period-2 search just past it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ._errors import ParameterError, failed
from ._model.params import Params
from ._simulate import _call, _over_points, periodic_state
from ._solve.orbit import map_derivatives

#: Kinds of :class:`Bifurcation`, in the words of the table.
KINDS = ("fold", "period_doubling", "torus", "branch_point")


@_over_points("continuation step")
def _step(p, drive, x, *, o, revolutions, along):
    y, jac, dlam, advance, result = map_derivatives(x, p, drive, o, revolutions, along)
    return (y, jac, dlam, advance), result


@dataclasses.dataclass(frozen=True)
class Bifurcation:
    """A change of the branch's stability between two of its points.

    Attributes: kind (one of :data:`KINDS`), rpm [rev/min], brake_torque [N m],
    speed_ratio [-] at it (interpolated), branch (index in
    :attr:`Continuation.branches`) and index (the point after it on the branch).
    """

    kind: str
    rpm: float
    brake_torque: float
    speed_ratio: float
    branch: int
    index: int


@dataclasses.dataclass(frozen=True)
class Branch:
    """Orbits along one branch, in the order followed (numpy arrays, one per point).

    Attributes: period (1 or 2 crank revolutions), rpm [rev/min], brake_torque
    [N m], speed_ratio [-] (mean over the period), multiplier (largest Floquet
    multiplier modulus [-]), stable (multiplier < 1), x (reduced states at the
    cycle's start, see :class:`~bcvt_jax.Orbit`), fold_test and flip_test
    (``det(P_x - I)``, ``det(P_x + I)``: their signs change at folds and period
    doublings), ended (why the branch stops).
    """

    period: int
    rpm: np.ndarray
    brake_torque: np.ndarray
    speed_ratio: np.ndarray
    multiplier: np.ndarray
    x: np.ndarray
    fold_test: np.ndarray
    flip_test: np.ndarray
    ended: str

    @property
    def stable(self) -> np.ndarray:
        return self.multiplier < 1.0


@dataclasses.dataclass(frozen=True)
class Continuation:
    """Result of :func:`continue_orbits`: the period-1 branch first, then any
    period-2 branches, and the bifurcations found on them."""

    branches: list[Branch]
    bifurcations: list[Bifurcation]
    along: str

    followers: list = dataclasses.field(default_factory=list, repr=False, compare=False)

    def orbits_at(self, value: float, branch: int = 0) -> list[dict]:
        """Every orbit of ``branch`` at ``value`` of the continuation parameter,
        solved there by Newton's method from the branch between its two nearest
        points: a list of ``{"speed_ratio", "multiplier", "stable", "x"}`` in the
        branch's order. Several where orbits coexist (two stable ones and the
        unstable one between them, between two folds)."""
        b, follower = self.branches[branch], self.followers[branch]
        lam = b.rpm if self.along == "rpm" else b.brake_torque
        out = []
        for i in range(lam.size - 1):
            if not min(lam[i], lam[i + 1]) <= value <= max(lam[i], lam[i + 1]) or (
                    lam[i] == lam[i + 1]):
                continue
            w = (value - lam[i]) / (lam[i + 1] - lam[i])
            x = b.x[i] + w * (b.x[i + 1] - b.x[i])
            for _ in range(10):
                (y, jac, _, adv), ok = follower.evaluate(x, value)
                if not ok:
                    break
                scale = 1.0 + np.abs(x)
                if np.max(np.abs(y - x) / scale) < follower.tol:
                    mult = float(np.max(np.abs(np.linalg.eigvals(jac))))
                    if not any(np.max(np.abs(o["x"] - x) / scale) < 1e-4 for o in out):
                        out.append(dict(speed_ratio=adv / (2 * np.pi * b.period),
                                        multiplier=mult, stable=mult < 1.0, x=x))
                    break
                x = x - np.linalg.solve(jac - np.eye(x.size), y - x)
        return out


#: Smallest arclength step (fraction of the range). At a corner of the branch (a
#: clutch engagement that appears within the cycle: the smoothed clutch makes the
#: map smooth but sharply bent) the tangent may turn at once; it is accepted there.
_DS_MIN = 1e-4


class _Follower:
    """Pseudo-arclength continuation of one branch (see the module docstring)."""

    def __init__(self, params, along, fixed, bounds, revolutions, opts, tol, max_points,
                 ds, ds_max, progress):
        self.params, self.along, self.fixed = params, along, float(fixed)
        self.lo, self.hi = bounds
        self.m, self.opts, self.tol = revolutions, opts, tol
        self.max_points, self.ds0, self.ds_max, self.progress = max_points, ds, ds_max, progress
        self.s_lam = self.hi - self.lo

    def point(self, lam):
        return (lam, self.fixed) if self.along == "rpm" else (self.fixed, lam)

    def evaluate(self, x, lam):
        rpm, torque = self.point(lam)
        if not (rpm > 0 and torque >= 0):  # outside the model's operating points
            return (None,) * 4, False
        (y, jac, dlam, adv), result = _call(_step, self.params, rpm, torque, (x,), self.opts,
                                            "continuation", throw=False,
                                            revolutions=self.m, along=self.along)
        ok = not bool(np.asarray(failed(result))) and np.all(np.isfinite(jac))
        return (np.asarray(y), np.asarray(jac), np.asarray(dlam), float(adv)), ok

    def scaled(self, jac, dlam, sx):
        """``[map_x - I, map_lambda]`` in the scaled variables: (n, n + 1)."""
        eye = np.eye(jac.shape[0])
        return np.column_stack([(jac - eye) * sx[None, :] / sx[:, None], dlam * self.s_lam / sx])

    def tangent(self, jac, dlam, sx, previous):
        t = np.linalg.svd(self.scaled(jac, dlam, sx))[2][-1]
        return t if previous is None or t @ previous >= 0 else -t

    def correct(self, z_pred, t, sx, reach):
        """Newton's method for the orbit nearest ``z_pred`` across ``t``: (z,
        evaluation, iterations), or None where it fails or lands further than
        ``reach`` from ``z_pred`` (it jumped: the step is too long)."""
        z = z_pred.copy()
        n = z.size - 1
        for k in range(1, 8):
            x, lam = z[:n] * sx, z[n] * self.s_lam
            (y, jac, dlam, adv), ok = self.evaluate(x, lam)
            if not ok:
                return None
            f = (y - x) / sx
            if np.max(np.abs(f)) < self.tol:
                return (z, (y, jac, dlam, adv), k) if np.linalg.norm(z - z_pred) <= reach else None
            a = np.vstack([self.scaled(jac, dlam, sx), t])
            dz = np.linalg.solve(a, -np.append(f, t @ (z - z_pred)))
            if not np.all(np.isfinite(dz)):
                return None
            z = z + dz
        return None

    def refine(self, z, t, sx, jac, new, ds):
        """The step from ``z`` to ``new = (z1, jac1, advance1)`` with, where a test
        function changes sign over it, the points that bracket its zero to 1e-3 of
        the step (regula falsi on the step length, Illinois' variant), in order:
        a list of ``(z, jac, advance)`` ending with ``new``."""
        g0, g1 = _tests(jac), _tests(new[1])
        changed = np.flatnonzero(np.sign(g0) != np.sign(g1))
        if changed.size == 0:
            return [new]
        k = changed[0]
        lo, hi, g_lo, g_hi = 0.0, ds, g0[k], g1[k]
        inner, side = [], 0
        for _ in range(12):
            if hi - lo < 1e-3 * ds:
                break
            d = lo + (hi - lo) * g_lo / (g_lo - g_hi)
            d = min(max(d, lo + 0.05 * (hi - lo)), hi - 0.05 * (hi - lo))
            found = self.correct(z + d * t, t, sx, d)
            if found is None:
                break
            q = (found[0], found[1][1], found[1][3])
            g = _tests(q[1])[k]
            inner.append((d, q))
            if np.sign(g) == np.sign(g_lo):
                lo, g_lo = d, g
                g_hi = g_hi / 2 if side == -1 else g_hi  # Illinois: the stale end halves
                side = -1
            else:
                hi, g_hi = d, g
                g_lo = g_lo / 2 if side == 1 else g_lo
                side = 1
        return [q for _, q in sorted(inner, key=lambda e: e[0])] + [new]

    def follow(self, x0, lam0, direction):
        sx = 1.0 + np.abs(x0)
        n = x0.size
        z = np.append(x0 / sx, lam0 / self.s_lam)
        (y, jac, dlam, adv), ok = self.evaluate(x0, lam0)
        if not ok:
            raise ParameterError("continuation: the start orbit could not be evaluated")
        t = self.tangent(jac, dlam, sx, None)
        t = t if t[-1] * direction >= 0 else -t
        points = [(z * np.append(sx, self.s_lam), jac, adv)]
        ds, ended = self.ds0, f"{self.max_points} points reached"
        while len(points) < self.max_points:
            found = self.correct(z + ds * t, t, sx, ds)
            turned = False
            if found is not None:
                z1, (y, jac1, dlam1, adv1), iters = found
                t1 = self.tangent(jac1, dlam1, sx, t)
                turned = t1 @ t < 0.9  # too far in one step, unless at a corner
            if found is None or (turned and ds > 4 * _DS_MIN):
                if ds <= _DS_MIN:
                    ended = "no orbit found a minimal step on (the branch ends or breaks off)"
                    break
                ds = max(0.5 * ds, _DS_MIN)
                continue
            for q in self.refine(z, t, sx, jac, (z1, jac1, adv1), ds):
                points.append((q[0] * np.append(sx, self.s_lam), q[1], q[2]))
            z, t, jac = z1, t1, jac1
            ds = min(ds * 2.0, self.ds_max) if iters <= 3 else ds * (0.7 if iters >= 5 else 1)
            lam = z[n] * self.s_lam
            if self.progress and len(points) % 10 == 0:
                print(f"continuation: period {self.m}, point {len(points)}, "
                      f"{self.along} {lam:.4g}, step {ds:.3g}", flush=True)
            if not self.lo <= lam <= self.hi:
                ended = f"left the {self.along} range"
                break
        return points, ended


def continue_orbits(params: Params, rpm, brake_torque, *, along: str = "rpm",
                    tol: float = 1e-6, max_points: int = 400, step: float = 0.01,
                    max_step: float = 0.5, period_doubled: bool = True,
                    progress: bool = True, **opts) -> Continuation:
    """Follow the periodic orbit along ``rpm = (start, end)`` at ``brake_torque`` (a
    number), or along ``brake_torque = (start, end)`` at ``rpm`` with
    ``along="brake_torque"``, through folds, and find its bifurcations (module
    docstring). ``step`` and ``max_step`` are arclength steps in units of the
    range; ``tol`` the corrector's relative residual; ``opts`` the solver options
    of :func:`~bcvt_jax.simulate` (default ``rtol=1e-9, atol=1e-9``: the
    corrector needs a map smooth to well below ``tol``). With
    ``period_doubled``, the period-2 branch from each period doubling is followed
    too. Raises :class:`~bcvt_jax.ParameterError` for a bad range or where no
    orbit is found at the start."""
    if along not in ("rpm", "brake_torque"):
        raise ParameterError(f"continuation along {along!r}: give 'rpm' or 'brake_torque'")
    span = np.asarray(rpm if along == "rpm" else brake_torque, float).reshape(-1)
    fixed = np.asarray(brake_torque if along == "rpm" else rpm, float).reshape(-1)
    if span.size != 2 or fixed.size != 1 or not span[1] != span[0]:
        raise ParameterError(f"continuation along {along}: give its range as (start, end) "
                             f"and one value of the other, got {span.tolist()} and "
                             f"{fixed.tolist()}")
    opts = {"rtol": 1e-9, "atol": 1e-9, **opts}
    start, end = span
    bounds = (min(start, end), max(start, end))
    follower = _Follower(params, along, fixed[0], bounds, 1, opts, tol, max_points, step,
                         max_step, progress)
    rpm0, torque0 = follower.point(start)
    orb = periodic_state(params, rpm0, torque0, **opts)
    if int(orb.revolutions) != 1:
        raise ParameterError(f"continuation: at {rpm0:g} rpm, {torque0:g} N m the orbit has "
                             "doubled its period; start where it has period 1")
    points, ended = follower.follow(np.asarray(orb.x), start, np.sign(end - start))
    branches, followers = [_branch(follower, 1, points, ended)], [follower]
    events = _events(branches[0], 0, along)
    if period_doubled:
        for ev in [e for e in events if e.kind == "period_doubling"]:
            got = _period_two(params, follower, ev, branches[0], opts, tol, max_points, step,
                              max_step, progress)
            if got is not None:
                branches.append(got[0])
                followers.append(got[1])
                events += _events(got[0], len(branches) - 1, along)
    return Continuation(branches=branches, bifurcations=events, along=along,
                        followers=followers)


def _tests(jac):
    """The test functions at one orbit: ``det(P_x - I)``, ``det(P_x + I)`` and the
    largest multiplier modulus less 1."""
    eye = np.eye(jac.shape[0])
    return np.array([np.linalg.det(jac - eye), np.linalg.det(jac + eye),
                     np.max(np.abs(np.linalg.eigvals(jac))) - 1.0])


def _branch(follower, m, points, ended) -> Branch:
    n = points[0][0].size - 1
    z = np.array([q[0] for q in points])
    tests = np.array([_tests(q[1]) for q in points])
    lam = z[:, n]
    rpm, torque = follower.point(lam)
    return Branch(period=m, rpm=np.broadcast_to(rpm, lam.shape).astype(float),
                  brake_torque=np.broadcast_to(torque, lam.shape).astype(float),
                  speed_ratio=np.array([q[2] for q in points]) / (2 * np.pi * m),
                  multiplier=tests[:, 2] + 1.0, x=z[:, :n], fold_test=tests[:, 0],
                  flip_test=tests[:, 1], ended=ended)


def _events(b: Branch, index: int, along: str) -> list[Bifurcation]:
    """Sign changes of the test functions between consecutive points of ``b``."""
    lam = b.rpm if along == "rpm" else b.brake_torque
    out = []
    for i in range(1, lam.size):
        found = []
        if np.sign(b.fold_test[i]) != np.sign(b.fold_test[i - 1]):
            turns = i + 1 < lam.size and (lam[i + 1] - lam[i]) * (lam[i] - lam[i - 1]) < 0
            turns |= i >= 2 and (lam[i] - lam[i - 1]) * (lam[i - 1] - lam[i - 2]) < 0
            found.append(("fold" if turns else "branch_point", b.fold_test))
        if np.sign(b.flip_test[i]) != np.sign(b.flip_test[i - 1]):
            found.append(("period_doubling", b.flip_test))
        if not found and (b.multiplier[i] < 1) != (b.multiplier[i - 1] < 1):
            found.append(("torus", b.multiplier - 1.0))
        for kind, g in found:
            w = g[i - 1] / (g[i - 1] - g[i])
            at = lambda a: float(a[i - 1] + w * (a[i] - a[i - 1]))  # noqa: E731
            out.append(Bifurcation(kind=kind, rpm=at(b.rpm), brake_torque=at(b.brake_torque),
                                   speed_ratio=at(b.speed_ratio), branch=index, index=i))
    return out


def _period_two(params, one, ev, first, opts, tol, max_points, step, max_step, progress):
    """The period-2 branch from the period doubling ``ev`` of the period-1 branch
    ``first``: found point-wise just past it (where the period-1 orbit has a
    multiplier beyond -1) and followed on the two-revolution map from there, up to
    the doubling and away from it to the range's end: ``(branch, follower)``, or
    None where not found. On it a period doubling is one to period 4."""
    lam = first.rpm if one.along == "rpm" else first.brake_torque
    lam_ev = ev.rpm if one.along == "rpm" else ev.brake_torque
    # the branch's points past the doubling, at least 1 % of the range away from it
    # (right at it the period-2 orbit is the period-1 orbit): the first three
    past = [i for i in range(lam.size) if first.flip_test[i] < 0
            and abs(lam[i] - lam_ev) >= 0.01 * one.s_lam]
    past.sort(key=lambda i: abs(lam[i] - lam_ev))
    for i in past[:3]:
        rpm, torque = one.point(lam[i])
        orb = periodic_state(params, rpm, torque, throw=False, **opts)
        if int(orb.revolutions) == 2 and not bool(np.asarray(failed(orb.result))):
            break
    else:
        return None
    at = lam[i]
    side = np.sign(at - lam_ev)
    bounds = (lam_ev, one.hi) if side > 0 else (one.lo, lam_ev)
    two = _Follower(params, one.along, one.fixed, bounds, 2, opts, tol, max_points, step,
                    max_step, progress)
    back, _ = two.follow(np.asarray(orb.x), at, -side)
    # back to the doubling, not past it (there the two-revolution map's fixed point is
    # the period-1 orbit)
    back = [q for q in back if side * (q[0][-1] - lam_ev) >= 0]
    away, ended = two.follow(np.asarray(orb.x), at, side)
    return _branch(two, 2, back[::-1] + away[1:], ended), two
