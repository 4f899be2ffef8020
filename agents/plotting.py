"""PNG plots of one evaluation episode (matplotlib, Agg backend; SI units on the axes).

AdmittanceHandle: ``trajectory.png`` (handle path, true desired path, HumanIntention estimate if
observed), ``forces.png`` (true interaction force and assistive force per axis), and with a
HumanIntention observation ``estimates.png`` (the intention offset x̂_d - x and û_int with ±2σ
bands against the truth).
SurfaceForce/SlidingProbe: ``trajectory.png``, ``forces.png`` (normal force), and with a
SurfacePerception observation ``estimates.png`` (stiffness and friction with their bounds, normal
angle, against the truth).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from agents.evaluate import Episode
from impenv.contracts import SensorBatch


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _steps(ep: Episode, key: str) -> np.ndarray:
    return np.array([np.asarray(i[key], dtype=float) for i in ep.infos])


def plot_handle(ep: Episode, out: Path, max_assist_force: float = 20.0) -> list[Path]:
    """Trajectory, force and (with a HumanIntention observation) estimate plots."""
    obs = np.asarray(ep.obs, dtype=float)
    t = np.array([SensorBatch.of(i).t[-1] for i in ep.infos])
    x, xd = obs[:, 0:2], _steps(ep, "x_d")
    has_est = obs.shape[1] >= 14
    paths = []

    fig, ax = plt.subplots(figsize=(5, 5))
    ax.plot(xd[:, 0], xd[:, 1], "k--", lw=1, label="true x_d")
    ax.plot(x[:, 0], x[:, 1], lw=1, label="handle x")
    if has_est:
        xh = x + obs[:, 6:8]
        ax.plot(xh[:, 0], xh[:, 1], lw=0.8, alpha=0.7, label="estimate x̂_d")
    ax.set(xlabel="x (m)", ylabel="y (m)", aspect="equal", title="trajectory")
    ax.legend(fontsize=8)
    paths.append(_save(fig, out / "trajectory.png"))

    force = _steps(ep, "force_true")
    assist = np.vstack([np.zeros((1, 2)), np.asarray(ep.actions) * max_assist_force])
    fig, axes = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
    axes[0].plot(t, np.linalg.norm(force, axis=1), lw=0.8)
    axes[0].set(ylabel="|u_int| (N)", title="forces")
    for k, name in enumerate("xy"):
        axes[k + 1].plot(t, force[:, k], lw=0.8, label=f"u_int,{name}")
        axes[k + 1].plot(t, assist[:, k], lw=0.8, label=f"u_assist,{name}")
        axes[k + 1].set(ylabel="force (N)")
        axes[k + 1].legend(fontsize=8, loc="upper right")
    axes[-1].set(xlabel="t (s)")
    paths.append(_save(fig, out / "forces.png"))

    if has_est:
        off, sx = obs[:, 6:8], obs[:, 8:10]
        true_off = xd - x
        uh, su = obs[:, 10:12], obs[:, 12:14]
        fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
        for k, name in enumerate("xy"):
            a = axes[0, k]
            lo, hi = (off[:, k] - 2 * sx[:, k]) * 1e3, (off[:, k] + 2 * sx[:, k]) * 1e3
            a.fill_between(t, lo, hi, alpha=0.3, label="±2σ")
            a.plot(t, off[:, k] * 1e3, lw=0.8, label="x̂_d - x")
            a.plot(t, true_off[:, k] * 1e3, "k--", lw=0.8, label="true x_d - x")
            a.set(ylabel=f"offset {name} (mm)")
            a.legend(fontsize=8, loc="upper right")
            a = axes[1, k]
            a.fill_between(
                t, uh[:, k] - 2 * su[:, k], uh[:, k] + 2 * su[:, k], alpha=0.3, label="±2σ"
            )
            a.plot(t, uh[:, k], lw=0.8, label="û_int")
            a.plot(t, force[:, k], "k--", lw=0.8, label="true u_int")
            a.set(ylabel=f"u_int,{name} (N)", xlabel="t (s)")
            a.legend(fontsize=8, loc="upper right")
        fig.suptitle("HumanIntention estimates")
        paths.append(_save(fig, out / "estimates.png"))
    return paths


def plot_surface(ep: Episode, out: Path, agent_dt: float = 0.01) -> list[Path]:
    """Trajectory, normal force and (with a SurfacePerception observation) estimate plots."""
    obs = np.asarray(ep.obs, dtype=float)
    t = agent_dt * np.arange(len(obs))
    normal = _steps(ep, "surface_normal")
    contact = np.array([bool(i["in_contact"]) for i in ep.infos])
    paths = []

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(obs[:, 0], obs[:, 1], lw=1, label="probe p")
    ax.plot(obs[:, 6], obs[:, 7], lw=0.8, ls="--", label="PD target")
    ax.plot(obs[contact, 0], obs[contact, 1], ".", ms=2, label="in contact")
    ax.set(xlabel="x (m)", ylabel="y (m)", aspect="equal", title="trajectory")
    ax.legend(fontsize=8)
    paths.append(_save(fig, out / "trajectory.png"))

    fn = -np.sum(obs[:, 4:6] * normal, axis=1)
    fig, ax = plt.subplots(figsize=(8, 3))
    ax.plot(t, fn, lw=0.8, label="normal force -f·n")
    ax.fill_between(t, 0, fn.max(initial=1.0), where=contact, alpha=0.1, label="in contact")
    ax.set(xlabel="t (s)", ylabel="force (N)", title="normal force")
    ax.legend(fontsize=8)
    paths.append(_save(fig, out / "forces.png"))

    if obs.shape[1] >= 16:
        valid = obs[:, 15] > 0.5
        fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
        for a, (col, bcol, key, label) in zip(
            axes[:2], [(10, 12, "stiffness", "κ (N/m)"), (11, 13, "friction", "μ")], strict=True
        ):
            est = np.where(valid, obs[:, col], np.nan)
            bnd = np.where(valid, obs[:, bcol], np.nan)
            a.fill_between(t, est - bnd, est + bnd, alpha=0.3, label="bound")
            a.plot(t, est, lw=0.8, label="estimate")
            if key in ep.infos[0]:
                a.plot(t, _steps(ep, key), "k--", lw=0.8, label="truth")
            a.set(ylabel=label)
            a.legend(fontsize=8, loc="upper right")
        ang_true = np.degrees(np.arctan2(normal[:, 1], normal[:, 0]))
        ang_est = np.where(valid, np.degrees(np.arctan2(obs[:, 9], obs[:, 8])), np.nan)
        axes[2].plot(t, ang_est, lw=0.8, label="estimate")
        axes[2].plot(t, ang_true, "k--", lw=0.8, label="truth")
        axes[2].set(ylabel="normal angle (deg)", xlabel="t (s)")
        axes[2].legend(fontsize=8, loc="upper right")
        fig.suptitle("SurfacePerception estimates (valid steps)")
        paths.append(_save(fig, out / "estimates.png"))
    return paths


def plot_episode(ep: Episode, out: Path, config: dict | None = None) -> list[Path]:
    """All plots for ``ep`` into directory ``out``; returns the written paths."""
    out.mkdir(parents=True, exist_ok=True)
    cfg = config or {}
    if ep.kind == "handle":
        return plot_handle(ep, out, float(cfg.get("max_assist_force", 20.0)))
    if ep.kind == "surface":
        return plot_surface(ep, out, float(cfg.get("agent_dt", 0.01)))
    return []
