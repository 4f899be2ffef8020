"""Naive baseline: u_int(xi) ~ GP(0, k_SE(xi, xi')) on xi = [x, xdot], one model per axis.

The input deliberately excludes the acceleration: under admittance control
M_r xddot + D_r xdot = u_int holds exactly, so a model that sees xddot predicts the force
trivially and measures nothing about the human (NOTES, "admittance leak").

Hyperparameters (SE variance and ARD length scales, noise variance) are trained by the log
marginal likelihood with its analytic gradient, scipy L-BFGS-B, several restarts from a seeded
``numpy.random.Generator``.
"""

from __future__ import annotations

import copy

import numpy as np

from impenv.estimators.gp.inputs import GPInputs
from impenv.estimators.gp.kernels import Kernel, SquaredExponential
from impenv.estimators.gp.learning import (
    OptimizationResult,
    log_marginal_likelihood,
    minimize_restarts,
)


def default_naive_kernel(dim: int) -> SquaredExponential:
    """SE with variance 1 N^2, standard length scales 0.02 m per position, 0.1 m/s per velocity."""
    ls = np.concatenate([np.full(dim, 0.02), np.full(dim, 0.1)])
    return SquaredExponential(variance=1.0, length_scale=ls, length_scale_bounds=(1e-3, 1e2))


class NaiveModel:
    """Zero-mean GP prior on xi = [x, xdot] with the ``cov/diag/mean`` API of ``ImpedanceModel``.

    dim: number of Cartesian axes D; kernel: a ``Kernel`` on (n, 2D) inputs (default
    ``default_naive_kernel``); noise_variance: white noise on the force (N^2).
    Fitted by ``fit_hyperparameters``: ``optimization_`` and ``log_marginal_likelihood_value_``.
    """

    def __init__(
        self,
        dim: int = 2,
        kernel: Kernel | None = None,
        noise_variance: float = 1e-2,
        noise_bounds: tuple[float, float] = (1e-6, 1e3),
    ) -> None:
        if not (isinstance(dim, int | np.integer) and dim >= 1):
            raise ValueError(f"dim must be a positive integer, got {dim!r}")
        if not (np.isfinite(noise_variance) and noise_variance > 0):
            raise ValueError(f"noise_variance must be a finite value > 0, got {noise_variance!r}")
        self.dim = int(dim)
        self.kernel = default_naive_kernel(self.dim) if kernel is None else copy.deepcopy(kernel)
        self.noise_variance = float(noise_variance)
        self.noise_bounds = noise_bounds

    def _xi(self, A: GPInputs) -> np.ndarray:
        if A.dim != self.dim:
            raise ValueError(f"inputs have {A.dim} axes, the model was built for dim={self.dim}")
        return A.xi

    def cov(self, A: GPInputs, B: GPInputs | None = None, noise: bool = False) -> np.ndarray:
        """k(xi_A, xi_B) (n, m) in N^2 (+ noise on the diagonal when B is None and ``noise``)."""
        K = self.kernel(self._xi(A), None if B is None else self._xi(B))
        if B is None and noise:
            K = K + self.noise_variance * np.eye(A.n)
        return K

    def diag(self, A: GPInputs, noise: bool = False) -> np.ndarray:
        """Prior variance (n,) in N^2."""
        d = self.kernel.diag(self._xi(A))
        return d + self.noise_variance if noise else d

    def mean(self, A: GPInputs) -> np.ndarray:
        """Zero prior mean (n,)."""
        return np.zeros(A.n)

    def row_evaluator(self) -> None:
        """No closed-form rows: the sparse GP uses ``cov``/``diag``."""
        return None

    @property
    def theta(self) -> np.ndarray:
        """Log hyperparameters: kernel ``theta`` followed by log noise variance."""
        return np.append(self.kernel.theta, np.log(self.noise_variance))

    @theta.setter
    def theta(self, theta: np.ndarray) -> None:
        self.kernel.theta = theta[:-1]
        self.noise_variance = float(np.exp(theta[-1]))

    @property
    def bounds(self) -> np.ndarray:
        """Log-space bounds of ``theta``."""
        return np.vstack([self.kernel.bounds, np.log(self.noise_bounds)])

    def log_marginal_likelihood(
        self, A: GPInputs, y: np.ndarray, theta: np.ndarray | None = None
    ) -> tuple[float, np.ndarray]:
        """LML (nats) of y (n,) and its gradient w.r.t. ``theta`` (default: current)."""
        if theta is not None:
            self.theta = np.asarray(theta, dtype=np.float64)
        K, G = self.kernel(self._xi(A), eval_gradient=True)
        K = K + self.noise_variance * np.eye(A.n)
        dKs = [G[:, :, j] for j in range(G.shape[2])] + [self.noise_variance * np.eye(A.n)]
        return log_marginal_likelihood(K, np.asarray(y, dtype=np.float64).reshape(-1), dKs)

    def fit_hyperparameters(
        self,
        A: GPInputs,
        y: np.ndarray,
        n_restarts: int = 3,
        random_state: int | np.random.Generator | None = None,
        max_points: int = 1000,
    ) -> NaiveModel:
        """Maximise the LML over ``theta`` (non-finite samples dropped, at most ``max_points``
        evenly spaced samples used). Starts from the current values and ``n_restarts`` random
        points in ``bounds``."""
        y = np.asarray(y, dtype=np.float64).reshape(-1)
        idx = np.flatnonzero(A.finite_mask() & np.isfinite(y))
        if idx.size > max_points:
            idx = idx[np.linspace(0, idx.size - 1, max_points).round().astype(int)]
        if idx.size < 2:
            raise ValueError("at least two finite samples are needed to train hyperparameters")
        A, y = A.subset(idx), y[idx]

        def neg(theta: np.ndarray) -> tuple[float, np.ndarray]:
            lml, g = self.log_marginal_likelihood(A, y, theta)
            return -lml, -g

        res: OptimizationResult = minimize_restarts(
            neg, self.theta, self.bounds, n_restarts, random_state
        )
        self.theta = res.x
        self.optimization_ = res
        self.log_marginal_likelihood_value_ = -res.fun
        return self
