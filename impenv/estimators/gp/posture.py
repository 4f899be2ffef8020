"""The x_d band under a posture-dependent hand stiffness.

The GP models run with one impedance: the identifier's average over the visited positions
(K̄, N/m). An arm's Cartesian stiffness changes with its posture along the path, and
quasi-statically the deviation the hand keeps is ``x_d − x ≈ K(x)⁻¹ u``, while the GP's is
``δ = x̂_d − x ≈ K̄⁻¹ u``: to first order in ``ΔK = K(x) − K̄`` the GP's x_d is off by
``−K̄⁻¹ ΔK δ``, an error proportional to the deviation that no force innovation shows (the GP's
x_d(θ) absorbs it).

The identifier's posture fit (:class:`~impenv.estimators.identification.PostureImpedance`,
``K(x) = Σ_j h_j(x) K_j``) says how far the local stiffness may be from K̄ at the query
position: its estimate ``ΔK̂(x)`` and the covariance ``Σ_K(x)`` of vech K(x) (N²/m²). The band
of that local stiffness replaces the stiffness mixture of the average K̄ (whose uncertainty
``Σ_K`` includes). The mean is kept: moving it through ``K̂(x)⁻¹ K̄`` made the x_d error larger
where the fit is young or the arm's stiffness is not captured by the fit
(``benchmarks/intention_identified.py``, ``--no-local-stiffness``).

The first-order band, ``J (Δ̂ Δ̂ᵀ + Σ_K(x)) Jᵀ`` added to the GP's variance with ``J_q = −K̄⁻¹
E_q δ`` (``E_q`` the symmetric unit matrix of vech entry ``q``, ``Δ̂`` = vech ΔK̂), understates
the error where the arm is more compliant than K̄ (``(1 − r)⁻¹ − 1 > r``) and drops the
curvature of ``K ↦ K⁻¹`` over the fit's spread (the tests keep it as the broken variant).
:class:`LocalStiffnessBand`, the one the estimator uses, is exact in the mean
offset and integrates the spread by a Gaussian cubature: with ``vech K(x) ~ N(vech K̂(x),
Σ_K(x))`` and the true deviation ``K(x)⁻¹ K̄ (δ + ν)`` (``ν ~ N(0, cov)`` the GP's posterior),
the band is the second moment about the GP's mean, ``E_K[((A − I) δ)² + diag(A cov Aᵀ)]``,
``A = K(x)⁻¹ K̄``, taken over the points ``vech K̂(x) + L ξ_s`` (``L Lᵀ = Σ_K(x)``, Cholesky) of
the fully symmetric degree-5 rule for N(0, I_q) (``2 q² + 1`` points, exact for polynomials
in ξ up to degree 5; positive weights for q <= 4, i.e. dim 2) or, for dim 3, of the degree-3
rule (``2 q`` points at ``±√q``). A Gaussian stiffness puts mass near singular matrices, where
the compliance has no finite moments: where the fit's spread is as large as K̂(x) itself (a
short probing phase, positions far from the probed ones) the rule's points come near the
cone's boundary and the cubature returns an arbitrarily large band. So the cubature is used
while every point's smallest eigenvalue keeps :data:`CUBATURE_FLOOR` of λ_min(K̂(x)); beyond
that the fit's Gaussian is carried to the compliance to first order, ``vech C ~ N(vech K̂⁻¹,
J Σ_K(x) Jᵀ)`` with ``∂C/∂k_q = −K̂⁻¹ E_q K̂⁻¹``, and the error, linear in C, has the closed-form
second moment under it. A K̂(x) outside the positive definite cone has no compliance: the
variance is infinite (the fit does not bound the local compliance there).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from impenv.estimators._validation import check_int
from impenv.estimators.identification import PostureImpedance, unvech
from impenv.estimators.identification.parameters import (
    FeaturePairs,
    posture_features,
    sym_basis,
)

__all__ = ["LocalStiffnessBand", "gaussian_rule"]

#: pivots of Σ_K(x) below this fraction of its largest diagonal entry are taken as zero
PIVOT_TOL = 1e-12
#: the cubature is used while every rule point's smallest stiffness eigenvalue is at least
#: this fraction of λ_min(K̂(x)), else the Gaussian compliance (module doc)
CUBATURE_FLOOR = 0.5


def gaussian_rule(q: int) -> tuple[np.ndarray, np.ndarray]:
    """Points (s, q) and positive weights (s,) of a fully symmetric rule for ``E f(ξ)``,
    ``ξ ~ N(0, I_q)`` (module doc): degree 5 (centre, ``±√3 e_i``, ``±√3 e_i ± √3 e_j``) for
    ``q <= 4``, else degree 3 (``±√q e_i``)."""
    q = check_int("q", q, 1)
    eye = np.eye(q)
    if q > 4:
        return np.sqrt(q) * np.concatenate([eye, -eye]), np.full(2 * q, 1.0 / (2 * q))
    r = np.sqrt(3.0)
    pairs = [
        r * (si * eye[i] + sj * eye[j])
        for i in range(q) for j in range(i + 1, q) for si in (1, -1) for sj in (1, -1)
    ]  # fmt: skip
    points = np.vstack([np.zeros((1, q)), r * eye, -r * eye, *pairs])
    weights = np.concatenate(
        [
            [1.0 + (q * q - 7 * q) / 18.0],
            np.full(2 * q, (4 - q) / 18.0),
            np.full(len(pairs), 1 / 36),
        ]
    )
    return points, weights


def _compliance_moments(
    khat: np.ndarray, S: np.ndarray, basis: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """E[C] (n, d, d) and E[C_ic C_ie] (n, d, d, d) of a Gaussian compliance C at ``khat``
    (n, d, d) N/m: mean K̂⁻¹, covariance of vech-K ``S`` (n, q, q) carried to first order
    (``∂C/∂k_q = −K̂⁻¹ E_q K̂⁻¹``, ``basis`` the E_q (q, d, d))."""
    C = np.linalg.inv(khat)
    J = -np.einsum("nia,qab,nbc->nqic", C, basis, C)
    cov = np.einsum("nqr,nqic,nrie->nice", S, J, J)
    return C, C[:, :, :, None] * C[:, :, None, :] + cov


def _cholesky(S: np.ndarray) -> np.ndarray:
    """Lower factors (n, q, q) of symmetric positive semi-definite ``S`` (n, q, q): pivots below
    :data:`PIVOT_TOL` of the largest diagonal entry (and negative ones from rounding) are zero,
    with their column."""
    q = S.shape[1]
    L = np.zeros_like(S)
    tol = PIVOT_TOL * np.max(np.abs(np.einsum("nii->ni", S)), axis=1)
    for j in range(q):
        d = S[:, j, j] - np.sum(L[:, j, :j] ** 2, axis=1)
        ok = d > tol
        piv = np.sqrt(np.where(ok, d, 1.0))
        L[:, j, j] = np.where(ok, piv, 0.0)
        col = S[:, j + 1 :, j] - np.einsum("nik,nk->ni", L[:, j + 1 :, :j], L[:, j, :j])
        L[:, j + 1 :, j] = np.where(ok[:, None], col / piv[:, None], 0.0)
    return L


def _cholesky3(s: list[float]) -> tuple[float, ...]:
    """:func:`_cholesky` of one 3 × 3 matrix (row-major floats ``s``): (l00, l10, l11, l20,
    l21, l22)."""
    s00, s10, s11, s20, s21, s22 = s[0], s[3], s[4], s[6], s[7], s[8]
    tol = PIVOT_TOL * max(abs(s00), abs(s11), abs(s22))
    l00 = l10 = l20 = l11 = l21 = l22 = 0.0
    if s00 > tol:
        l00 = s00**0.5
        l10, l20 = s10 / l00, s20 / l00
    d = s11 - l10 * l10
    if d > tol:
        l11 = d**0.5
        l21 = (s21 - l20 * l10) / l11
    d = s22 - l20 * l20 - l21 * l21
    if d > tol:
        l22 = d**0.5
    return l00, l10, l11, l20, l21, l22


class LocalStiffnessBand:
    """The x_d variance under the identified posture-local stiffness, exact in the mean offset
    and, over the fit's spread, by a Gaussian cubature or (a spread near K̂(x) itself) the
    Gaussian compliance (module doc).

    ``stiffness``: K̄ (dim, dim) N/m, the stiffness the GP models use; ``posture``: the
    identifier's posture fit (a general covariance). Per query: vech K̂(x) and Σ_K(x) from one
    product of the features with the precomputed ``[θ_K, Σ_K]``, the factor of Σ_K(x), the
    inverses of the rule's stiffness points and their first and second moments.
    """

    def __init__(self, stiffness: np.ndarray, posture: PostureImpedance) -> None:
        self.stiffness = np.asarray(stiffness, dtype=float)
        self.posture = posture
        self.dim = self.stiffness.shape[0]
        self._theta_k, self._cov_k = posture.block(2)  # (G, q), (G, q, G, q)
        groups, q = self._theta_k.shape
        #: one row's [vech K̂(x), Σ_K(x) row-major] (:meth:`variance_one`, dim 2)
        self._pairs = FeaturePairs(
            posture, self._theta_k, self._cov_k.transpose(0, 2, 1, 3).reshape(groups, groups, -1)
        )
        self._points, self._weights = gaussian_rule(q)
        self._reach2 = float(np.max(np.sum(self._points**2, axis=1)))  # max_s |ξ_s|²
        self._basis = sym_basis(self.dim)  # E_q (q, dim, dim)
        self._points_t = np.vstack([np.ones(len(self._weights)), self._points.T])  # [1, ξ]
        self._k_list = self.stiffness.tolist()
        self._buf = np.empty((4, len(self._weights)))  # one row's [c, −b, a, det] per point
        self._views = tuple(self._buf)

    def variance(self, x: np.ndarray, dev: np.ndarray, cov: np.ndarray) -> np.ndarray:
        """Variance (n, dim) m² about the GP's mean at positions ``x`` (n, dim) m, for the GP's
        deviations ``dev = x̂_d − x`` (n, dim) m and Cartesian covariances ``cov`` (n, dim,
        dim) m² (one row: :meth:`variance_one`)."""
        post, d = self.posture, self.dim
        h = posture_features(x, post.center, post.scale, post.quadratic)
        kv = h @ self._theta_k
        S = np.einsum("nj,jalb,nl->nab", h, self._cov_k, h)
        L = _cholesky(S)
        khat = unvech(kv, d)
        low = np.linalg.eigvalsh(khat)[:, 0]
        pts = kv[:, None, :] + np.einsum("nab,sb->nsa", L, self._points)
        n, s_ = pts.shape[:2]
        kpts = unvech(pts.reshape(n * s_, -1), d).reshape(n, s_, d, d)
        floor = np.linalg.eigvalsh(kpts)[:, :, 0].min(axis=1)
        rule = (low > 0) & (floor >= CUBATURE_FLOOR * low)
        mean = np.zeros((n, d, d))
        second = np.zeros((n, d, d, d))
        if rule.any():
            inv = np.linalg.inv(kpts[rule])
            w = self._weights
            second[rule] = np.einsum("s,nsic,nsid->nicd", w, inv, inv)
            mean[rule] = np.einsum("s,nsic->nic", w, inv)
        lin = ~rule & (low > 0)
        if lin.any():  # Gaussian compliance: the fit's spread carried to K⁻¹ at K̂(x)
            mean[lin], second[lin] = _compliance_moments(khat[lin], S[lin], self._basis)
        g = dev @ self.stiffness  # K̄ δ (K̄ symmetric)
        G = g[:, :, None] * g[:, None, :] + self.stiffness @ cov @ self.stiffness
        mg = np.einsum("nic,nc->ni", mean, g)  # E[A] δ
        out = np.einsum("nicd,ncd->ni", second, G) - 2.0 * dev * mg + dev * dev
        return np.where((low > 0)[:, None], out, np.inf)

    def variance_one(
        self, x: Sequence[float], dev: Sequence[float], cov: Sequence[Sequence[float]]
    ) -> list[float]:
        """:meth:`variance` of one row as floats: position ``x`` (dim,) m, deviation ``dev``
        (dim,) m, covariance ``cov`` (dim × dim) m²; (dim,) m². For dim 2 the factor, the
        closed-form inverses and the moments on floats and (s,)-vectors."""
        if self.dim != 2:
            one = self.variance(np.array([x], float), np.array([dev], float), np.array([cov]))
            return one[0].tolist()
        kl = self._pairs.at_one(x)
        ka, kb, kc = kl[:3]
        l00, l10, l11, l20, l21, l22 = _cholesky3(kl[3:])
        # rows [c, −b, a] of the points [1, ξ_s] (K⁻¹ = [[c, −b], [−b, a]] / det), then det
        rows = [[kc, l20, l21, l22], [-kb, -l10, -l11, 0.0], [ka, l00, 0.0, 0.0]]
        half = 0.5 * (ka - kc)
        low = 0.5 * (ka + kc) - (half * half + kb * kb) ** 0.5  # λ_min(K̂(x))
        if not low > 0.0:
            return [np.inf, np.inf]
        buf, (v0, v1, v2, det) = self._buf, self._views
        np.dot(rows, self._points_t, out=buf[:3])
        # every point's λ_min is at least λ_min(K̂(x)) − max_s ‖L ξ_s‖_F (bounded through
        # max_s |ξ_s|²); only where that bound is not enough each point's λ_min is computed
        spread = l00 * l00 + 2.0 * (l10 * l10 + l11 * l11) + l20 * l20 + l21 * l21 + l22 * l22
        margin = (1.0 - CUBATURE_FLOOR) * low
        rule = margin * margin >= self._reach2 * spread
        if not rule:
            half = 0.5 * (v2 - v0)
            lam = 0.5 * (v2 + v0) - np.sqrt(half * half + v1 * v1)
            rule = lam.min() >= CUBATURE_FLOOR * low
        if rule:
            np.multiply(v0, v2, out=det)
            det -= v1 * v1
            np.divide(buf, det, out=buf)  # [vech K⁻¹; 1] per point
            # Σ_s w_s [vech K⁻¹; 1][vech K⁻¹; 1]ᵀ: E[vech K⁻¹ vech K⁻¹ᵀ] and E[vech K⁻¹]
            m = np.dot(buf * self._weights, buf.T).tolist()
            (e00, e01, _, p0), (_, e11, e12, p1), (_, _, e22, p2) = m[:3]
        else:  # the Gaussian compliance at K̂(x) (vech order c00, c01, c11)
            det = ka * kc - kb * kb
            u, w_, z = kc / det, -kb / det, ka / det
            J = [[-u * u, -2.0 * u * w_, -w_ * w_], [-u * w_, -(u * z + w_ * w_), -w_ * z],
                 [-w_ * w_, -2.0 * w_ * z, -z * z]]  # fmt: skip
            sc = np.dot(np.dot(J, np.reshape(kl[3:], (3, 3))), np.transpose(J)).tolist()
            p0, p1, p2 = u, w_, z
            e00, e01 = p0 * p0 + sc[0][0], p0 * p1 + sc[0][1]
            e11, e12 = p1 * p1 + sc[1][1], p1 * p2 + sc[1][2]
            e22 = p2 * p2 + sc[2][2]
        (k00, k01), (k10, k11) = self._k_list
        d0, d1 = dev
        (s00, s01), (s10, s11) = cov
        g0, g1 = k00 * d0 + k01 * d1, k10 * d0 + k11 * d1
        # G = g gᵀ + K̄ cov K̄
        t00, t01 = s00 * k00 + s01 * k10, s00 * k01 + s01 * k11
        t10, t11 = s10 * k00 + s11 * k10, s10 * k01 + s11 * k11
        G00 = g0 * g0 + k00 * t00 + k10 * t10
        G01 = g0 * g1 + k00 * t01 + k10 * t11
        G11 = g1 * g1 + k01 * t01 + k11 * t11
        return [
            e00 * G00 + 2.0 * e01 * G01 + e11 * G11 - 2.0 * d0 * (p0 * g0 + p1 * g1) + d0 * d0,
            e11 * G00 + 2.0 * e12 * G01 + e22 * G11 - 2.0 * d1 * (p1 * g0 + p2 * g1) + d1 * d1,
        ]
