"""Two-stage least squares on the moment sums, with batch-means sandwich standard errors.

Moments ``E[z ⊗ ε(θ)] = 0`` with ``θ = [vech M, vech D, vech K]`` (:mod:`.parameters`):
from the sums ``Y = Σ y zᵀ`` they are ``g(θ) = vec(Γ_θ Y) = A θ + b``, ``Γ_θ = [M, D, K, I]``.
Two-stage least squares weights them with ``W = (Σ z zᵀ)⁻¹ ⊗ I``.

Standard errors: the sandwich ``H⁻¹ Aᵀ W S W A H⁻¹`` with the long-run covariance ``S`` of the
moments from the batch means (:mod:`.moments`), scaled by ``b / (b − 1)`` for ``b``
effective blocks (the residuals are coloured: low-pass motor noise, filtered).

Misspecification (``misfit_scale``): with more moments than parameters, the 2SLS residual of
the whitened moments has, under the model, the expected squared norm ``tr(M S_w)`` (``M`` the
projector off the fitted directions, ``S_w`` the whitened ``S``). Its ratio ``R`` to that value
measures how much the moments disagree; the covariance is multiplied by ``max(1, R)``, so that
a model that does not explain the data (e.g. a frequency-dependent apparent impedance) reports
wider errors rather than confident ones.

Not identified (None): no excitation, or ``Σ z zᵀ`` or the whitened ``A`` ill-conditioned
(scaled condition number above ``MAX_CONDITION``), or a non-positive variance.
"""

from __future__ import annotations

import math

import numpy as np

from impenv.estimators.identification.parameters import ParameterLayout

__all__ = ["MAX_CONDITION", "solve_moments"]

MAX_CONDITION = 1e12  # scaled condition number above which the moments count as unidentified


def solve_moments(
    Y: np.ndarray,
    Z: np.ndarray,
    Q: np.ndarray,
    n_blocks: float,
    layout: ParameterLayout,
    misfit_scale: bool,
) -> tuple[np.ndarray, np.ndarray] | None:
    """2SLS estimate θ (p,) and its sandwich covariance (p, p) from the sums (:mod:`.moments`,
    ``n_blocks >= 2``), or None when not identified."""
    d = layout.dim
    p = layout.size
    scale = np.sqrt(np.diag(Z))
    if not np.all(scale > 0) or not np.all(np.isfinite(Y)):
        return None
    zn = Z / np.outer(scale, scale)
    try:
        L = np.linalg.cholesky(zn)
    except np.linalg.LinAlgError:
        return None
    if np.min(np.diag(L)) ** 2 < len(zn) / MAX_CONDITION:  # λ_min(zn) bound, trace = nz
        return None
    nz = Z.shape[0]
    # moments g(θ) = vec(Γ_θ Y) = A θ + b (column-major vec: index j d + a)
    A = np.einsum("qai,ij->jaq", layout.gq, Y).reshape(nz * d, p)
    bvec = Y[-d:].T.ravel()
    # whiten with W = Z⁻¹ ⊗ I: Lw = (L⁻¹ diag(1/scale)) ⊗ I
    Linv = np.linalg.solve(L, np.diag(1.0 / scale))
    Aw = np.tensordot(Linv, A.reshape(nz, d, p), 1).reshape(nz * d, p)
    bw = (Linv @ bvec.reshape(nz, d)).ravel()
    col = np.linalg.norm(Aw, axis=0)
    if not np.all(col > 0):
        return None
    u_, s_, vt = np.linalg.svd(Aw / col, full_matrices=False)
    if s_[-1] <= 0 or s_[0] / s_[-1] > math.sqrt(MAX_CONDITION):
        return None
    pinv = (vt.T / s_) @ u_.T / col[:, None]  # (p, nz d)
    theta = -pinv @ bw
    # θ̂ − θ ≈ −J g with J = pinv Lw
    J = np.einsum("pjb,jl->plb", pinv.reshape(p, nz, d), Linv).reshape(p, nz * d)
    gamma = (layout.P @ theta + layout.c).reshape(layout.ny, d).T  # Γ = [M, D, K, ..., I]
    q4 = Q.reshape(nz, layout.ny, nz, layout.ny)  # vec(Y_b) index j ny + i -> [j, i]
    S = np.einsum("ai,jilb->jalb", gamma, np.tensordot(q4, gamma, ([3], [1])))
    S = S.reshape(nz * d, nz * d) * (n_blocks / (n_blocks - 1.0))
    cov = J @ S @ J.T
    if misfit_scale:
        cov = cov * _misfit(Aw @ theta + bw, u_, S, Linv, d)
    cov = 0.5 * (cov + cov.T)
    if not (np.all(np.isfinite(theta)) and np.all(np.isfinite(cov))):
        return None
    if not np.all(np.diag(cov) > 0):  # the lagged terms can break positivity on few blocks
        return None
    return theta, cov


def _misfit(resid: np.ndarray, basis: np.ndarray, S: np.ndarray, Linv: np.ndarray, d: int) -> float:
    """Scale factor ``max(1, R)`` of the covariance, ``R`` the over-identification misfit:
    the whitened moment residual's squared norm over its expectation under the model,
    ``tr(M Sw)``, with ``M`` the projector off the fitted directions (``basis``)."""
    lw = np.kron(Linv, np.eye(d))  # the whitening on the (nz d) moment index j d + a
    sw = lw @ S @ lw.T
    expected = float(np.trace(sw) - np.sum(basis * (sw @ basis)))
    if not expected > 0.0:
        return 1.0
    return max(1.0, float(resid @ resid) / expected)
