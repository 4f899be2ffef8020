"""Synthetic probe data for validating impedance perception (2-D and 3-D, no physics engine).

:func:`sliding_contact` slides a probe over a flat surface with Coulomb friction: the normal
load N(t) > 0 is a mean plus band-limited ripple (the excitation μ needs, docs/notes.md), the
penetration is N / k_s, and the probe moves along a straight line in the surface plane with a
small sinusoidal sideways component (3-D). Measured signals follow the sensor contract:
position quantised to ``position_resolution``, white force noise, then the same causal
Butterworth low-pass on both. Returned forces are applied BY the probe ON the surface:
f = −N n + μ N v̂ (v̂ the sliding direction), so n·f < 0.

:func:`linear_impedance` produces noise-free data that satisfy the bilinear-transformed model
(eqs. 2-5) exactly for given K, B, M, c on the virtual-finger position.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal


@dataclass(frozen=True)
class SyntheticRun:
    """Measured position (n, d) m and force (n, d) N, the truth, and the sample period dt (s)."""

    position: np.ndarray
    force: np.ndarray
    normal: np.ndarray
    tangent: np.ndarray  # friction direction on the probe (against the sliding velocity)
    stiffness: float  # series stiffness through the finger (N/m)
    friction: float
    dt: float


def _orthonormal(normal: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """An orthonormal basis (d−1, d) of the plane ⊥ normal."""
    d = normal.shape[0]
    m = np.concatenate([normal[None], rng.standard_normal((d - 1, d))])
    q, _ = np.linalg.qr(m.T)
    return (q[:, 1:] * np.sign(q[:, :1].T @ normal)).T


def sliding_contact(
    normal: np.ndarray,
    surface_stiffness: float,
    friction: float,
    seed: int = 0,
    duration: float = 1.0,
    dt: float = 2e-3,
    finger_stiffness: float = 700.0,
    mean_load: float = 1.0,
    ripple_std: float = 0.15,
    speed: float = 0.03,
    sideways: float = 2e-3,
    force_noise_std: float = 0.01,
    position_resolution: float = 1e-5,
    filter_cutoff: float = 50.0,
    weak_ripple_until: float = 0.0,
) -> SyntheticRun:
    """Sliding contact with outward unit ``normal`` (d,), k_s = ``surface_stiffness`` N/m, μ.

    Before ``weak_ripple_until`` (s) the load ripple is 10 times weaker (poorly informative data).
    """
    rng = np.random.default_rng(seed)
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    d = n.shape[0]
    k = round(duration / dt)
    t = np.arange(k) * dt
    basis = _orthonormal(n, rng)
    u = basis[0]
    # band-limited ripple of the normal load (20 Hz, 2nd order), always N > 0
    sos = signal.butter(2, 20.0, fs=1.0 / dt, output="sos")
    ripple = signal.sosfilt(sos, rng.standard_normal(k + 500))[500:]
    ripple = ripple / np.std(ripple) * np.where(t < weak_ripple_until, 0.1, 1.0)
    load = mean_load + ripple_std * ripple
    load = np.maximum(load, 0.05 * mean_load)
    # tangential path: along u, plus a sideways wiggle (3-D) — its velocity sets v̂
    s = speed * t
    tang = s[:, None] * u[None]
    if d == 3:
        tang = tang + (sideways * np.sin(2.0 * np.pi * 1.5 * t))[:, None] * basis[1][None]
    vel = np.gradient(tang, dt, axis=0)
    vhat = vel / np.linalg.norm(vel, axis=1, keepdims=True)
    pos = tang - (load / surface_stiffness)[:, None] * n[None]
    force = -load[:, None] * n[None] + (friction * load)[:, None] * vhat
    pos_m = np.round(pos / position_resolution) * position_resolution
    force_m = force + force_noise_std * rng.standard_normal(force.shape)
    lp = signal.butter(4, filter_cutoff, fs=1.0 / dt, output="sos")
    raw = np.concatenate([pos_m, force_m], axis=1)
    zi = signal.sosfilt_zi(lp)[:, :, None] * raw[0][None, None, :]
    out, _ = signal.sosfilt(lp, raw, axis=0, zi=zi)
    kappa = surface_stiffness * finger_stiffness / (surface_stiffness + finger_stiffness)
    return SyntheticRun(out[:, :d], out[:, d:], n, -u, kappa, friction, dt)


def linear_impedance(
    k: np.ndarray,
    b: np.ndarray,
    m: np.ndarray,
    c: np.ndarray,
    samples: int = 400,
    dt: float = 2e-3,
    finger_stiffness: float = 700.0,
    finger_damping: float = 10.0,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Real positions (n, d) m and forces (n, d) N such that the virtual-finger position p
    satisfies (f_k + 2f_{k-1} + f_{k-2})/4 = c + K p̄_k + B v_k + M a_k exactly (no noise)."""
    rng = np.random.default_rng(seed)
    k, b, m, c = (np.asarray(x, dtype=np.float64) for x in (k, b, m, c))
    d = k.shape[0]
    t = np.arange(samples) * dt
    freq = rng.uniform(1.0, 15.0, size=(4, d))
    amp = rng.uniform(0.2, 1.0, size=(4, d))
    phase = rng.uniform(0.0, 2 * np.pi, size=(4, d))
    f = np.sum(amp[None] * np.sin(2 * np.pi * freq[None] * t[:, None, None] + phase[None]), 1)
    a0 = k / 4 + b / (2 * dt) + m / dt**2
    a1 = k / 2 - 2 * m / dt**2
    a2 = k / 4 - b / (2 * dt) + m / dt**2
    p = np.zeros((samples, d))
    p[0] = p[1] = rng.normal(0.0, 1e-3, size=d)
    for i in range(2, samples):
        rhs = (f[i] + 2 * f[i - 1] + f[i - 2]) / 4 - c - a1 @ p[i - 1] - a2 @ p[i - 2]
        p[i] = np.linalg.solve(a0, rhs)
    dp = np.zeros((samples, d))  # finger: (Kv + 2Bv/T)Δp_k + (Kv − 2Bv/T)Δp_{k−1} = f_k + f_{k−1}
    dp[0] = f[0] / finger_stiffness
    g0 = finger_stiffness + 2 * finger_damping / dt
    g1 = finger_stiffness - 2 * finger_damping / dt
    for i in range(1, samples):
        dp[i] = (f[i] + f[i - 1] - g1 * dp[i - 1]) / g0
    return p - dp, f
