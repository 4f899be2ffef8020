"""Shared dense linear algebra of the estimators: one jittered Cholesky (pure numpy/scipy)."""

from __future__ import annotations

import numpy as np
import scipy.linalg

__all__ = ["cholesky_jitter", "jittered_inverse"]


def cholesky_jitter(
    K: np.ndarray, max_tries: int = 14, initial: float = 1e-12
) -> tuple[np.ndarray, float]:
    """Lower Cholesky factor of K, adding jitter to the diagonal when K is not numerically PD.

    Tries K, then K + j I with j = initial * mean(|diag K|), growing x10 per try. Never raises for
    a finite symmetric K (after ``max_tries`` jittered tries an eigenvalue-clipped factor is
    returned). Returns ``(L, jitter)`` with the absolute jitter added (0.0 when none was
    needed). ``ValueError`` for non-finite entries.
    """
    K = np.asarray(K, dtype=np.float64)
    if not np.all(np.isfinite(K)):
        raise ValueError("covariance matrix contains non-finite entries")
    try:
        return np.linalg.cholesky(K), 0.0
    except np.linalg.LinAlgError:
        pass
    scale = float(np.mean(np.abs(np.diag(K)))) if K.size else 1.0
    scale = scale if scale > 0 else 1.0
    jitter = initial * scale
    eye = np.eye(K.shape[0])
    for _ in range(max_tries):
        try:
            return np.linalg.cholesky(K + jitter * eye), jitter
        except np.linalg.LinAlgError:
            jitter *= 10.0
    # Last resort (indefinite beyond round-off): clip the spectrum, then factor.
    w, V = np.linalg.eigh(0.5 * (K + K.T))
    floor = max(jitter, 1e-12 * scale)
    Kc = (V * np.maximum(w, floor)) @ V.T
    L = np.linalg.cholesky(Kc + floor * eye)
    return L, float(np.max(np.maximum(w, floor) - w) + floor)


def jittered_inverse(K: np.ndarray, jitter: float = 1e-10, max_tries: int = 8) -> np.ndarray:
    """Symmetric inverse of a symmetric PSD matrix through :func:`cholesky_jitter`.

    The matrix is symmetrised first; the jitter starts at ``jitter · mean(diag)`` and grows x10
    for ``max_tries − 1`` tries (then the eigenvalue-clipped factor). Never raises for finite K.
    """
    K = 0.5 * (K + K.T)
    L, _ = cholesky_jitter(K, max_tries=max(int(max_tries) - 1, 0), initial=jitter)
    inv = scipy.linalg.cho_solve((L, True), np.eye(K.shape[0]), check_finite=False)
    return 0.5 * (inv + inv.T)
