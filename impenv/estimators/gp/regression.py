"""Exact GP regression of the interaction force and the posterior of the desired trajectory.

Modelled on scikit-learn's ``GaussianProcessRegressor``: ``fit`` stores trailing-underscore state,
``predict(..., return_std=...)``. The covariance comes from a *model* object with
``cov(A, B=None, noise=False)``, ``diag(A, noise=False)``, ``mean(A)`` and ``noise_variance``
(``ImpedanceModel`` or ``NaiveModel``); the x_d posterior additionally needs ``cross_xd``,
``prior_mean_xd`` and ``prior_var_xd`` (``ImpedanceModel``).

Force posterior (eq. 7 corrected, NOTES): mean m(z*) + k*^T (K + s^2 I)^-1 (y - m(Z)).
Desired-trajectory posterior (eq. 17 corrected: minus sign in the variance)::

    E[x_d(theta*)]   = mu_xd(theta*) + C^T K_int^-1 (y - E[u_int])
    Var[x_d(theta*)] = k_xd(theta*, theta*) - C^T K_int^-1 C,   C = Cov[u_int(Xi), x_d(theta*)]
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.linalg import cho_solve, solve_triangular

from impenv.estimators._linalg import cholesky_jitter
from impenv.estimators.gp.inputs import GPInputs


class ExactGP:
    """Exact GP regression on u_int for one axis with a covariance model (see module docstring).

    Fitted attributes: ``X_train_`` (GPInputs), ``y_train_`` (n,), ``L_`` (Cholesky of
    K + noise), ``alpha_`` = (K + noise)^-1 (y - m), ``jitter_`` (absolute jitter added, N^2),
    ``n_skipped_`` (non-finite samples dropped), ``log_marginal_likelihood_value_``.
    """

    def __init__(self, model: Any) -> None:
        self.model = model

    def fit(self, A: GPInputs, y: np.ndarray) -> ExactGP:
        """Condition on forces y (n,) in N at inputs A; non-finite samples are skipped, counted."""
        y = np.asarray(y, dtype=np.float64).reshape(-1)
        if y.shape[0] != A.n:
            raise ValueError(f"y has {y.shape[0]} entries, inputs have {A.n}")
        mask = A.finite_mask() & np.isfinite(y)
        self.n_skipped_ = int((~mask).sum())
        A = A.subset(mask) if self.n_skipped_ else A
        y = y[mask]
        self.X_train_ = A
        self.y_train_ = y
        if A.n == 0:
            self.L_ = np.zeros((0, 0))
            self.alpha_ = np.zeros(0)
            self.jitter_ = 0.0
            self.log_marginal_likelihood_value_ = 0.0
            return self
        K = self.model.cov(A, noise=True)
        self.L_, self.jitter_ = cholesky_jitter(K)
        resid = y - self.model.mean(A)
        self.alpha_ = cho_solve((self.L_, True), resid)
        self.log_marginal_likelihood_value_ = float(
            -0.5 * resid @ self.alpha_
            - np.log(np.diag(self.L_)).sum()
            - 0.5 * A.n * np.log(2.0 * np.pi)
        )
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "alpha_"):
            raise RuntimeError("call fit() before predicting")

    def log_marginal_likelihood(self) -> float:
        """log p(y | inputs) of the fitted data (nats)."""
        self._check_fitted()
        return self.log_marginal_likelihood_value_

    def _posterior(
        self,
        C: np.ndarray,
        prior_mean: np.ndarray,
        prior_var: np.ndarray | None,
        prior_cov: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Gaussian conditioning with cross-covariance C (n_train, m)."""
        mean = prior_mean + C.T @ self.alpha_
        if prior_var is None and prior_cov is None:
            return mean, None
        V = solve_triangular(self.L_, C, lower=True) if C.size else np.zeros_like(C)
        if prior_cov is not None:
            return mean, prior_cov - V.T @ V
        return mean, np.maximum(prior_var - np.einsum("ij,ij->j", V, V), 0.0)

    def predict(
        self,
        S: GPInputs,
        return_std: bool = False,
        return_cov: bool = False,
        include_noise: bool = False,
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Posterior of u_int at S: mean (m,) in N, optionally std (m,) or cov (m, m).

        ``include_noise`` adds the model's noise variance (predictive distribution of a measured
        force, as MSLL requires)."""
        self._check_fitted()
        if return_std and return_cov:
            raise ValueError("return_std and return_cov are mutually exclusive")
        C = self.model.cov(self.X_train_, S) if self.X_train_.n else np.zeros((0, S.n))
        m0 = self.model.mean(S)
        if return_cov:
            Kss = self.model.cov(S)
            mean, cov = self._posterior(C, m0, None, Kss)
            if include_noise:
                cov[np.diag_indices_from(cov)] += self.model.noise_variance
            return mean, cov
        if not return_std:
            return self._posterior(C, m0, None)[0]
        mean, var = self._posterior(C, m0, self.model.diag(S))
        if include_noise:
            var = var + self.model.noise_variance
        return mean, np.sqrt(var)

    def predict_desired(
        self, S: GPInputs, return_std: bool = True
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Posterior of x_d(theta(S)) on the model's axis (eq. 17 corrected): mean (m,) m, std m."""
        self._check_fitted()
        C = self.model.cross_xd(self.X_train_, S)
        var0 = self.model.prior_var_xd(S) if return_std else None
        mean, var = self._posterior(C, self.model.prior_mean_xd(S), var0)
        return (mean, np.sqrt(var)) if return_std else mean

    def predict_desired_velocity(
        self, S: GPInputs, return_std: bool = True
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Posterior of d/dt x_d(theta(S)): mean (m,) m/s, std m/s (needs theta_dot of S)."""
        self._check_fitted()
        C = self.model.cross_xd_dot(self.X_train_, S)
        var0 = self.model.prior_var_xd_dot(S) if return_std else None
        mean, var = self._posterior(C, self.model.prior_mean_xd_dot(S), var0)
        return (mean, np.sqrt(var)) if return_std else mean
