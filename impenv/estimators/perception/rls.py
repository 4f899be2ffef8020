"""Weighted least-squares sums of impedance perception (paper 2, section II, eqs. 2-12).

Regression. The bilinear-transformed model (eqs. 2-5) is φ_k = Θᵀ ψ_k with
φ_k = f_k + 2 f_{k-1} + f_{k-2} and ψ_k = [1, p_k, p_{k-1}, p_{k-2}]. Its position blocks
(K + 2B/T + 4M/T², 2K − 8M/T², K − 2B/T + 4M/T²) regroup exactly into

    φ_k / 4 = c + K p̄_k + B v_k + M a_k,
    p̄_k = (p_k + 2 p_{k-1} + p_{k-2}) / 4,  v_k = (p_k − p_{k-2}) / (2T),
    a_k = (p_k − 2 p_{k-1} + p_{k-2}) / T².

We regress y_k = φ_k / 4 (N) on the equivalent, better conditioned basis (docs/notes.md)

    x_k = [1, (p̄_k − p_ref)/ℓ, v_k / v_s, a_k / a_s]  (dimensionless, m = 1 + 3d entries),

an invertible linear map of ψ_k, so Θ' = [c + K p_ref, ℓ Kᵀ, v_s Bᵀ, a_s Mᵀ] (rows stacked) and
K = Θ'ᵀ T' with T' = [0; I/ℓ; 0; 0]. The paper's T = [0; I/4; I/4; I/4] gives the same K, and
P = T'ᵀ R'⁻¹ T', S' = F' − Q'ᵀ R'⁻¹ Q' satisfy P' ⊗ S' = P ⊗ S exactly (the factor 16 from
φ/4 cancels), so Π, D(K) and every bound are those of the paper.

Storage. One symmetric matrix G = Σ w_{k,i} z_i z_iᵀ with z = [x; y] holds all three sums:
R = G[:m, :m], Q = G[:m, m:], F = G[m:, m:]. Forgetting multiplies G by λ_k per sample (no
stored history). ``p_ref`` is moved to the current position when the probe has travelled
far from it, by the exact congruence G ← C G Cᵀ, so the sums stay well conditioned and bounded
over any number of samples (the weights are a geometric series: ΣG ≤ 1/(1 − λ_max)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LENGTH_SCALE = 1e-3  # ℓ, m: scale of (p̄ − p_ref) in the regressor
VELOCITY_SCALE = 5e-2  # v_s, m/s
ACCELERATION_SCALE = 1.0  # a_s, m/s²


def regressor_map(dim: int, dt: float) -> np.ndarray:
    """Matrix A ((m + 2d) × 9d) with [x − x_offset; y; Δp_r] = A · vec_rows(H).

    H (3 × 3d) holds the last three samples, newest first, each row [p_r (m), f (N), Δp_v (m)];
    the virtual position is p = p_r + Δp_v. The last d outputs are p_r,k − p_r,k-1 (m), used for
    the distance-based forgetting; the offset [1, −p_ref/ℓ, 0, 0] is added by the caller.
    """
    d = dim
    m = 1 + 3 * d
    a = np.zeros((m + 2 * d, 3, 3 * d))
    w_avg = (0.25, 0.5, 0.25)
    w_vel = (1.0 / (2.0 * dt), 0.0, -1.0 / (2.0 * dt))
    w_acc = (1.0 / dt**2, -2.0 / dt**2, 1.0 / dt**2)
    for j in range(d):
        for r in range(3):
            for col in (j, 2 * d + j):  # p_r and Δp_v both enter the virtual position
                a[1 + j, r, col] = w_avg[r] / LENGTH_SCALE
                a[1 + d + j, r, col] = w_vel[r] / VELOCITY_SCALE
                a[1 + 2 * d + j, r, col] = w_acc[r] / ACCELERATION_SCALE
            a[m + j, r, d + j] = w_avg[r]
        a[m + d + j, 0, j] = 1.0
        a[m + d + j, 1, j] = -1.0
    return a.reshape(m + 2 * d, 9 * d)


def recentre_map(size: int, dim: int, shift: np.ndarray) -> np.ndarray:
    """C (size × size) with z' = C z for p_ref ← p_ref + ``shift`` (m): x_p ← x_p − shift/ℓ · x_0.

    Its inverse is the same map for −``shift``."""
    c = np.eye(size)
    c[1 : 1 + dim, 0] = -np.asarray(shift) / LENGTH_SCALE
    return c


def recentre(g: np.ndarray, dim: int, shift: np.ndarray) -> None:
    """In place: re-express G for p_ref ← p_ref + ``shift`` (m), G ← C G Cᵀ (exact)."""
    c = recentre_map(g.shape[0], dim, shift)
    g[...] = c @ g @ c.T


@dataclass(frozen=True)
class ImpedanceFit:
    """Solution of the weighted sums (paper eqs. 8-11), all in SI units.

    Attributes:
        valid: False when R is singular or ill-conditioned (then every array is zeros).
        theta: Θ' ((1 + 3d) × d) in the scaled basis of this module.
        stiffness: K̂ (d × d, N/m); damping: B̂ (Ns/m); inertia: M̂ (kg); offset: ĉ (d,) N,
            such that f ≈ ĉ + K̂ p + B̂ ṗ + M̂ p̈ with p the virtual position.
        residual: S (d × d, N²) including the quantisation floor.
        p_matrix: P = Tᵀ R⁻¹ T (d × d, m⁻²·weight⁻¹).
        weight_sum: Σ w (number of effective samples).
        mean_force: weighted mean of y = φ/4 (d,) N.
        mean_velocity: weighted mean of the virtual velocity v (d,) m/s.
        rcond: reciprocal condition number of the Jacobi-scaled R.
    """

    valid: bool
    theta: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    inertia: np.ndarray
    offset: np.ndarray
    residual: np.ndarray
    p_matrix: np.ndarray
    weight_sum: float
    mean_force: np.ndarray
    rcond: float
    mean_velocity: np.ndarray

    @property
    def pi(self) -> np.ndarray:
        """Π = P ⊗ S (d² × d²), the ellipsoid of vec K̂ (vec stacks columns), eq. (11)."""
        return np.kron(self.p_matrix, self.residual)

    def distance(self, k: np.ndarray) -> float:
        """D(K) = vec[K − K̂]ᵀ Π⁻¹ vec[K − K̂] (eq. 12) = tr(Eᵀ S⁻¹ E P⁻¹), E = K − K̂."""
        if not self.valid:
            return float("inf")
        e = np.asarray(k, dtype=np.float64) - self.stiffness
        x = np.linalg.solve(self.residual, e) @ np.linalg.inv(self.p_matrix)
        return float(np.sum(x * e))


def _invalid_fit(dim: int, weight_sum: float, mean_force: np.ndarray, rcond: float) -> ImpedanceFit:
    d = dim
    z = np.zeros((d, d))
    return ImpedanceFit(
        valid=False,
        theta=np.zeros((1 + 3 * d, d)),
        stiffness=z,
        damping=z.copy(),
        inertia=z.copy(),
        offset=np.zeros(d),
        residual=z.copy(),
        p_matrix=z.copy(),
        weight_sum=weight_sum,
        mean_force=mean_force,
        rcond=rcond,
        mean_velocity=np.zeros(d),
    )


def solve_sums(
    g: np.ndarray,
    dim: int,
    p_ref: np.ndarray,
    noise_floor: float,
    min_rcond: float = 1e-13,
    dof_correction: bool = True,
) -> ImpedanceFit:
    """Θ̂ = R⁻¹Q, S = F − QᵀR⁻¹Q + Σw·``noise_floor``·I, P = T'ᵀR⁻¹T' from the stacked sums G.

    ``dof_correction`` rescales the fitted residual by Σw / (Σw − m) (m = 1 + 3d parameters):
    a least-squares residual over Σw samples keeps only Σw − m degrees of freedom, and with the
    short forgetting horizon (Σw ≈ 10-20 samples) the uncorrected S, hence Π and every bound,
    would be too small by up to 2×. With Σw <= m + 1 the fit is reported invalid.

    ``noise_floor`` (N²) is the per-sample residual variance floor (quantisation noise mapped
    to force, see :class:`~impenv.estimators.perception.perception.ImpedancePerception`); it keeps
    S, hence Π, invertible when one direction is fitted exactly (rigid contact through the
    finger). Never raises: singular or non-finite sums give ``valid=False``.
    """
    d = dim
    m = 1 + 3 * d
    w = float(g[0, 0])
    mean_force = g[0, m:] / w if w > 0.0 else np.zeros(d)
    if not np.all(np.isfinite(g)) or w <= 0.0:
        return _invalid_fit(d, max(w, 0.0), np.zeros(d), 0.0)
    r = g[:m, :m]
    diag = np.diag(r)
    if np.any(diag <= 0.0):
        return _invalid_fit(d, w, mean_force, 0.0)
    s = 1.0 / np.sqrt(diag)
    rs = r * s[:, None] * s[None, :]
    ev = np.linalg.eigvalsh(rs)
    rcond = float(ev[0] / ev[-1]) if ev[-1] > 0.0 else 0.0
    if not rcond > min_rcond:
        return _invalid_fit(d, w, mean_force, max(rcond, 0.0))
    q = g[:m, m:]
    rhs = np.concatenate([q * s[:, None], np.zeros((m, d))], axis=1)
    rhs[1 : 1 + d, d:] = np.eye(d) * (s[1 : 1 + d, None] / LENGTH_SCALE)
    sol = np.linalg.solve(rs, rhs) * s[:, None]  # [R⁻¹Q, R⁻¹T']
    theta = sol[:, :d]
    p_mat = sol[1 : 1 + d, d:] / LENGTH_SCALE  # T'ᵀ R⁻¹ T'
    p_mat = 0.5 * (p_mat + p_mat.T)
    if dof_correction and w <= m + 1.0:
        return _invalid_fit(d, w, mean_force, rcond)
    resid = g[m:, m:] - q.T @ theta
    dof = w / (w - m) if dof_correction else 1.0
    resid = (0.5 * dof) * (resid + resid.T) + (w * noise_floor) * np.eye(d)
    k = theta[1 : 1 + d].T / LENGTH_SCALE
    b = theta[1 + d : 1 + 2 * d].T / VELOCITY_SCALE
    mm = theta[1 + 2 * d :].T / ACCELERATION_SCALE
    c = theta[0] - k @ p_ref
    ok = bool(
        np.all(np.isfinite(sol))
        and np.all(np.linalg.eigvalsh(p_mat) > 0.0)
        and np.all(np.linalg.eigvalsh(resid) > 0.0)
    )
    if not ok:
        return _invalid_fit(d, w, mean_force, rcond)
    return ImpedanceFit(
        valid=True,
        theta=theta,
        stiffness=k,
        damping=b,
        inertia=mm,
        offset=c,
        residual=resid,
        p_matrix=p_mat,
        weight_sum=w,
        mean_force=mean_force,
        rcond=rcond,
        mean_velocity=g[0, 1 + d : 1 + 2 * d] / w * VELOCITY_SCALE,
    )
