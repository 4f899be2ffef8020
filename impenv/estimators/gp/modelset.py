"""The per-axis single-output models of :class:`~impenv.estimators.gp.IntentionEstimator` and
their GPs: one local sparse online GP per group of axes that share a covariance, or exact GPs
on a window of the most recent rows. Rows ``z = [x, ẋ(, ẍ)(, t)]`` are in the model frame.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.linalg import solve_triangular

from impenv.estimators.gp.impedance import ImpedanceModel
from impenv.estimators.gp.kernels import SquaredExponential
from impenv.estimators.gp.naive import NaiveModel
from impenv.estimators.gp.regression import ExactGP
from impenv.estimators.gp.sparse import FusedLocalGPs, LocalGrid, LocalSparseGP

__all__ = ["AxisParameters", "ModelSet"]


@dataclass(frozen=True)
class AxisParameters:
    """Hyperparameters of one axis' model (natural units; NaN where the model has none)."""

    mu_m: float  # kg
    mu_d: float  # Ns/m
    mu_k: float  # N/m
    xd_variance: float  # m²
    length_scale: tuple[float, ...]  # k_xd (impedance) or naive SE length scales, SI units
    signal_variance: float  # naive SE variance, N² (NaN for impedance)
    noise_variance: float  # N²


@dataclass
class _Group:
    """Axes sharing one covariance, with their sparse GP (exact GPs: ``sparse`` is None)."""

    axes: np.ndarray
    sparse: LocalSparseGP | None


def _cov_key(m: Any) -> tuple:
    if isinstance(m, NaiveModel):
        return ("naive", tuple(np.round(m.theta, 12)), m.noise_variance)
    kh = None if m.k_hat is None else tuple(np.round(m.k_hat.theta, 12))
    return (
        m.mu_m,
        m.mu_d,
        m.mu_k,
        m.k_xd.variance,
        tuple(np.atleast_1d(m.k_xd.length_scale)),
        kh,
        m.noise_variance,
    )


class ModelSet:
    """Models (one per model axis) and their GPs.

    ``models``: ``ImpedanceModel``/``NaiveModel`` per axis; ``grid``: the local sparse grid
    (None: exact GPs); ``to_inputs``: rows -> model inputs; ``sparse_kwargs``: weight length
    scale, threshold, forgetting of :class:`LocalSparseGP`; ``max_points``: exact window.
    """

    def __init__(
        self,
        models: list,
        grid: LocalGrid | None,
        to_inputs: Callable[[np.ndarray], Any],
        ncols: int,
        uses_acceleration: bool,
        sparse_kwargs: dict[str, float],
        max_points: int,
        record_innovations: bool = False,
    ) -> None:
        self.models = models
        self.dim = len(models)
        self.to_inputs = to_inputs
        self.max_points = int(max_points)
        self._ncols = int(ncols)
        keys: dict[tuple, list[int]] = {}
        for i, m in enumerate(models):
            keys.setdefault(_cov_key(m), []).append(i)
        self.groups: list[_Group] = []
        for axes in keys.values():
            sp = None
            if grid is not None:
                inducing = grid.inducing
                if uses_acceleration:  # inducing inputs carry ẍ = 0
                    L, B, _ = inducing.shape
                    inducing = np.concatenate([inducing, np.zeros((L, B, self.dim))], axis=-1)
                sp = LocalSparseGP(
                    [models[i] for i in axes],
                    grid.centres,
                    inducing,
                    noise_var=models[axes[0]].noise_variance,
                    to_inputs=to_inputs,
                    **sparse_kwargs,
                )
            if sp is not None:
                sp.record_innovations = bool(record_innovations)
            self.groups.append(_Group(np.array(axes), sp))
        #: one kernel geometry and one row product per sample for all groups (None: one group,
        #: exact GPs or rows that cannot be stacked)
        self._fused = FusedLocalGPs.of([g.sparse for g in self.groups if g.sparse is not None])
        self._axes = [g.axes for g in self.groups]
        self._axes_lists = [g.axes.tolist() for g in self.groups]
        self.sparse = grid is not None
        self.record_innovations = bool(record_innovations)
        self.reset()

    def reset(self) -> None:
        """Forget the data (models kept)."""
        for g in self.groups:
            if g.sparse is not None:
                g.sparse.reset()
        self.Z = np.empty((0, self._ncols))
        self.U = np.empty((0, self.dim))
        self._exact: list[ExactGP] | None = None
        self._innov_done = False

    def absorb(self, Z: np.ndarray, U: np.ndarray) -> None:
        """Rows Z (n, ncols), forces U (n, dim) N, model frame, in order."""
        if Z.shape[0] == 0:
            return
        if self.sparse:
            if Z.shape[0] == 1:
                if self._fused is not None:
                    u = U[0].tolist()
                    self._fused.update(Z[0], [[u[a] for a in ax] for ax in self._axes_lists])
                    return
                for g in self.groups:
                    g.sparse.update(Z[0], U[0, g.axes])
            else:
                for g in self.groups:
                    g.sparse.update_batch(Z, U[:, g.axes])
        else:
            self.Z = np.vstack([self.Z, Z])[-self.max_points :]
            self.U = np.vstack([self.U, U])[-self.max_points :]
            self._exact = None
            self._innov_done = False

    def _exact_gps(self) -> list[ExactGP]:
        if self._exact is None:
            A = self.to_inputs(self.Z)
            self._exact = [ExactGP(m).fit(A, self.U[:, i]) for i, m in enumerate(self.models)]
        return self._exact

    def pending_innovations(self) -> int:
        """Innovations not yet returned by :meth:`innovations` (exact GPs: the window's count
        when it changed, else 0)."""
        if self.sparse:
            return self.groups[0].sparse.n_pending_innovations
        return 0 if self._innov_done else self.Z.shape[0] + 1

    def innovations(self) -> tuple[np.ndarray, bool]:
        """Standardised one-step-ahead force innovations (n, dim) in stream order, and whether
        they replace (exact GPs: the whole window, ``L⁻¹ (u − m)`` of the refitted Cholesky,
        once per new data) or extend (sparse: the observations since the last call) the
        previous ones."""
        if self.sparse:
            cols = [g.sparse.pop_innovations() for g in self.groups]
            n = min(c.shape[0] for c in cols)
            out = np.empty((n, self.dim))
            for g, c in zip(self.groups, cols, strict=True):
                out[:, g.axes] = c[:n]
            return out, False
        if self._innov_done:
            return np.empty((0, self.dim)), False
        self._innov_done = True
        if self.Z.shape[0] == 0:
            return np.empty((0, self.dim)), True
        gps = self._exact_gps()
        out = np.empty((gps[0].y_train_.shape[0], self.dim))
        for i, gp in enumerate(gps):
            resid = gp.y_train_ - gp.model.mean(gp.X_train_)
            out[:, i] = solve_triangular(gp.L_, resid, lower=True, check_finite=False)
        return out, True

    def predict(self, Z: np.ndarray, desired: bool, n_data: int) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean, variance (n, dim) at finite rows Z of the force (N, N², latent) or of
        x_d (m, m²); the prior where no data (``n_data`` 0)."""
        n = Z.shape[0]
        mean = np.empty((n, self.dim))
        var = np.empty((n, self.dim))
        if self.sparse:
            if n == 1 and desired and self._fused is not None:
                self._fused.predict_desired_one(Z, self._axes, mean, var)
                return mean, var
            for g in self.groups:
                f = g.sparse.predict_desired if desired else g.sparse.predict
                m, v = f(Z)
                mean[:, g.axes] = m
                var[:, g.axes] = v
            return mean, var
        S = self.to_inputs(Z)
        for i, m in enumerate(self.models):
            if n_data == 0 or self.Z.shape[0] == 0:
                mu = m.prior_mean_xd(S) if desired else m.mean(S)
                v = m.prior_var_xd(S) if desired else m.diag(S)
            else:
                gp = self._exact_gps()[i]
                mu, sd = gp.predict_desired(S) if desired else gp.predict(S, return_std=True)
                v = sd**2
            mean[:, i] = mu
            var[:, i] = v
        return mean, var

    def noise_variances(self) -> np.ndarray:
        """σ_τ² per axis (N²)."""
        return np.array([m.noise_variance for m in self.models])

    def parameters(self) -> list[AxisParameters]:
        """Current hyperparameters, one entry per axis."""
        out = []
        for m in self.models:
            if isinstance(m, NaiveModel):
                k = m.kernel
                out.append(
                    AxisParameters(
                        np.nan,
                        np.nan,
                        np.nan,
                        np.nan,
                        tuple(np.atleast_1d(k.length_scale)),
                        k.variance,
                        m.noise_variance,
                    )
                )
            else:
                out.append(
                    AxisParameters(
                        m.mu_m,
                        m.mu_d,
                        m.mu_k,
                        m.k_xd.variance,
                        tuple(np.atleast_1d(m.k_xd.length_scale)),
                        np.nan,
                        m.noise_variance,
                    )
                )
        return out


def impedance_models(
    dim: int,
    theta: str,
    mu: tuple[np.ndarray, np.ndarray, np.ndarray],
    xd_variance: np.ndarray,
    length_scale: np.ndarray,
    xd_prior: list,
    k_hat: SquaredExponential | None,
    noise_variance: float,
) -> list[ImpedanceModel]:
    """One ``ImpedanceModel`` per model axis with per-axis (μ_m, μ_d, μ_k) and k_xd variance."""
    return [
        ImpedanceModel(
            dim=dim,
            axis=i,
            theta=theta,
            mu_m=mu[0][i],
            mu_d=mu[1][i],
            mu_k=mu[2][i],
            k_xd=SquaredExponential(float(xd_variance[i]), length_scale.copy()),
            k_hat=k_hat,
            noise_variance=noise_variance,
            xd_prior=xd_prior[i],
            zero_higher=theta == "state",
        )
        for i in range(dim)
    ]
