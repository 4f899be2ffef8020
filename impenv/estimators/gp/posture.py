"""The x_d band under a posture-dependent hand stiffness.

The GP models run with one impedance: the identifier's average over the visited positions
(K̄, N/m). An arm's Cartesian stiffness changes with its posture along the path, and
quasi-statically the deviation the hand keeps is ``x_d − x ≈ K(x)⁻¹ u``, while the GP's is
``δ = x̂_d − x ≈ K̄⁻¹ u``: to first order in ``ΔK = K(x) − K̄`` the GP's x_d is off by
``−K̄⁻¹ ΔK δ``, an error proportional to the deviation that no force innovation shows (the GP's
x_d(θ) absorbs it).

The identifier's posture-affine fit
(:class:`~impenv.estimators.identification.PostureImpedance`) says how far the local
stiffness may be from K̄ at the query position: its estimate ``ΔK̂(x)`` and the covariance
``Σ_K(x)`` of vech K(x) (N²/m²). The band adds ``J (Δ̂ Δ̂ᵀ + Σ_K(x)) Jᵀ`` to the GP's variance,
``J_q = −K̄⁻¹ E_q δ`` (``E_q`` the symmetric unit matrix of vech entry ``q``, ``Δ̂`` = vech ΔK̂),
the second moment of the local stiffness about K̄; it replaces the stiffness mixture of the
average K̄ (whose uncertainty ``Σ_K`` includes). The mean is kept: moving it through
``K̂(x)⁻¹ K̄`` made the x_d error larger where the fit is young or the arm's stiffness is not
affine in the position (``benchmarks/intention_identified.py``, ``--no-local-stiffness``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from impenv.estimators.identification import PostureImpedance, vech_indices

__all__ = ["PostureBand"]


@dataclass(frozen=True)
class PostureBand:
    """The x_d variance under the identified posture-local stiffness (module doc).

    ``stiffness``: K̄ (dim, dim) N/m, the stiffness the GP models use; ``posture``: the
    identifier's posture-affine fit.
    """

    stiffness: np.ndarray
    posture: PostureImpedance

    def variance(self, x: np.ndarray, dev: np.ndarray, cov: np.ndarray) -> np.ndarray:
        """Variance (n, dim) m² at positions ``x`` (n, dim) m, for the GP's deviations
        ``dev = x̂_d − x`` (n, dim) m and Cartesian covariances ``cov`` (n, dim, dim) m²."""
        n, d = dev.shape
        idx = vech_indices(d)
        delta = self.posture.at(x)[2] - self.stiffness
        dv = np.stack([0.5 * (delta[:, a, b] + delta[:, b, a]) for a, b in idx], axis=1)
        second = self.posture.stiffness_covariance_at(x) + dv[:, :, None] * dv[:, None, :]
        inv = np.linalg.inv(self.stiffness)
        J = np.empty((n, d, len(idx)))
        for q, (a, b) in enumerate(idx):  # −K̄⁻¹ E_q δ, E_q = e_a e_bᵀ + e_b e_aᵀ (a ≠ b)
            Ed = np.zeros((n, d))
            Ed[:, a] += dev[:, b]
            if a != b:
                Ed[:, b] += dev[:, a]
            J[:, :, q] = -Ed @ inv.T
        diag = np.einsum("nii->ni", cov)
        return diag + np.einsum("niq,nqr,nir->ni", J, second, J)
