"""Perturbation test of the simulated humans' hand impedance (Table I of the GP paper).

Two noise-free AdmittanceHandle episodes with the same seed, one with smooth random force
perturbations of the handle; the difference of the two identifies the hand's mass, damping and
stiffness (see :func:`perturbation_test`). Used by ``tests/envs/test_humans.py`` and
``benchmarks/human_impedance.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from impenv.contracts import SensorBatch, concatenate
from impenv.envs.admittance_handle import AdmittanceHandleEnv


@dataclass
class PerturbationResult:
    """Hand impedance identified by a perturbation test (diagonals, per axis)."""

    mass: np.ndarray  # kg
    damping: np.ndarray  # Ns/m
    stiffness: np.ndarray  # N/m
    damping_std: np.ndarray  # Ns/m, spread of the windowed estimates
    stiffness_std: np.ndarray  # N/m
    model_mass: np.ndarray  # kg, the human's own (mean) Cartesian values, for comparison
    model_damping: np.ndarray  # Ns/m
    model_stiffness: np.ndarray  # N/m
    rms_displacement: float  # m, RMS of the perturbation displacement
    r2: float  # mean coefficient of determination of the windowed regressions


def _smooth_perturbation(rng: np.random.Generator, n: int, cutoff_steps: float) -> np.ndarray:
    """(n, 2) zero-mean, unit-RMS random signal: white noise through two first-order low-passes
    of time constant ``cutoff_steps`` samples (applied forward and backward, zero phase)."""
    from scipy.signal import filtfilt

    a = math.exp(-1.0 / cutoff_steps)
    x = filtfilt([1.0 - a], [1.0, -a], rng.standard_normal((n + 200, 2)), axis=0)[100:-100]
    x -= x.mean(axis=0)
    return x / np.sqrt(np.mean(x**2, axis=0))


def perturbation_test(
    human: str = "impedance",
    preset: str = "low",
    seed: int = 0,
    force_amplitude: float | None = None,
    n_steps: int = 960,
    cutoff_steps: float = 10.0,
    window_steps: int = 96,
    human_params: dict[str, Any] | None = None,
    config: dict[str, Any] | None = None,
) -> PerturbationResult:
    """Identify the hand's mass, damping and stiffness with random force perturbations.

    Two noise-free episodes with the same seed are run along the paper path: one without
    assistance and one where the handle is pushed by a smooth random force (low-pass filtered
    Gaussian noise, bandwidth ``1 / (cutoff_steps * agent_dt)`` Hz, RMS ``force_amplitude`` N
    per axis; smooth so that the stiff grasp coupling is not excited). With ``Δx`` the
    displacement of the perturbed from the unperturbed handle, the change of the measured
    interaction force obeys ``Δu = -M Δẍ - D Δẋ - K Δx`` (the latent x_d and the feedforward are
    identical in both runs); M, D, K (2 × 2) are fitted by least squares in windows of
    ``window_steps`` agent steps (the arm's impedance changes along the path) and the mean and
    spread of the windows' diagonals are returned, like Table I's average (std).
    ``force_amplitude`` defaults to ~5 mm of static displacement (0.005 m × the preset's
    Table I stiffness).
    """
    from impenv.envs.humans import TABLE_I

    cfg = {"force_noise_std": 0.0, "neural_noise": 0.0, **(config or {})}
    params = dict(human_params or {})
    if human in ("impedance", "two_link"):
        params.setdefault("noise", 0.0)
    if force_amplitude is None:
        force_amplitude = 0.005 * float(np.mean(TABLE_I[preset]["stiffness"]))
    pulses = _smooth_perturbation(np.random.default_rng(seed + 12345), n_steps, cutoff_steps)
    runs = []
    model = []
    for perturbed in (False, True):
        env = AdmittanceHandleEnv(human=human, preset=preset, config=cfg)
        _, info = env.reset(seed=seed, options={"human_params": params})
        scale = force_amplitude / env.config["max_assist_force"]
        batches = []
        for i in range(n_steps):
            a = pulses[i] * scale if perturbed else np.zeros(2)
            _, _, _, _, info = env.step(a)
            batches.append(SensorBatch.of(info))
            if not perturbed:
                model.append((info["human_mass"], info["human_damping"], info["human_stiffness"]))
        runs.append(concatenate(batches))
        env.close()
    base, pert = runs
    dx = pert.position - base.position
    dv = pert.velocity - base.velocity
    da = pert.acceleration - base.acceleration
    du = pert.force - base.force
    phi = np.hstack([-da, -dv, -dx])
    per_window = window_steps * (phi.shape[0] // n_steps)
    diags, r2s = [], []
    for i0 in range(0, phi.shape[0] - per_window + 1, per_window):
        p_w, u_w = phi[i0 : i0 + per_window], du[i0 : i0 + per_window]
        coef, *_ = np.linalg.lstsq(p_w, u_w, rcond=None)
        resid = u_w - p_w @ coef
        r2s.append(1.0 - float(np.sum(resid**2) / np.sum((u_w - u_w.mean(0)) ** 2)))
        diags.append([np.diag(coef[2 * j : 2 * j + 2].T) for j in range(3)])
    est = np.array(diags)  # (windows, 3, 2)
    mod = np.array(model)  # (steps, 3, 2)
    return PerturbationResult(
        mass=est[:, 0].mean(0),
        damping=est[:, 1].mean(0),
        stiffness=est[:, 2].mean(0),
        damping_std=est[:, 1].std(0),
        stiffness_std=est[:, 2].std(0),
        model_mass=mod[:, 0].mean(0),
        model_damping=mod[:, 1].mean(0),
        model_stiffness=mod[:, 2].mean(0),
        rms_displacement=float(np.sqrt(np.mean(np.sum(dx**2, axis=1)))),
        r2=float(np.mean(r2s)),
    )
