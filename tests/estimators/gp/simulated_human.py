"""A numpy impedance human pushing an admittance handle: test data independent of the env.

Handle ``M_r ẍ + D_r ẋ = u + e_robot``; human ``u = m ë + d ė + k e + n`` with ``e = x_d − x``,
x_d a 4 cm circle at 2.618 rad/s (the paper's speed), ``n`` the human's motor noise (a
first-order low-pass Gaussian process, it moves the handle through the closed loop) and
``e_robot`` a known robot excitation force; explicit Euler at ``dt``. ``m, d, k`` are (2,)
per-axis values or (2, 2) coupled Cartesian matrices. The measured force adds white sensor
noise.
"""

from __future__ import annotations

import numpy as np


def _as_matrix(value: np.ndarray) -> np.ndarray:
    value = np.asarray(value, dtype=float)
    return np.diag(value) if value.ndim == 1 else value


def multisine(
    n: int,
    dt: float = 1e-3,
    rms: float = 1.0,
    band: tuple[float, float] = (2.0, 15.0),
    lines: int = 12,
    seed: int = 0,
) -> np.ndarray:
    """(n, 2) zero-mean multisine force (N): ``lines`` lines per axis in ``band`` (Hz),
    interleaved between the axes (so the axes are independent), random phases, ``rms`` N."""
    rng = np.random.default_rng(seed)
    f = np.linspace(band[0], band[1], 2 * lines).reshape(lines, 2)
    phase = rng.uniform(0.0, 2.0 * np.pi, (lines, 2))
    t = np.arange(n)[:, None, None] * dt
    s = np.sin(2.0 * np.pi * f[None] * t + phase[None]).sum(axis=1)
    return s * (rms / np.sqrt(lines / 2.0))


def simulate_human(
    m: np.ndarray,
    d: np.ndarray,
    k: np.ndarray,
    robot_damping: float = 6.0,
    robot_mass: float = 2.0,
    periods: float = 3.0,
    noise: float = 0.05,
    seed: int = 0,
    dt: float = 1e-3,
    excitation: np.ndarray | None = None,
    motor_noise: float = 0.0,
    motor_noise_tau: float = 0.05,
    stiffness_modulation: float = 0.0,
) -> tuple[np.ndarray, ...]:
    """Return t (n,), x, ẋ, ẍ, u (measured, + white noise of std ``noise`` N), x_d (n, 2).

    ``excitation`` (n, 2) N is added to the handle force (n = the number of samples of
    ``periods`` periods); ``motor_noise`` (N, std) is the human's own force noise, low-pass
    with time constant ``motor_noise_tau`` (s). ``stiffness_modulation`` r: the hand's K and D
    are scaled by ``1 + r sin(0.7 w t + 1)`` (an impedance that varies with the movement, as a
    real arm's does with posture and activation; its time average is the given one). Defaults
    reproduce the original data exactly.
    """
    rng = np.random.default_rng(seed)
    w = 2.618
    n = int(periods * 2 * np.pi / w / dt)
    t = np.arange(n) * dt
    xd = 0.04 * np.column_stack([np.cos(w * t), np.sin(w * t)])
    vd = 0.04 * w * np.column_stack([-np.sin(w * t), np.cos(w * t)])
    ad = -(w**2) * xd
    m, d, k = _as_matrix(m), _as_matrix(d), _as_matrix(k)
    ext = np.zeros((n, 2)) if excitation is None else np.asarray(excitation, float)
    if ext.shape != (n, 2):
        raise ValueError(f"excitation must have shape ({n}, 2), got {ext.shape}")
    if motor_noise > 0:
        nrng = np.random.default_rng(seed + 10_000)
        rho = np.exp(-dt / motor_noise_tau)
        white = nrng.standard_normal((n, 2)) * motor_noise * np.sqrt(1.0 - rho**2)
        nz = np.empty((n, 2))
        state = nrng.standard_normal(2) * motor_noise
        for i in range(n):
            state = rho * state + white[i]
            nz[i] = state
    else:
        nz = np.zeros((n, 2))
    lhs = robot_mass * np.eye(2) + m  # the human force includes m ë
    x, v = xd[0].copy(), vd[0].copy()
    X, V, A, U = (np.empty((n, 2)) for _ in range(4))
    scale = 1.0 + stiffness_modulation * np.sin(0.7 * w * t + 1.0)
    for i in range(n):
        c = scale[i] if stiffness_modulation else 1.0
        drive = m @ ad[i] + c * (d @ (vd[i] - v) + k @ (xd[i] - x)) + nz[i]
        a = np.linalg.solve(lhs, drive + ext[i] - robot_damping * v)
        X[i], V[i], A[i], U[i] = x, v, a, robot_mass * a + robot_damping * v - ext[i]
        v = v + dt * a
        x = x + dt * v
    return t, X, V, A, U + noise * rng.standard_normal((n, 2)), xd
