"""A numpy closed-loop simulator: admittance handle + impedance hand + known multisine excitation.

Independent of the env (no pymunk). Handle ``M_r ẍ + D_r ẋ = u + f_slow + e``; hand
``u = M (ẍ_d − ẍ) + D (ẋ_d − ẋ) + K (x_d − x) + n`` with (dim, dim) matrices (off-diagonals
allowed), a slow Lissajous x_d (< 0.5 Hz) or a periodic x_d with harmonics inside the
excitation band (``path_period``), ``n`` first-order low-pass Gaussian motor noise and white
force-sensor noise on the measured u. Optionally the hand's damping and stiffness vary with the
handle position (``damping_slope``, ``stiffness_slope``: ``X(x) = X + Σ_i slope[i] x_i``, a
posture-dependent hand; ``stiffness_curvature`` adds ``Σ_il curvature[i, l] x_i x_l`` to K).
The recorded ``ẍ`` is the acceleration the semi-implicit Euler step applies, so the hand
equation holds exactly at every sample. Many seeds are simulated at once (leading axis).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# A two-link-like Cartesian hand: off-diagonals ≈ −0.45 × the geometric mean of the diagonal.
HAND_M = np.array([[1.6, -0.55], [-0.55, 1.3]])
HAND_D = np.array([[25.0, -11.0], [-11.0, 30.0]])
HAND_K = np.array([[300.0, -135.0], [-135.0, 360.0]])


@dataclass(frozen=True)
class Record:
    """(seeds, n, dim) arrays: x m, xdot m/s, xddot m/s², u N (measured), e N, x_d m."""

    x: np.ndarray
    xdot: np.ndarray
    xddot: np.ndarray
    u: np.ndarray
    e: np.ndarray
    x_d: np.ndarray
    damping_mean: np.ndarray | None = None  # (seeds, dim, dim) time average of D(x(t))
    stiffness_mean: np.ndarray | None = None  # (seeds, dim, dim) time average of K(x(t))

    def seed(self, i: int) -> tuple[np.ndarray, ...]:
        """(x, xdot, xddot, u, e) of seed ``i``, (n, dim) each."""
        return self.x[i], self.xdot[i], self.xddot[i], self.u[i], self.e[i]


def multisine(
    rng: np.random.Generator,
    n: int,
    dt: float,
    *,
    seeds: int = 1,
    dim: int = 2,
    rms: float = 1.0,
    band: tuple[float, float] = (2.0, 15.0),
    lines: int = 12,
    midway: float | None = None,
) -> np.ndarray:
    """(seeds, n, dim) zero-mean multisine: ``lines`` log-spaced frequencies (on a 0.1 Hz grid,
    or, with ``midway`` = P s, on the grid (k + ½) / P) in ``band``, random phases per seed and
    axis, ``rms`` N per axis."""
    freqs = np.unique(np.round(np.geomspace(band[0], band[1], lines) * 10.0) / 10.0)
    if midway is not None:
        freqs = np.unique((np.floor(np.geomspace(band[0], band[1], lines) * midway) + 0.5) / midway)
    t = np.arange(n) * dt
    phase = rng.uniform(0.0, 2.0 * np.pi, size=(seeds, dim, len(freqs)))
    amp = rms * np.sqrt(2.0 / len(freqs))
    arg = 2.0 * np.pi * freqs[None, None, None, :] * t[None, :, None, None] + phase[:, None]
    return amp * np.cos(arg).sum(axis=-1)


def simulate(
    mass: np.ndarray = HAND_M,
    damping: np.ndarray = HAND_D,
    stiffness: np.ndarray = HAND_K,
    *,
    seconds: float = 20.0,
    seeds: int = 1,
    seed: int = 0,
    excitation_rms: float = 1.0,
    noise_std: float = 0.3,
    noise_tau: float = 0.02,
    sensor_noise: float = 0.05,
    robot_mass: float = 2.0,
    robot_damping: float = 6.0,
    dt: float = 1e-3,
    band: tuple[float, float] = (2.0, 15.0),
    path_amplitude: float = 0.05,
    slow_force: float = 1.5,
    path_period: float | None = None,
    damping_slope: np.ndarray | None = None,
    stiffness_slope: np.ndarray | None = None,
    stiffness_curvature: np.ndarray | None = None,
) -> Record:
    """Simulate ``seeds`` independent closed-loop runs of ``seconds`` s at ``dt`` (``slow_force``:
    amplitude (N) of a slow 0.13 Hz robot assist force). ``path_period`` (s): x_d is then
    periodic, harmonics k = 1..60 of amplitude ``path_amplitude / k²`` (a path with corners:
    in-band intention force), and the excitation lines lie midway between the harmonics.
    ``damping_slope``, ``stiffness_slope``: (dim, dim, dim) symmetric slices (Ns/m per m, N/m
    per m) of a posture-dependent hand (module doc); ``stiffness_curvature``: (dim, dim, dim,
    dim), ``[i, l]`` a symmetric (dim, dim) slice (N/m per m²)."""
    rng = np.random.default_rng(seed)
    m, dmp, k = (np.asarray(a, dtype=float) for a in (mass, damping, stiffness))
    dim = m.shape[0]
    n = round(seconds / dt)
    t = np.arange(n) * dt
    e = (
        multisine(
            rng, n, dt, seeds=seeds, dim=dim, rms=excitation_rms, band=band, midway=path_period
        )
        if excitation_rms > 0
        else np.zeros((seeds, n, dim))
    )
    # slow desired path: Lissajous (path_amplitude m, 0.23 / 0.31 Hz), random phase per seed, axis
    w = 2.0 * np.pi * np.array([0.23, 0.31, 0.19])[:dim]
    ph = rng.uniform(0.0, 2.0 * np.pi, size=(seeds, 1, dim))
    arg = w * t[None, :, None] + ph
    amp = path_amplitude
    xd, vd, ad = amp * np.sin(arg), amp * w * np.cos(arg), -amp * w**2 * np.sin(arg)
    if path_period is not None:
        harmonic = np.arange(1, 61)
        wk = 2.0 * np.pi * harmonic / path_period
        phk = rng.uniform(0.0, 2.0 * np.pi, size=(dim, harmonic.size))  # same path for every seed
        argk = wk[None, None, :] * t[:, None, None] + phk[None]  # (n, dim, K)
        ak = amp / harmonic**2
        xd = np.broadcast_to((ak * np.sin(argk)).sum(-1)[None], (seeds, n, dim))
        vd = np.broadcast_to((ak * wk * np.cos(argk)).sum(-1)[None], (seeds, n, dim))
        ad = np.broadcast_to((-ak * wk**2 * np.sin(argk)).sum(-1)[None], (seeds, n, dim))
    slow = slow_force * np.sin(2.0 * np.pi * 0.13 * t)[None, :, None] * np.ones((seeds, 1, dim))
    a_n = np.exp(-dt / noise_tau)
    b_n = noise_std * np.sqrt(1.0 - a_n * a_n)
    white = rng.standard_normal((n, seeds, dim))
    inv_tot = np.linalg.inv(robot_mass * np.eye(dim) + m)
    x, v = xd[:, 0].copy(), vd[:, 0].copy()
    noise = noise_std * rng.standard_normal((seeds, dim))
    X, V, A, U = (np.empty((seeds, n, dim)) for _ in range(4))
    slopes = [
        np.zeros((dim, dim, dim)) if g is None else np.asarray(g, dtype=float)
        for g in (damping_slope, stiffness_slope)
    ]
    curvature = (
        np.zeros((dim, dim, dim, dim))
        if stiffness_curvature is None
        else np.asarray(stiffness_curvature, dtype=float)
    )
    varying = damping_slope is not None or stiffness_slope is not None
    varying = varying or stiffness_curvature is not None
    sums = [np.zeros((seeds, dim, dim)), np.zeros((seeds, dim, dim))]
    for i in range(n):
        if varying:
            d_now = dmp + np.einsum("si,ijk->sjk", x, slopes[0])
            k_now = (
                k
                + np.einsum("si,ijk->sjk", x, slopes[1])
                + np.einsum("si,sl,iljk->sjk", x, x, curvature)
            )
            sums[0] += d_now
            sums[1] += k_now
            hand_free = (
                ad[:, i] @ m
                + np.einsum("sj,sjk->sk", vd[:, i] - v, d_now)
                + np.einsum("sj,sjk->sk", xd[:, i] - x, k_now)
                + noise
            )
        else:
            hand_free = ad[:, i] @ m + (vd[:, i] - v) @ dmp + (xd[:, i] - x) @ k + noise
        acc = (hand_free + slow[:, i] + e[:, i] - robot_damping * v) @ inv_tot
        X[:, i], V[:, i], A[:, i] = x, v, acc
        U[:, i] = hand_free - acc @ m
        v = v + dt * acc
        x = x + dt * v
        noise = a_n * noise + b_n * white[i]
    U += sensor_noise * rng.standard_normal(U.shape)
    if varying:
        return Record(X, V, A, U, e, xd, sums[0] / n, sums[1] / n)
    return Record(X, V, A, U, e, xd)


#: 1/m: the posture hand's K(x) = K (1 + POSTURE_SLOPE (x_0 + x_1)), the same for D
POSTURE_SLOPE = 5.0


def simulate_posture_hand():
    """Closed-loop runs (2 seeds, 30 s) of the hand whose K and D change ±25 % over the path
    (a posture-dependent impedance, :data:`POSTURE_SLOPE`)."""
    return simulate(
        HAND_M, HAND_D, HAND_K, seconds=30.0, seeds=2, seed=11, noise_std=0.1,
        band=(2.0, 8.0), path_amplitude=0.05,
        stiffness_slope=np.stack([POSTURE_SLOPE * HAND_K] * 2),
        damping_slope=np.stack([POSTURE_SLOPE * HAND_D] * 2),
    )  # fmt: skip


def check_calibrated(
    estimates: list,
    truth: np.ndarray,
    *,
    cover: tuple[float, float],
    min_cover: float,
    max_bias: float,
    std: tuple[float, float],
) -> None:
    """Assert that the errors of valid estimates (``vector``, ``covariance``) in units of their
    standard errors, z, are calibrated: the mean 2-SE coverage in ``cover``, every entry's at
    least ``min_cover``, |mean z| < ``max_bias`` and std(z) in ``std`` per entry."""
    assert all(est.valid for est in estimates)
    z = np.array([(e.vector - truth) / np.sqrt(np.diag(e.covariance)) for e in estimates])
    rate = np.mean(np.abs(z) < 2.0, axis=0)
    assert cover[0] <= rate.mean() <= cover[1], rate
    assert np.all(rate >= min_cover), rate
    assert np.all(np.abs(z.mean(axis=0)) < max_bias), z.mean(axis=0)
    assert np.all((z.std(axis=0) > std[0]) & (z.std(axis=0) < std[1])), z.std(axis=0)
