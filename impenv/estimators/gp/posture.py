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
adds ``J (Δ̂ Δ̂ᵀ + Σ_K(x)) Jᵀ`` to the GP's variance, ``J_q = −K̄⁻¹ E_q δ`` (``E_q`` the
symmetric unit matrix of vech entry ``q``, ``Δ̂`` = vech ΔK̂), the second moment of the local
stiffness about K̄; it replaces the stiffness mixture of the average K̄ (whose uncertainty
``Σ_K`` includes). The mean is kept: moving it through ``K̂(x)⁻¹ K̄`` made the x_d error larger
where the fit is young or the arm's stiffness is not captured by the fit
(``benchmarks/intention_identified.py``, ``--no-local-stiffness``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from impenv.estimators.identification import PostureImpedance, vech_indices
from impenv.estimators.identification.parameters import posture_features_one, sym_basis

__all__ = ["PostureBand"]


class PostureBand:
    """The x_d variance under the identified posture-local stiffness (module doc).

    ``stiffness``: K̄ (dim, dim) N/m, the stiffness the GP models use; ``posture``: the
    identifier's posture fit. The stiffness blocks of the fit and their covariance are taken
    out once, so a query costs a few small products.
    """

    def __init__(self, stiffness: np.ndarray, posture: PostureImpedance) -> None:
        self.stiffness = np.asarray(stiffness, dtype=float)
        self.posture = posture
        d = self.stiffness.shape[0]
        idx = vech_indices(d)
        q = len(idx)
        groups = posture.theta.shape[0]
        k_cols = slice(2 * q, 3 * q)  # [vech M, vech D, vech K] per feature
        kv = np.array([self.stiffness[a, b] for a, b in idx])
        self._theta_k = posture.theta[:, k_cols].copy()  # (groups, q)
        self._theta_k[0] -= kv  # ΔK̂ = h(x) · θ_K − vech K̄ (h_0 = 1)
        cov = posture.covariance.reshape(groups, 3 * q, groups, 3 * q)
        self._cov_k = np.ascontiguousarray(cov[:, k_cols][:, :, :, k_cols])  # (G, q, G, q)
        sel = sym_basis(d)  # E_q δ = sel[q] @ δ
        # J = −K̄⁻¹ [E_q δ]_q: (d, d·q) applied to δ through the selectors
        self._neg_inv_sel = -np.einsum("ia,kab->ibk", np.linalg.inv(self.stiffness), sel)
        # one row (:meth:`variance_one`): J_i = N_i δ with N_i = _neg_inv_sel[i] (d, q), so
        # the extra variance of axis i is uᵀ A_i u in u = h ⊗ δ, with
        # A_i[(j, a), (l, b)] = N_i[a]ᵀ Σ_jl N_i[b] + m_i[j, a] m_i[l, b], m_i = N_i θ_Kᵀ
        N = self._neg_inv_sel
        T = np.einsum("iak,jklm,ibm->ijalb", N, self._cov_k, N)
        m = np.einsum("iak,jk->ija", N, self._theta_k)
        T += m[:, :, :, None, None] * m[:, None, None, :, :]
        self._quad = T.reshape(d, groups * d, groups * d)
        self._layout = posture.row_layout()

    def variance_one(
        self, x: Sequence[float], dev: Sequence[float], cov: Sequence[Sequence[float]]
    ) -> list[float]:
        """:meth:`variance` of one row as floats: position ``x`` (dim,) m, deviation ``dev``
        (dim,) m, covariance ``cov`` (dim × dim) m²; (dim,) m². The features as floats and
        one precomputed quadratic form per axis in ``h ⊗ δ``."""
        h = posture_features_one(x, *self._layout)
        u = np.array([hj * d for hj in h for d in dev])
        extra = np.dot(np.dot(self._quad, u), u).tolist()
        return [cov[i][i] + e for i, e in enumerate(extra)]

    def variance(self, x: np.ndarray, dev: np.ndarray, cov: np.ndarray) -> np.ndarray:
        """Variance (n, dim) m² at positions ``x`` (n, dim) m, for the GP's deviations
        ``dev = x̂_d − x`` (n, dim) m and Cartesian covariances ``cov`` (n, dim, dim) m²
        (one row: :meth:`variance_one`)."""
        if x.shape[0] == 1:
            return np.array([self.variance_one(x[0].tolist(), dev[0].tolist(), cov[0].tolist())])
        h = self.posture.features(x)  # (n, G)
        delta = h @ self._theta_k  # (n, q) vech of K̂(x) − K̄
        sigma = np.einsum("nj,jalb,nl->nab", h, self._cov_k, h)
        second = sigma + delta[:, :, None] * delta[:, None, :]
        J = np.einsum("ibk,nb->nik", self._neg_inv_sel, dev)  # (n, d, q)
        extra = np.einsum("nik,nkl,nil->ni", J, second, J)
        return np.einsum("nii->ni", cov) + extra
