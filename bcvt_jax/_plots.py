"""Every figure of the package (matplotlib, imported only when a figure is drawn):
linkage, kinematics, pseudo-static and simulated curves, traces, rig cycles,
fits and designs."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from ._io import atomic_write
from ._model.kinematics import fourbar, joint_positions, rocker_extremes
from ._model.params import Params


def draw_linkage(ax, p: Params, th2_deg, *, color="C0", alpha=1.0, label=None):
    """Draw the four-bar at crank angle ``th2_deg`` [deg] on ``ax`` (lengths in mm)."""
    o2, a, b, o4 = (np.array(pt, dtype=float) * 1e3
                    for pt in joint_positions(p, np.radians(th2_deg)))
    xs = [o2[0], a[0], b[0], o4[0]]
    ys = [o2[1], a[1], b[1], o4[1]]
    ax.plot(xs, ys, "-o", color=color, alpha=alpha, lw=2, ms=4, label=label)
    ax.plot([o2[0], o4[0]], [0, 0], color="0.4", lw=1, ls="--")
    ax.set_aspect("equal")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")


def kinematics_figure(p: Params, th2_deg):
    """Rocker angle, instantaneous speed ratio k24 and transmission angle vs crank
    angle (the seed's figs. 29, 33, 30), with the toggle positions marked."""
    fb = fourbar(p, np.radians(th2_deg))
    ext = rocker_extremes(p)
    toggles = np.degrees([float(ext.th2_bottom), float(ext.th2_top)])
    fig, axes = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
    series = [
        (np.degrees(fb.th4), "rocker angle th4 [deg]"),
        (np.asarray(fb.k24), "k24 = dth4/dth2 [-]"),
        (np.degrees(fb.mu), "transmission angle [deg]"),
    ]
    for ax, (y, label) in zip(axes, series):
        ax.plot(th2_deg, y, color="C0")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        for t in toggles:
            ax.axvline(t, color="C3", lw=0.8, ls=":")
    axes[1].axhline(0, color="0.3", lw=0.8)
    axes[0].set_title(
        f"swing {np.degrees(float(ext.swing)):.2f} deg; toggles at th2 = "
        f"{toggles[0]:.1f} and {toggles[1]:.1f} deg (dotted)"
    )
    axes[-1].set_xlabel("crank angle th2 [deg]")
    axes[-1].set_xlim(th2_deg[0], th2_deg[-1])
    fig.tight_layout()
    return fig


def pseudostatic_figure(torque, ratio, *, labels=None):
    """Speed ratio vs output torque demand (the seed's fig. 41); ``ratio`` may be
    2-D (one column per curve, named by ``labels``)."""
    ratio = np.asarray(ratio)
    ratio = ratio[:, None] if ratio.ndim == 1 else ratio
    fig, ax = plt.subplots(figsize=(6, 4))
    for j in range(ratio.shape[1]):
        ax.plot(torque, ratio[:, j], "o-", ms=3, label=None if labels is None else labels[j])
    ax.set_xlabel("brake torque [N m]")
    ax.set_ylabel("speed ratio (output / crank) [-]")
    ax.set_title("pseudo-static speed ratio")
    ax.grid(alpha=0.3)
    if labels is not None:
        ax.legend()
    fig.tight_layout()
    return fig


def design_figure(target, achieved, design: Params, reference: Params, *, curve=None):
    """Target and achieved speed ratio against brake torque per input speed, and the
    new linkage drawn beside the reference (seed) linkage at their two toggles.

    ``curve``: ``(rpm, brake_torque, speed_ratio)`` of the design on a fine torque
    grid, drawn as its curve; without it the achieved points are joined."""
    rpm = np.asarray(target.rpm)
    torque = np.asarray(target.brake_torque)
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.4))
    for j, speed in enumerate(np.unique(rpm)):
        sel = rpm == speed
        order = np.argsort(torque[sel])
        ax0.plot(torque[sel][order], np.asarray(target.speed_ratio)[sel][order], "o",
                 color=f"C{j}", mfc="none", ms=7, label=f"target {speed:.0f} rpm")
        if curve is not None:
            c_rpm, c_t, c_ratio = map(np.asarray, curve)
            on = c_rpm == speed
            ax0.plot(c_t[on], c_ratio[on], "-", color=f"C{j}", label=f"design {speed:.0f} rpm")
            ax0.plot(torque[sel][order], np.asarray(achieved)[sel][order], "x", ms=5,
                     color=f"C{j}")
        else:
            ax0.plot(torque[sel][order], np.asarray(achieved)[sel][order], "x-", ms=5,
                     color=f"C{j}", label=f"design {speed:.0f} rpm")
    ax0.set_xlabel("brake torque [N m]")
    ax0.set_ylabel("speed ratio [-]")
    ax0.set_title("target (circles) and the design (curve; crosses at the target's points)",
                  fontsize=9)
    ax0.grid(alpha=0.3)
    ax0.legend(fontsize=7)
    for p, color, label in [(reference, "0.6", "reference"), (design, "C3", "design")]:
        ext = rocker_extremes(p)
        for k, th2 in enumerate((ext.th2_bottom, ext.th2_top)):
            where = "bottom toggle (rocker at one end of its swing)" if k == 0 else "top toggle"
            draw_linkage(ax1, p, np.degrees(float(th2)), color=color, label=f"{label}, {where}",
                         alpha=1.0 if k == 0 else 0.4)
    ax1.set_title("linkages at their two toggle positions (faint: top toggle)", fontsize=9)
    ax1.legend(fontsize=7)
    fig.tight_layout()
    return fig


def pareto_figure(front, names):
    """Designs along a two-objective trade-off (``front``: DesignResults from
    :func:`~bcvt_jax.pareto_front`): the front, each point numbered, and the
    linkages at both ends and the middle drawn at their bottom toggles."""
    from ._optimise.objectives import UNITS

    a, b = (np.array([r.objectives[n] for r in front]) for n in names)
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.4))
    ax0.plot(a, b, "o", color="C0", ms=4)  # no line: the front may jump between branches
    for k in range(len(front)):
        ax0.annotate(str(k), (a[k], b[k]), fontsize=6, xytext=(3, 3), textcoords="offset points")
    ax0.set_xlabel(f"{names[0]} [{UNITS[names[0]]}]")
    ax0.set_ylabel(f"{names[1]} [{UNITS[names[1]]}]")
    ax0.set_title(f"{len(front)} designs that meet the curve: the trade-off", fontsize=9)
    ax0.grid(alpha=0.3)
    picks = sorted({0, len(front) // 2, len(front) - 1})
    for j, k in enumerate(picks):
        p = front[k].params
        draw_linkage(ax1, p, np.degrees(float(rocker_extremes(p).th2_bottom)), color=f"C{j + 1}",
                     label=f"design {k}: {names[0]} {a[k]:.4g}, {names[1]} {b[k]:.4g}")
    ax1.set_title("linkages at their bottom toggle", fontsize=9)
    ax1.legend(fontsize=7)
    fig.tight_layout()
    return fig


def _ratio_against_rpm(ax, rpm, torque, measured, model, model_label: str):
    """Speed ratio against input speed per brake torque: measured (circles) and
    the model at the same points (crosses joined), the seed's fig. 82."""
    rpm, torque, measured, model = map(np.asarray, (rpm, torque, measured, model))
    groups = np.round(torque, 1)
    for j, t in enumerate(np.unique(groups)):
        sel = groups == t
        order = np.argsort(rpm[sel])
        ax.plot(rpm[sel][order], measured[sel][order], "o", color=f"C{j}", mfc="none",
                label=f"{t:g} N m measured")
        ax.plot(rpm[sel][order], model[sel][order], "x-", color=f"C{j}", ms=4, lw=1,
                label=f"{t:g} N m {model_label}")
    ax.set_xlabel("input speed [rpm]")
    ax.set_ylabel("speed ratio [-]")
    ax.set_title(f"speed ratio: measured (circles), {model_label} (crosses)", fontsize=8)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6, ncol=2)


def _parity(ax, measured, model, *, tolerance: float | None = None, labels=()):
    """Model against measured speed ratio on the data's range, with the band of
    +-``tolerance`` (relative) and the five worst points outside it labelled."""
    measured, model = np.asarray(measured), np.asarray(model)
    ok = np.isfinite(model)
    both = np.concatenate([measured, model[ok]])
    pad = 0.05 * np.ptp(both) + 1e-6
    lim = np.array([both.min() - pad, both.max() + pad])
    ax.plot(lim, lim, color="0.5", lw=1)
    if tolerance is not None:
        ax.fill_between(lim, lim * (1 - tolerance), lim * (1 + tolerance), color="0.85",
                        label=f"within {100 * tolerance:g} %")
        miss = np.where(ok, np.abs(model / measured - 1), 0.0)
        for i in np.argsort(-miss)[:5]:
            if miss[i] > tolerance and i < len(labels):
                ax.annotate(labels[i], (measured[i], model[i]), fontsize=7,
                            xytext=(4, -3), textcoords="offset points")
        ax.legend(fontsize=7, loc="upper left")
    ax.plot(measured[ok], model[ok], "o", color="C0", ms=4)
    ax.set_xlim(lim)
    ax.set_ylim(lim)
    ax.set_xlabel("measured speed ratio [-]")
    ax.set_ylabel("model speed ratio [-]")
    ax.grid(alpha=0.3)


def fit_figure(data, model, *, max_logs: int = 6, fit=None):
    """The fit report: for each log (at most ``max_logs``) measured (dots) and fitted
    (line) output speed, output angle and housing angle, with the residual
    (measured - model) below each; then speed ratio measured against fitted across
    the logs (the seed's figs. 80-82). ``data`` is a LogData, ``model`` its model
    channels; ``fit`` (the :class:`~bcvt_jax.FitResult`) adds the fitted values'
    correlations and names what the logs cannot determine."""
    tho, wo, ths, ratio = (np.asarray(a) for a in model)
    n = min(len(data.names), max_logs)
    channels = [
        ("output speed [rad/s]", np.asarray(data.omega_out), wo, 1.0),
        ("output angle [deg]", np.asarray(data.theta_out), tho, 180 / np.pi),
        ("housing angle [deg]", np.asarray(data.theta4), ths, 180 / np.pi),
    ]
    fig = plt.figure(figsize=(12, 3.3 * n + 4.0))
    outer = fig.add_gridspec(n + 1, 1, height_ratios=[1] * n + [1.25], hspace=0.42)
    x_label = "time in cycle [s]" if data.window == "steady" else "time [s]"
    for i in range(n):
        ts = np.asarray(data.ts[i])
        title = (f"{data.names[i]}: {float(data.rpm[i]):.0f} rpm, "
                 f"{float(data.brake_torque[i]):.2f} N m")
        inner = outer[i].subgridspec(2, 3, height_ratios=[2, 1], hspace=0.06, wspace=0.3)
        for k, (label, meas, sim, unit) in enumerate(channels):
            ax = fig.add_subplot(inner[0, k])
            res = fig.add_subplot(inner[1, k], sharex=ax)
            ax.plot(ts, meas[i] * unit, ".", ms=1.5, color="0.55", label="measured")
            ax.plot(ts, sim[i] * unit, "-", color="C3", lw=1.0, label="fitted model", zorder=3)
            res.plot(ts, (meas[i] - sim[i]) * unit, "-", color="C0", lw=0.6)
            res.axhline(0, color="0.3", lw=0.8)
            ax.set_ylabel(label, fontsize=8)
            res.set_ylabel("meas − model", fontsize=7)
            ax.set_title(title, fontsize=8)
            ax.tick_params(labelbottom=False, labelsize=7)
            res.tick_params(labelsize=7)
            for a in (ax, res):
                a.grid(alpha=0.3)
            if i == 0 and k == 0:
                ax.legend(fontsize=7, markerscale=4)
            res.set_xlabel(x_label, fontsize=7)
    bottom = outer[n].subgridspec(1, 3, wspace=0.35)
    measured = np.asarray(data.speed_ratio)
    if data.window == "steady":
        _ratio_against_rpm(fig.add_subplot(bottom[0, 0]), data.rpm, data.brake_torque,
                           measured, ratio, "fitted model")
        _parity(fig.add_subplot(bottom[0, 1]), measured, ratio, tolerance=0.01,
                labels=[f"{float(r):.0f} rpm, {float(t):.1f} N m"
                        for r, t in zip(data.rpm, data.brake_torque)])
    if fit is not None and len(fit.free) > 1:
        ax = fig.add_subplot(bottom[0, 2])
        free = list(fit.free)
        c = np.array(fit.correlation, dtype=float)
        np.fill_diagonal(c, np.nan)  # 1 by definition
        im = ax.imshow(np.nan_to_num(c), vmin=-1, vmax=1, cmap="RdBu_r")
        for (a, b), v in np.ndenumerate(c):
            text = "" if a == b else "–" if np.isnan(v) else f"{v:+.2f}"
            ax.text(b, a, text, ha="center", va="center", fontsize=7,
                    color="w" if abs(np.nan_to_num(v)) > 0.95 else "k")
        ax.set_xticks(range(len(free)), free, rotation=30, fontsize=7, ha="right")
        ax.set_yticks(range(len(free)), free, fontsize=7)
        title = "correlations of the fitted values (|r| > 0.95: white)"
        if fit.unidentifiable:
            title += f"\nnot determined by these logs: {', '.join(fit.unidentifiable)}"
        ax.set_title(title, fontsize=8)
        fig.colorbar(im, ax=ax, shrink=0.8)
    fig.subplots_adjust(left=0.06, right=0.98, top=0.98, bottom=0.04)
    return fig


def compare_figure(cmp, *, tolerance: float = 0.01, worst: int = 2):
    """The model beside a campaign (a :class:`~bcvt_jax.Comparison`): speed ratio
    against rpm per brake torque, measured and model (the seed's fig. 82); their
    parity with the +-``tolerance`` band; and the mean cycles of the ``worst``
    logs (largest speed-ratio difference) against the model's."""
    rel = np.abs(cmp.relative_difference)
    order = [int(i) for i in np.argsort(np.nan_to_num(-rel, nan=1.0)) if np.isfinite(rel[i])]
    shown = order[:worst]
    fig, axes = plt.subplots(1 + len(shown), 2, figsize=(11, 4.2 + 3.0 * len(shown)),
                             squeeze=False)
    _ratio_against_rpm(axes[0, 0], cmp.rpm, cmp.brake_torque, cmp.measured_speed_ratio,
                       cmp.model_speed_ratio, "model")
    _parity(axes[0, 1], cmp.measured_speed_ratio, cmp.model_speed_ratio, tolerance=tolerance,
            labels=[f"{r:.0f} rpm, {t:.1f} N m" for r, t in zip(cmp.rpm, cmp.brake_torque)])
    met = int(np.sum(rel <= tolerance))
    axes[0, 1].set_title(f"{met} of {len(rel)} logs within {100 * tolerance:g} %", fontsize=9)
    tho, _, ths, _ = cmp.model
    for row, i in enumerate(shown, start=1):
        ts = np.asarray(cmp.data.ts[i])
        title = (f"{cmp.names[i]}: {cmp.rpm[i]:.0f} rpm, {cmp.brake_torque[i]:.2f} N m; "
                 f"speed ratio {100 * cmp.relative_difference[i]:+.2f} %")
        for ax, meas, sim, label, rms in [
            (axes[row, 0], cmp.data.theta4[i], ths[i], "housing angle θ4 [deg]",
             cmp.rms_theta4[i]),
            (axes[row, 1], cmp.data.theta_out[i], tho[i], "output advance [deg]",
             cmp.rms_theta_out[i]),
        ]:
            ax.plot(ts, np.degrees(np.asarray(meas)), ".", ms=2, color="0.3", label="measured")
            ax.plot(ts, np.degrees(sim), "-", color="C3", label="model")
            ax.set_ylabel(label, fontsize=8)
            ax.set_title(f"{title}; RMS {rms:.2f} deg", fontsize=8)
            ax.grid(alpha=0.3)
            ax.set_xlabel("time in cycle [s]", fontsize=8)
        axes[row, 0].legend(fontsize=7)
    fig.tight_layout()
    return fig


def sweep_figure(result, *, max_points: int = 6):
    """A sweep (:class:`~bcvt_jax.SweepResult`) over one or two varied parameters:
    with one, speed ratio against it, a line per operating point; with two, a map of
    the speed ratio over both, a panel per operating point (at most ``max_points``).
    Unsettled points (no stable orbit of one or two revolutions) are crossed; failed
    ones left blank."""
    d = result.designs
    names, values = list(d.names), np.asarray(d.values)
    ratio, settled = np.asarray(result.speed_ratio), np.asarray(result.settled)
    m = min(ratio.shape[1], max_points)
    point = [(f"{r:g} rpm, " if r > 0 else "") + f"{t:g} N m"
             for r, t in zip(result.rpm, result.brake_torque)]
    more = (f" (first {m} of {ratio.shape[1]} operating points)"
            if ratio.shape[1] > m else "")
    if len(names) == 1:
        x = values[:, 0]
        order = np.argsort(x)
        fig, ax = plt.subplots(figsize=(7, 4.5))
        for j in range(m):
            ax.plot(x[order], ratio[order, j], "o-", ms=4, color=f"C{j}", label=point[j])
            bad = order[~settled[order, j] & np.isfinite(ratio[order, j])]
            ax.plot(x[bad], ratio[bad, j], "x", ms=9, color="k")
        ax.plot([], [], "x", color="k", ms=9, label="not settled")
        ax.set_xlabel(_axis_label(names[0]))
        ax.set_ylabel("speed ratio [-]")
        ax.set_title(f"{result.model} sweep over {names[0]}{more}", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, title="operating point", title_fontsize=7)
        fig.tight_layout()
        return fig
    xs, ys = (np.unique(values[:, k]) for k in (0, 1))
    cols = min(m, 3)
    rows = -(-m // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.9 * rows), squeeze=False)
    grid = len(xs) * len(ys) == len(values)
    for j, ax in enumerate(axes.flat):
        if j >= m:
            ax.set_visible(False)
            continue
        if grid:  # a cartesian grid (--grid): a map
            z = np.full((len(ys), len(xs)), np.nan)
            ix, iy = np.searchsorted(xs, values[:, 0]), np.searchsorted(ys, values[:, 1])
            z[iy, ix] = ratio[:, j]
            im = ax.pcolormesh(xs, ys, z, shading="nearest", cmap="viridis")
            if len(xs) > 1 and len(ys) > 1 and np.isfinite(z).sum() > 3:
                cs = ax.contour(xs, ys, z, levels=6, colors="w", linewidths=0.6)
                ax.clabel(cs, fontsize=6, fmt="%.3g")
        else:  # designs from a table: scattered
            im = ax.scatter(values[:, 0], values[:, 1], c=ratio[:, j], cmap="viridis", s=30)
        bad = ~settled[:, j] & np.isfinite(ratio[:, j])
        ax.plot(values[bad, 0], values[bad, 1], "x", color="r", ms=7,
                label="not settled" if bad.any() else None)
        fig.colorbar(im, ax=ax, label="speed ratio [-]")
        ax.locator_params(axis="x", nbins=5)
        ax.set_xlabel(_axis_label(names[0]), fontsize=8)
        ax.set_ylabel(_axis_label(names[1]), fontsize=8)
        ax.set_title(point[j], fontsize=9)
        if bad.any():
            ax.legend(fontsize=7)
    fig.suptitle(f"{result.model} sweep: speed ratio over {names[0]} and {names[1]}{more}",
                 fontsize=10)
    fig.tight_layout()
    return fig


def _axis_label(name: str) -> str:
    """A parameter name with its unit (docs/model.md)."""
    from ._model.params import UNITS

    unit = UNITS.get(name)
    return f"{name} [{unit}]" if unit else name


def simulate_figure(rpm, brake_torque, speed_ratio, *, settled=None, window_speed_ratio=None,
                    params: Params | None = None, base_hit=None, period=None):
    """Settled speed ratio against input speed, one line per brake torque.

    ``settled`` (0/1 per point) crosses the points with no stable periodic orbit
    (of one or two revolutions: the rig shows an unsettled response there);
    ``window_speed_ratio``
    adds the ratio over the last cycle of the run from rest (dashed: what a short
    test shows before the spring settles); ``params`` marks the crank speeds where
    a harmonic of the crank frequency meets the free housing's resonance
    (:func:`housing_resonances`), which is where the unloaded ratio jumps;
    ``base_hit`` (0/1 per point) rings the points where a housing hits the base;
    ``period`` (per point) boxes those that settle on a period-2 orbit."""
    rpm, brake_torque, speed_ratio = map(np.asarray, (rpm, brake_torque, speed_ratio))
    fig, ax = plt.subplots(figsize=(7, 4.6))
    for j, tb in enumerate(np.unique(brake_torque)):
        m = brake_torque == tb
        order = np.argsort(rpm[m])
        r, y = rpm[m][order], speed_ratio[m][order]
        ax.plot(r, y, "o-", color=f"C{j}", ms=4, label=f"{tb:g} N m")
        if window_speed_ratio is not None:
            ax.plot(r, np.asarray(window_speed_ratio)[m][order], "--", color=f"C{j}", lw=1,
                    alpha=0.8)
        if settled is not None:
            bad = np.asarray(settled)[m][order] == 0
            ax.plot(r[bad], y[bad], "x", color="k", ms=9, mew=1.5)
        if base_hit is not None:
            hit = np.asarray(base_hit)[m][order] > 0
            ax.plot(r[hit], y[hit], "o", mfc="none", mec="r", ms=10, mew=1.5)
        if period is not None:
            two = np.asarray(period)[m][order] == 2
            ax.plot(r[two], y[two], "s", mfc="none", mec="k", ms=12, mew=1.2)
    if period is not None and np.any(np.asarray(period) == 2):
        ax.plot([], [], "s", mfc="none", mec="k", ms=12, mew=1.2,
                label="period 2 (mean of\ntwo revolutions)")
    if base_hit is not None and np.any(np.asarray(base_hit) > 0):
        ax.plot([], [], "o", mfc="none", mec="r", ms=10, mew=1.5, label="hits the base")
    if settled is not None and np.any(np.asarray(settled) == 0):
        ax.plot([], [], "x", color="k", ms=9, mew=1.5, label="not settled (no stable\n"
                "orbit of 1 or 2 revolutions)")
    if window_speed_ratio is not None:
        ax.plot([], [], "--", color="0.3", lw=1, label="last cycle of the run from rest")
    if params is not None:
        from ._model.dynamics import housing_resonances

        for n, r in housing_resonances(params, rpm):
            ax.axvline(r, color="0.5", lw=0.8, ls=":")
            ax.annotate(f"{n}× crank = housing\nresonance ({r:.0f} rpm)", (r, 1.0),
                        xycoords=("data", "axes fraction"), fontsize=6, ha="right",
                        va="top", rotation=90, color="0.35")
    ax.set_xlabel("input speed [rpm]")
    ax.set_ylabel("speed ratio (output / input) [-]")
    ax.set_title("Steady-state speed ratio")
    ax.legend(title="brake torque", fontsize=7, title_fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def continuation_figure(c, *, title: str | None = None):
    """Speed ratio along the continued branches (:class:`~bcvt_jax.Continuation`):
    stable orbits solid, unstable dashed, period-2 branches in a second colour, and
    the bifurcations marked (folds, period doublings, tori, branch points)."""
    fig, ax = plt.subplots(figsize=(7, 4.6))
    x_of = (lambda b: b.rpm) if c.along == "rpm" else (lambda b: b.brake_torque)  # noqa: E731
    for k, b in enumerate(c.branches):
        color = "C0" if b.period == 1 else "C1"
        x, y = x_of(b), b.speed_ratio
        # one line per run of equal stability, joined at the change
        edges = np.flatnonzero(np.diff(b.stable.astype(int))) + 1
        for lo, hi in zip(np.r_[0, edges], np.r_[edges, len(x)]):
            seg = slice(max(lo - 1, 0), hi)
            ax.plot(x[seg], y[seg], "-" if b.stable[lo] else "--", color=color, lw=1.6)
        ax.plot([], [], "-", color=color, label=f"period {b.period}, stable")
        if not np.all(b.stable):
            ax.plot([], [], "--", color=color, label=f"period {b.period}, unstable")
    style = {"fold": ("^", "k"), "period_doubling": ("s", "C3"), "torus": ("D", "C2"),
             "branch_point": ("v", "C4")}
    for kind, (marker, color) in style.items():
        evs = [e for e in c.bifurcations if e.kind == kind]
        if evs:
            xs = [e.rpm if c.along == "rpm" else e.brake_torque for e in evs]
            ax.plot(xs, [e.speed_ratio for e in evs], marker, color=color, ms=7, ls="none",
                    label=kind.replace("_", " ") + "".join(f"\n  {v:.4g}" for v in xs))
    ax.set_xlabel("input speed [rpm]" if c.along == "rpm" else "brake torque [N m]")
    ax.set_ylabel("speed ratio (output / input) [-]")
    ax.set_title(title or "Periodic orbits along the branch")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def trace_figure(tr, rpm: float, brake_torque: float):
    """Steady cycles of one point (a :class:`~bcvt_jax.Trace`): clevis and housing
    angles, output angle, clutch and brake torques over crank rotation."""
    deg = np.degrees
    th2 = deg(np.asarray(tr.th2)[:, 0])
    x = th2 - th2[0]
    fig, axs = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    axs[0].plot(x, deg(np.asarray(tr.th4k)[:, 0]), label="rigid clevis")
    axs[0].plot(x, deg(np.asarray(tr.ths)[:, 0]), label="sprag housing")
    axs[0].set_ylabel("angle [deg]")
    axs[0].legend()
    axs[1].plot(x, deg(np.asarray(tr.tho)), label="output angle")
    axs[1].set_ylabel("output angle [deg]")
    axs[2].plot(x, np.asarray(tr.clutch_torque)[:, 0], label="sprag clutch")
    axs[2].plot(x, np.asarray(tr.brake_torque), label="brake")
    axs[2].set_ylabel("torque [N m]")
    axs[2].set_xlabel("crank rotation from cycle start [deg]")
    axs[2].legend()
    fig.suptitle(f"Steady cycles at {rpm:g} rpm, brake {brake_torque:g} N m")
    return fig


def motor_figure(params: Params, sim, idle, *, band: float = 0.03):
    """The motor-driven rig: the settled cycle of one point (a :class:`~bcvt_jax.Simulation`
    of ``params`` with ``motor=True``) over crank rotation (crank speed with a +-``band`` band,
    armature current, motor and spring torques at the crank) and a run from rest
    with a locked output (``idle``, a :class:`~bcvt_jax.Trace`: the idling motor)."""
    from ._model.motor import motor_current

    cyc = sim.cycle
    x = np.degrees(np.asarray(cyc.th2)[:, 0] - np.asarray(cyc.th2)[0, 0])
    w2 = np.asarray(cyc.crank_speed)
    rpm = w2 * 30 / np.pi
    mean = float(sim.crank_rpm)
    fig, axs = plt.subplots(2, 2, figsize=(11, 7))
    ax = axs[0, 0]
    ax.plot(x, rpm, label="crank speed")
    ax.axhspan(mean * (1 - band), mean * (1 + band), color="C2", alpha=0.15,
               label=f"+-{100 * band:g} % (seed, measured)")
    ax.set_ylabel("crank speed [rpm]")
    ax.set_title(f"ripple +-{100 * float(sim.crank_speed_ripple):.1f} % at duty "
                 f"{float(sim.duty):.3f}")
    ax.legend(fontsize=8)
    ax = axs[1, 0]
    ax.plot(x, np.asarray(motor_current(params, sim.duty, w2)), color="C1")
    ax.set_ylabel("armature current [A]")
    ax.set_xlabel("crank rotation from cycle start [deg]")
    ax.set_title(f"mean {float(sim.motor_current_mean):.2f} A; efficiency: motor "
                 f"{float(sim.motor_efficiency):.2f}, transmission {float(sim.efficiency):.2f}, "
                 f"overall {float(sim.overall_efficiency):.2f}", fontsize=9)
    ax = axs[0, 1]
    ax.plot(x, np.asarray(cyc.motor_torque), label="motor")
    ax.plot(x, np.asarray(cyc.input_torque).sum(axis=-1), label="springs, through the linkage")
    ax.set_ylabel("torque at the crank [N m]")
    ax.set_xlabel("crank rotation from cycle start [deg]")
    ax.legend(fontsize=8)
    ax = axs[1, 1]
    t = np.asarray(idle.t)
    ax.plot(t, np.asarray(idle.crank_speed) * 30 / np.pi, label="crank")
    ax.plot(t, np.asarray(idle.wo) * 30 / np.pi, label="output")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("speed [rpm]")
    ax.set_title("idling: full duty, output locked by the brake", fontsize=9)
    ax.legend(fontsize=8)
    for a in axs.flat:
        a.grid(alpha=0.3)
    fig.suptitle(f"DC motor drive at {mean:.0f} rpm, brake {float(sim.brake_torque):g} N m")
    fig.tight_layout()
    return fig


def plot_cycles(log, title: str | None = None):
    """Figure of the cycles over crank angle (like the seed's figs. 73 and 76):
    housing and output angles, speeds, link force and output torque."""
    x = np.rad2deg(log.cycle("theta2"))
    x = x - 360.0 * np.floor(x[:, :1] / 360.0 + 1e-9)
    out = np.rad2deg(log.cycle("theta_out"))
    panels = [
        ("housing angle θ4 [deg]", [("θ4", np.rad2deg(log.cycle("theta4")))]),
        ("output advance [deg]", [("θout − θout(cycle start)", out - out[:, :1])]),
        ("speed [rad/s]", [("ω2 crank", log.cycle("omega2")), ("ω4 housing", log.cycle("omega4")),
                           ("ωout output", log.cycle("omega_out"))]),
        ("link force F3 [N]", [("F3", log.cycle("link_force"))]),
        ("output torque [N m]", [("T out", log.cycle("output_torque"))]),
    ]
    fig, axes = plt.subplots(len(panels), 1, sharex=True, figsize=(7.5, 10))
    for ax, (label, series) in zip(axes, panels):
        for i, (name, y) in enumerate(series):
            colour = f"C{i}"
            for k in range(log.n_cycles):
                ax.plot(x[k], y[k], color=colour, lw=1, alpha=0.8,
                        label=name if k == 0 else None)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        if len(series) > 1:
            ax.legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("crank angle θ2 within the cycle [deg]")
    axes[-1].set_xlim(0, 360)
    axes[0].set_title(title or (
        f"{log.source}: {log.n_cycles} cycles, {log.rpm:.1f} rpm, "
        f"brake {log.brake_torque:.2f} N m, speed ratio {log.speed_ratio:.4f}"), fontsize=9)
    fig.tight_layout()
    return fig


def save_figure(fig, path) -> None:
    """Save a matplotlib figure whole or not at all (format from the suffix), and close it."""
    path = Path(path)
    buf = io.BytesIO()
    fig.savefig(buf, format=path.suffix.lstrip(".") or "png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    atomic_write(path, buf.getvalue())
