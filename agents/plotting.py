"""PNG figures of one evaluation episode (matplotlib, Agg backend; SI units, mm for deviations).

Every figure has a title naming the env, the variant (human and preset, or surface and angle),
the policy and the seed; labelled axes with units; and legends outside the axes, so they never
cover data. Long AdmittanceHandle episodes are split into one row per repetition of the path
(at most :data:`MAX_ROWS` rows: the first ones and the last). Observation blocks are found by
name through the episode's layout (:class:`impenv.contracts.FeatureLayout`).

AdmittanceHandle: ``trajectory.png`` (path in the plane; per repetition the deviation x − x_d
and, with a HumanIntention observation, the estimate's error x̂_d − x_d, in mm), ``forces.png``
(true interaction force u_int and assistive force per axis) and with a HumanIntention
observation ``estimates.png`` (x̂_d − x against the true x_d − x with the ±2σ band, and û_int
against the true u_int).
SlidingProbe/SurfaceForce: ``trajectory.png`` (probe path over the surface), ``forces.png``
(normal force and tangential speed against their set points) and with a SurfacePerception
observation ``estimates.png`` (normal error in degrees, κ and μ with their bounds against the
truth, true and detected contact events marked).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from agents.metrics import Episode, handle_samples, surface_samples
from impenv.contracts import SensorBatch

__all__ = ["MAX_ROWS", "handle_figures", "plot_episode", "surface_figures", "windows"]

MAX_ROWS = 4  # rows of a split figure (path repetitions shown)
_C = {"x": "tab:blue", "y": "tab:orange", "truth": "black", "est": "tab:red", "band": "tab:red"}


def windows(t_end: float, period: float | None, max_rows: int = MAX_ROWS) -> list[tuple]:
    """Time windows (s) of a split figure: one per path repetition of ``period`` s when the
    episode is longer than 1.2 periods (the first ``max_rows - 1`` and the last), else one."""
    if period is None or not np.isfinite(period) or period <= 0 or t_end <= 1.2 * period:
        return [(0.0, t_end)]
    n = int(np.ceil(t_end / period - 0.05))  # a last piece under 5 % of a period is dropped
    reps = list(range(n)) if n <= max_rows else [*range(max_rows - 1), n - 1]
    return [(r * period, min((r + 1) * period, t_end)) for r in reps]


def _title(fig: Figure, ep: Episode, what: str) -> None:
    fig.suptitle(f"{what}\n{ep.title()}", fontsize=10)


def _legend_outside(ax, **kwargs) -> None:
    """Legend right of ``ax`` (outside the data area)."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, fontsize=8, **kwargs)


def _window_label(w: tuple, n: int, period: float | None) -> str:
    if n == 1 or period is None:
        return ""
    return f"repetition {round(w[0] / period) + 1}\n"


def _in(t: np.ndarray, w: tuple) -> np.ndarray:
    return (t >= w[0]) & (t <= w[1])


def _step_times(ep: Episode) -> np.ndarray:
    return np.array([SensorBatch.of(i).t[-1] for i in ep.infos])


def _steps(ep: Episode, key: str) -> np.ndarray:
    return np.array([np.asarray(i[key], dtype=float) for i in ep.infos])


# ----------------------------------------------------------------------------- handle
def handle_figures(ep: Episode, max_assist_force: float = 20.0) -> dict[str, Figure]:
    """The AdmittanceHandle figures of ``ep`` by file name (not saved)."""
    s = handle_samples(ep, max_assist_force)
    t, x, xd = s["t"], s["position"], s["x_d"]
    ts = _step_times(ep)
    pos = ep.block("position")
    err = ep.block("intention_error")
    xd_step = _steps(ep, "x_d")
    period = float(ep.infos[0].get("path_duration", np.nan))
    wins = windows(float(t[-1]), period)
    figs = {}

    # trajectory: the plane, then per repetition x - x_d (and x̂_d - x_d) in mm
    has_est = err is not None and pos is not None
    ncol = 3 if has_est else 2
    fig = plt.figure(figsize=(5 + 4.5 * (ncol - 1), 1.0 + 2.2 * max(2, len(wins))))
    fig.set_layout_engine("constrained")
    gs = fig.add_gridspec(len(wins), ncol, width_ratios=[1.6] + [1.0] * (ncol - 1))
    ax = fig.add_subplot(gs[:, 0])
    ax.plot(xd[:, 0], xd[:, 1], "--", color=_C["truth"], lw=1, label="desired x_d (truth)")
    ax.plot(x[:, 0], x[:, 1], color="tab:blue", lw=1, alpha=0.8, label="handle x")
    if has_est:
        xh = pos + err
        ax.plot(xh[:, 0], xh[:, 1], color=_C["est"], lw=0.8, alpha=0.7, label="estimate x̂_d")
    ax.set(xlabel="x (m)", ylabel="y (m)", title="path in the plane (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), fontsize=8, ncol=2)
    for r, w in enumerate(wins):
        m = _in(t, w)
        a = fig.add_subplot(gs[r, 1])
        for k, name in enumerate("xy"):
            a.plot(t[m], 1e3 * (x[m, k] - xd[m, k]), color=_C[name], lw=0.8, label=f"{name} axis")
        a.axhline(0.0, color="0.6", lw=0.6)
        a.set(ylabel=f"{_window_label(w, len(wins), period)}x − x_d (mm)", xlim=w)
        if r == 0:
            a.set_title("handle deviation from the desired position")
        if r == len(wins) - 1:
            a.set_xlabel("t (s)")
        if has_est:
            ms = _in(ts, w)
            b = fig.add_subplot(gs[r, 2], sharey=a)
            e = pos + err - xd_step
            for k, name in enumerate("xy"):
                b.plot(ts[ms], 1e3 * e[ms, k], color=_C[name], lw=0.8, label=f"{name} axis")
            b.axhline(0.0, color="0.6", lw=0.6)
            b.set(ylabel="x̂_d − x_d (mm)", xlim=w)
            if r == 0:
                b.set_title("intention estimate error")
                _legend_outside(b)
            if r == len(wins) - 1:
                b.set_xlabel("t (s)")
        elif r == 0:
            _legend_outside(a)
    _title(fig, ep, "Trajectory")
    figs["trajectory.png"] = fig

    # forces per axis and repetition
    force, assist = s["force"], s["assist"]
    fig, axes = plt.subplots(
        len(wins), 2, figsize=(12, 1.2 + 2.2 * len(wins)), squeeze=False, layout="constrained"
    )
    for r, w in enumerate(wins):
        m = _in(t, w)
        for k, name in enumerate("xy"):
            a = axes[r, k]
            a.plot(t[m], force[m, k], color="tab:purple", lw=0.8, label="u_int (human, truth)")
            a.plot(t[m], assist[m, k], color="tab:green", lw=0.8, label="u_assist (robot)")
            a.axhline(0.0, color="0.6", lw=0.6)
            a.set(ylabel=f"{_window_label(w, len(wins), period)}force {name} (N)", xlim=w)
            if r == 0:
                a.set_title(f"{name} axis")
            if r == len(wins) - 1:
                a.set_xlabel("t (s)")
    _legend_outside(axes[0, 1])
    _title(fig, ep, "Interaction and assistive forces")
    figs["forces.png"] = fig

    if err is not None:
        figs["estimates.png"] = _handle_estimates(ep, ts, err, xd_step, pos, wins, period)
    return figs


def _handle_estimates(ep, ts, err, xd, pos, wins, period) -> Figure:
    """x̂_d − x against x_d − x (mm) and û_int against u_int (N), ±2σ bands, per repetition."""
    std = ep.block("intention_std")
    fpred, fstd = ep.block("force_prediction"), ep.block("force_prediction_std")
    quantities = [
        (
            "offset",
            1e3 * err,
            None if std is None else 1e3 * std,
            1e3 * (xd - pos),
            "mm",
            ("x̂_d − x (estimate)", "x_d − x (truth)"),
            "x_d − x",
        )
    ]
    if fpred is not None:
        quantities.append(
            (
                "force",
                fpred,
                fstd,
                _steps(ep, "force_true"),
                "N",
                ("û_int (prediction)", "u_int (truth)"),
                "u_int",
            )
        )
    rows = [(q, w) for q in quantities for w in wins]
    fig, axes = plt.subplots(
        len(rows), 2, figsize=(12, 1.2 + 2.1 * len(rows)), squeeze=False, layout="constrained"
    )
    for r, (q, w) in enumerate(rows):
        what, est, sd, truth, unit, labels, sym = q
        m = _in(ts, w)
        first_of_quantity = r % len(wins) == 0
        for k, name in enumerate("xy"):
            a = axes[r, k]
            if sd is not None:
                a.fill_between(
                    ts[m],
                    est[m, k] - 2 * sd[m, k],
                    est[m, k] + 2 * sd[m, k],
                    color=_C["band"],
                    alpha=0.2,
                    lw=0,
                    label="estimate ± 2σ",
                )
            a.plot(ts[m], est[m, k], color=_C["est"], lw=0.9, label=labels[0])
            a.plot(ts[m], truth[m, k], "--", color=_C["truth"], lw=0.9, label=labels[1])
            a.set(ylabel=f"{_window_label(w, len(wins), period)}{sym}, {name} ({unit})", xlim=w)
            if first_of_quantity:
                quantity = "intention offset" if what == "offset" else "interaction force"
                a.set_title(f"{name} axis: {quantity} ({unit})")
            if r % len(wins) == len(wins) - 1:
                a.set_xlabel("t (s)")
        if first_of_quantity:
            _legend_outside(axes[r, 1])
    _title(fig, ep, "HumanIntention estimates against the truth")
    return fig


# ----------------------------------------------------------------------------- surface
def surface_figures(ep: Episode, config: dict | None = None) -> dict[str, Figure]:
    """The SlidingProbe/SurfaceForce figures of ``ep`` by file name (not saved)."""
    cfg = config or {}
    s = surface_samples(ep)
    t = s["t"]
    ts = _step_times(ep)
    contact = np.array([bool(i["in_contact"]) for i in ep.infos])
    figs = {}

    pos, target = ep.block("position"), ep.block("target")
    fig, ax = plt.subplots(figsize=(9, 4.5), layout="constrained")
    q = np.asarray(ep.infos[0]["surface_point"], float)
    tan = np.asarray(ep.infos[0]["surface_tangent"], float)
    nrm = np.asarray(ep.infos[0]["surface_normal"], float)
    pts = pos if pos is not None else q[None]
    u = (pts - q) @ tan
    line = q + np.outer(np.array([u.min() - 0.02, u.max() + 0.02]), tan)
    ax.plot(line[:, 0], line[:, 1], color="0.3", lw=2, label=f"surface ({ep.infos[0]['material']})")
    if "probe_radius" in cfg:
        touch = line + float(cfg["probe_radius"]) * nrm
        ax.plot(touch[:, 0], touch[:, 1], ":", color="0.3", lw=1, label="probe centre at touch")
    if pos is not None:
        ax.plot(pos[:, 0], pos[:, 1], color="tab:blue", lw=1, label="probe centre p")
        ax.plot(pos[contact, 0], pos[contact, 1], ".", color="tab:red", ms=2, label="in contact")
    if target is not None:
        ax.plot(target[:, 0], target[:, 1], "--", color="tab:green", lw=0.8, label="PD target")
    ax.set(xlabel="x (m)", ylabel="y (m)", title="probe path over the surface")
    ax.set_aspect("equal", adjustable="datalim")
    _legend_outside(ax)
    _title(fig, ep, "Trajectory")
    figs["trajectory.png"] = fig

    fn = -np.sum(s["force"] * s["normal"], axis=1)
    vt = np.sum(s["velocity"] * s["tangent"], axis=1)
    in_c = s["gap"] < 0.0
    fig, axes = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True, layout="constrained")
    for a, y, label, key, unit in (
        (axes[0], fn, "normal force −f·n (truth)", "force_setpoint", "N"),
        (axes[1], vt, "tangential speed v·t (truth)", "speed_setpoint", "m/s"),
    ):
        a.plot(t, y, color="tab:blue", lw=0.8, label=label)
        sp = float(cfg.get(key, np.nan))
        if np.isfinite(sp):
            a.axhline(sp, color="tab:red", ls="--", lw=0.9, label=f"set point {sp:g} {unit}")
        lo, hi = np.nanmin(y), np.nanmax(y)
        a.fill_between(t, lo, hi, where=in_c, color="0.5", alpha=0.15, lw=0, label="in contact")
        _legend_outside(a)
    axes[0].set(ylabel="normal force (N)", title="force regulation")
    axes[1].set(ylabel="speed (m/s)", xlabel="t (s)")
    _title(fig, ep, "Normal force and sliding speed")
    figs["forces.png"] = fig

    if ep.layout is not None and "surface_normal" in ep.layout:
        figs["estimates.png"] = _surface_estimates(ep, ts)
    return figs


def _events(ep: Episode, ts: np.ndarray) -> dict[str, np.ndarray]:
    out = {
        "true contact": ts[[bool(i.get("contact_event", False)) for i in ep.infos]],
        "true release": ts[[bool(i.get("separation_event", False)) for i in ep.infos]],
    }
    detected = [e for i in ep.infos for e in i.get("detected_events", [])]
    out["detected contact"] = np.array([t for t, k in detected if k == "contact"])
    out["detected release"] = np.array([t for t, k in detected if k == "separation"])
    return out


def _surface_estimates(ep: Episode, ts: np.ndarray) -> Figure:
    valid = ep.block("estimate_valid")[:, 0] > 0.5
    normal = _steps(ep, "surface_normal")
    n_est = ep.block("surface_normal")
    cosang = np.sum(n_est * normal, axis=1) / np.maximum(np.linalg.norm(n_est, axis=1), 1e-12)
    ang = np.where(valid, np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0))), np.nan)
    fig, axes = plt.subplots(3, 1, figsize=(10, 7.5), sharex=True, layout="constrained")
    axes[0].plot(ts, ang, color=_C["est"], lw=0.9, label="normal error ∠(n̂, n)")
    axes[0].set(ylabel="normal error (deg)", title="estimates on valid steps (else gaps)")
    axes[0].set_ylim(bottom=0.0)
    for a, key, bkey, tkey, label in (
        (axes[1], "surface_stiffness", "stiffness_bound", "stiffness", "κ (N/m)"),
        (axes[2], "surface_friction", "friction_bound", "friction", "μ (-)"),
    ):
        est = np.where(valid, ep.block(key)[:, 0], np.nan)
        bnd = np.where(valid, ep.block(bkey)[:, 0], np.nan)
        a.fill_between(
            ts,
            est - bnd,
            est + bnd,
            color=_C["band"],
            alpha=0.2,
            lw=0,
            label=f"bound (±{bkey.replace('_', ' ')})",
        )
        a.plot(ts, est, color=_C["est"], lw=0.9, label="estimate")
        if tkey in ep.infos[0]:
            a.plot(ts, _steps(ep, tkey), "--", color=_C["truth"], lw=0.9, label="truth")
        a.set(ylabel=label)
        fin = est[np.isfinite(est)]
        truth = _steps(ep, tkey) if tkey in ep.infos[0] else fin
        if fin.size:  # the bounds may be wide: keep estimate and truth in view
            lo = min(np.min(fin), np.min(truth))
            hi = max(np.max(fin), np.max(truth))
            pad = 0.3 * (hi - lo) + 0.05 * max(abs(hi), 1e-3)
            a.set_ylim(lo - pad, hi + pad)
    axes[2].set_xlabel("t (s)")
    styles = {
        "true contact": ("tab:green", "-"),
        "true release": ("tab:purple", "-"),
        "detected contact": ("tab:green", ":"),
        "detected release": ("tab:purple", ":"),
    }
    for name, times in _events(ep, ts).items():
        color, ls = styles[name]
        for j, te in enumerate(times):
            for a in axes:
                a.axvline(
                    te,
                    color=color,
                    ls=ls,
                    lw=1.0,
                    label=name if (j == 0 and a is axes[0]) else None,
                )
    for a in axes:
        _legend_outside(a)
    _title(fig, ep, "SurfacePerception estimates against the truth")
    return fig


# ----------------------------------------------------------------------------- output
def episode_figures(ep: Episode, config: dict | None = None) -> dict[str, Figure]:
    """All figures for ``ep`` by file name (an empty dict for envs without figures)."""
    cfg = config or {}
    if ep.kind == "handle":
        return handle_figures(ep, float(cfg.get("max_assist_force", 20.0)))
    if ep.kind == "surface":
        return surface_figures(ep, cfg)
    return {}


def save_figures(figs: dict[str, Figure], out: Path, dpi: int = 100) -> list[Path]:
    """Save and close ``figs`` into folder ``out``; return the paths."""
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, fig in figs.items():
        fig.savefig(out / name, dpi=dpi)
        plt.close(fig)
        paths.append(out / name)
    return paths


def plot_episode(ep: Episode, out: Path, config: dict | None = None) -> list[Path]:
    """All figures for ``ep`` into folder ``out``; returns the written paths."""
    return save_figures(episode_figures(ep, config), out)


def close_all(figs: Sequence[Figure] | dict[str, Figure]) -> None:
    """Close figures without saving them."""
    for fig in figs.values() if isinstance(figs, dict) else figs:
        plt.close(fig)
