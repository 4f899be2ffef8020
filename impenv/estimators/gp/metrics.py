"""Standardised error metrics of Rasmussen & Williams (2006), section 2.5.

* SMSE: mean squared error divided by the variance of the test targets,
  ``mean((y - mu)^2) / var(y)`` (population variance, ddof = 0). The trivial predictor
  ``mu = mean(y_test)`` scores 1.
* MSLL: mean over test points of the negative log predictive density,
  ``0.5 log(2 pi s^2) + (y - mu)^2 / (2 s^2)``, minus the same loss of the trivial model that
  predicts a Gaussian with the *training* targets' mean and variance (ddof = 0). Negative is
  better than trivial; ``var`` must be the predictive variance of the measured target, i.e.
  including the noise variance.

Arrays of shape (n,) give floats; (n, d) arrays give one value per column, shape (d,).
"""

from __future__ import annotations

import numpy as np


def _prep(*arrays: np.ndarray) -> list[np.ndarray]:
    out = [np.asarray(a, dtype=np.float64) for a in arrays]
    shape = out[0].shape
    for a in out[1:]:
        if a.shape != shape:
            raise ValueError(f"shape mismatch: {a.shape} vs {shape}")
    if out[0].ndim not in (1, 2) or out[0].shape[0] < 1:
        raise ValueError("arrays must be (n,) or (n, d) with n >= 1")
    return out


def _neg_log_density(y: np.ndarray, mu: np.ndarray, var: np.ndarray) -> np.ndarray:
    return 0.5 * np.log(2.0 * np.pi * var) + (y - mu) ** 2 / (2.0 * var)


def smse(y_true: np.ndarray, y_pred: np.ndarray) -> float | np.ndarray:
    """Standardised mean squared error (dimensionless; 1 = predicting the test mean).

    Raises ``ValueError`` if the test targets (a column of them) have zero variance.
    """
    y, mu = _prep(y_true, y_pred)
    var_y = np.var(y, axis=0)
    if np.any(var_y == 0):
        raise ValueError("smse is undefined: the test targets y_true have zero variance")
    v = np.mean((y - mu) ** 2, axis=0) / var_y
    return float(v) if np.ndim(v) == 0 else v


def msll(
    y_true: np.ndarray, y_mean: np.ndarray, y_var: np.ndarray, y_train: np.ndarray
) -> float | np.ndarray:
    """Mean standardised log loss (nats; 0 = trivial Gaussian from the training targets).

    Raises ``ValueError`` if the training targets (a column of them) have zero variance.
    """
    y, mu, var = _prep(y_true, y_mean, y_var)
    if np.any(var <= 0):
        raise ValueError("predictive variances must be positive")
    y_tr = np.asarray(y_train, dtype=np.float64)
    if y_tr.ndim != y.ndim or (y.ndim == 2 and y_tr.shape[1] != y.shape[1]):
        raise ValueError("y_train must have the same number of columns as y_true")
    m0, v0 = np.mean(y_tr, axis=0), np.var(y_tr, axis=0)
    if np.any(v0 == 0):
        raise ValueError("msll is undefined: the training targets y_train have zero variance")
    v = np.mean(_neg_log_density(y, mu, var) - _neg_log_density(y, m0, v0), axis=0)
    return float(v) if np.ndim(v) == 0 else v
