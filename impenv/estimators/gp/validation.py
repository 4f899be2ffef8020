"""The GP's own checks (pure numpy): impedance priors, model axes, hyperpriors, sample limits.

The generic boundary checks (scalars, integers, sample shapes, screening against limits) are
those of :mod:`impenv.estimators._validation`, shared by every estimator; this module holds
what is specific to :class:`~impenv.estimators.gp.IntentionEstimator`. Configuration errors
raise ``ValueError`` naming the parameter and the allowed range; stream samples are screened
(:data:`SAMPLE_LIMITS`) and skipped, never raised on.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from impenv.estimators._validation import within_limits
from impenv.estimators.gp.learning import DEFAULT_HYPERPRIOR_KEYS, IMPEDANCE_PARAMS

__all__ = [
    "SAMPLE_LIMITS",
    "hyperprior",
    "impedance_matrix",
    "principal_axes",
    "rows_within_limits",
]

#: Physically absurd sample thresholds (absolute value per entry): a sample (or prediction row)
#: beyond any of them is treated like a non-finite one (skipped and counted, NaN rows).
SAMPLE_LIMITS = {
    "x": 10.0,  # m
    "xdot": 100.0,  # m/s
    "xddot": 1.0e4,  # m/s²
    "u": 1.0e4,  # N
    "t": 1.0e9,  # s
    "excitation": 1.0e4,  # N
}


def impedance_matrix(name: str, value: Any, dim: int) -> np.ndarray:
    """A scalar, ``dim`` per-axis values or a symmetric (dim, dim) matrix -> (dim, dim) matrix."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        arr = np.full((dim + 1,), np.nan)
    if arr.ndim == 0:
        arr = np.full(dim, float(arr))
    if arr.ndim == 1 and arr.shape == (dim,):
        arr = np.diag(arr)
    ok = (
        arr.shape == (dim, dim)
        and np.all(np.isfinite(arr))
        and np.all(np.diag(arr) >= 0)
        and np.allclose(arr, arr.T, rtol=1e-9, atol=1e-12)
    )
    if not ok:
        raise ValueError(
            f"{name} must be a finite value >= 0, {dim} such values or a symmetric ({dim}, {dim}) "
            f"matrix with a non-negative diagonal, got {value!r}"
        )
    return 0.5 * (arr + arr.T)


def principal_axes(mu_k: np.ndarray) -> np.ndarray:
    """Rows: the model axes for a stiffness prior matrix (N/m), (dim, dim) orthogonal.

    The identity for a diagonal ``mu_k``; otherwise its eigenvectors (ascending eigenvalues,
    each signed so that its largest component is positive, for reproducibility).
    """
    if np.count_nonzero(mu_k - np.diag(np.diag(mu_k))) == 0:
        return np.eye(mu_k.shape[0])
    _, vecs = np.linalg.eigh(mu_k)
    rows = vecs.T
    sign = np.sign(rows[np.arange(rows.shape[0]), np.abs(rows).argmax(1)])
    return rows * sign[:, None]


def hyperprior(std: float | dict[str, float] | None) -> dict[str, float] | None:
    """``hyperprior_std`` -> the ``log_prior_std`` dict of ``fit_impedance_hyperparameters``."""
    if std is None:
        return None
    if isinstance(std, dict):
        out = {str(k): float(v) for k, v in std.items()}
    else:
        out = dict.fromkeys(DEFAULT_HYPERPRIOR_KEYS, float(std))
    bad = {k for k, v in out.items() if k not in IMPEDANCE_PARAMS or not (np.isfinite(v) and v > 0)}
    if bad:
        raise ValueError(
            f"hyperprior_std must be None, a float > 0 or a dict with keys in {IMPEDANCE_PARAMS} "
            f"and finite values > 0, got {std!r}"
        )
    return out


def rows_within_limits(arrays: dict[str, np.ndarray]) -> np.ndarray:
    """Rows (n,) finite and within :data:`SAMPLE_LIMITS` in every named array ((n, d) or (n,),
    keys of :data:`SAMPLE_LIMITS`); a non-finite entry fails its row."""
    ok = None
    for name, arr in arrays.items():
        row = within_limits(arr, SAMPLE_LIMITS[name])
        ok = row if ok is None else ok & row
    return ok
