"""A numpy impedance human pushing an admittance handle: test data independent of the env.

Handle ``M_r ẍ + D_r ẋ = u``; human ``u = m ë + d ė + k e`` with ``e = x_d − x`` and x_d a 4 cm
circle at 2.618 rad/s (the paper's speed), explicit Euler at ``dt``. ``m, d, k`` are (2,) per-axis
values or (2, 2) coupled Cartesian matrices.
"""

from __future__ import annotations

import numpy as np


def _as_matrix(value: np.ndarray) -> np.ndarray:
    value = np.asarray(value, dtype=float)
    return np.diag(value) if value.ndim == 1 else value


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
) -> tuple[np.ndarray, ...]:
    """Return t (n,), x, ẋ, ẍ, u (measured, + white noise of std ``noise`` N), x_d (n, 2)."""
    rng = np.random.default_rng(seed)
    w = 2.618
    n = int(periods * 2 * np.pi / w / dt)
    t = np.arange(n) * dt
    xd = 0.04 * np.column_stack([np.cos(w * t), np.sin(w * t)])
    vd = 0.04 * w * np.column_stack([-np.sin(w * t), np.cos(w * t)])
    ad = -(w**2) * xd
    m, d, k = _as_matrix(m), _as_matrix(d), _as_matrix(k)
    lhs = robot_mass * np.eye(2) + m  # the human force includes m ë
    x, v = xd[0].copy(), vd[0].copy()
    X, V, A, U = (np.empty((n, 2)) for _ in range(4))
    for i in range(n):
        a = np.linalg.solve(lhs, m @ ad[i] + d @ (vd[i] - v) + k @ (xd[i] - x) - robot_damping * v)
        X[i], V[i], A[i], U[i] = x, v, a, robot_mass * a + robot_damping * v
        v = v + dt * a
        x = x + dt * v
    return t, X, V, A, U + noise * rng.standard_normal((n, 2)), xd
