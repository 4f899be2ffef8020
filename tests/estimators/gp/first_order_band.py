"""The first-order x_d band under a posture-local stiffness: the naive linearisation the
library's LocalStiffnessBand replaces, kept here as the broken variant its tests show falling
short (``impenv.estimators.gp.posture`` module doc)."""

from __future__ import annotations

import numpy as np

from impenv.estimators.identification import PostureImpedance, vech_indices
from impenv.estimators.identification.parameters import sym_basis


def first_order_variance(
    stiffness: np.ndarray, posture: PostureImpedance, x: np.ndarray, dev: np.ndarray,
    cov: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """``diag(cov) + diag(J (Δ̂ Δ̂ᵀ + Σ_K(x)) Jᵀ)`` (n, dim) m², ``J_q = −K̄⁻¹ E_q δ``, for the GP's
    stiffness K̄ ``stiffness`` (N/m), positions ``x`` (n, dim) m, deviations ``dev`` (n, dim) m
    and covariances ``cov`` (n, dim, dim) m²; Δ̂ = vech(K̂(x) − K̄)."""
    d = stiffness.shape[0]
    kv = np.array([stiffness[a, b] for a, b in vech_indices(d)])
    delta = posture.vector_at(x)[:, -len(kv) :] - kv
    second = posture.stiffness_covariance_at(x) + delta[:, :, None] * delta[:, None, :]
    neg_inv_sel = -np.einsum("ia,kab->ibk", np.linalg.inv(stiffness), sym_basis(d))
    J = np.einsum("ibk,nb->nik", neg_inv_sel, dev)
    return np.einsum("nii->ni", cov) + np.einsum("nik,nkl,nil->ni", J, second, J)
