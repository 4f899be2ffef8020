"""``IntentionEstimator``: one facade over the impedance / naive GPs, exact or local sparse online.

Signals (SI units, one row per sample, one column per Cartesian axis, ``dim`` axes):
``x`` handle position (m), ``xdot`` velocity (m/s), ``xddot`` acceleration (m/s²), ``u`` the
force the human applies to the handle (N; positive accelerates the handle along +axis).

What each model sees (NOTES.md, "admittance leak": under admittance control
``u = M_r ẍ + D_r ẋ`` exactly, so a black box given ẍ predicts the force without learning the
human):

=========================== ================================ ====================================
model, theta                covariance inputs                desired trajectory
=========================== ================================ ====================================
impedance, ``"state"``      x, ẋ (θ = [x, ẋ], θ̇ = [ẋ, 0],    x_d(θ), equilibrium prior (eq. 18)
                            θ̈ = 0: the paper's approximation)
impedance, ``"position"``   x, ẋ, ẍ (θ = x, θ̇ = ẋ, θ̈ = ẍ     x_d(x), equilibrium prior
                            through the mass term)
impedance, ``"time"``       x, ẋ, ẍ, t (θ = t; exact only)    x_d(t), constant prior mean
                                                             ``xd_prior`` (default 0 m)
naive                       ξ = [x, ẋ] (never ẍ)             none (``predict_desired`` raises)
=========================== ================================ ====================================

θ = t with a constant prior learns the desired trajectory itself rather than the deviation
e(θ) = x_d − x, so its force prediction follows the test motion when the robot changes (the
transfer study); equilibrium priors and the naive GP learn a state → force map instead.

Coupled impedance: the paper's model is diagonal (one independent model per Cartesian axis). A
real arm's Cartesian impedance ``J⁻ᵀ X J⁻¹`` is not: for the two-link arm in the env the
off-diagonal stiffness is ≈ −0.45 × the diagonal, and a diagonal model with the true diagonals
and the true x_d explains less of the force than zero (residual 0.41 N vs 0.36 N RMS force on
the flower path). Given a symmetric (dim, dim) ``mu_k`` the estimator therefore runs its
per-axis models along the principal axes of ``mu_k`` (see ``IntentionEstimator``).

Each axis i has its own single-output model (``ImpedanceModel(axis=i)`` / ``NaiveModel``);
axes with identical covariance share one local sparse GP (and its Σ). ``sparse=True`` uses
:class:`~impenv.estimators.gp.sparse.LocalSparseGP` on a grid of local models (O(B²) per sample);
``sparse=False`` uses :class:`~impenv.estimators.gp.regression.ExactGP` on the most recent
``max_points`` samples, refitted lazily before the next prediction (O(n³)).

Defaults are sized for the paper's 4 cm paths (NOTES.md), standard SE convention
``exp(−Σ (z − z')² / (2 l²))``: under the equilibrium prior the k_xd variance is
``(force_scale / μ_k)²`` with ``force_scale = 0.8 N`` (quasi-statically |x_d − x| ≈ |u| / k, so
≈ 2.7 mm for μ_k = 300 N/m) and the length scales are 0.02 m (position) and 0.3 m/s (velocity);
for θ = t variance 1e-2 m² (x_d itself, ±10 cm) and 0.1 s; force noise 1e-2 N²; no k_îint
term (it can absorb the signal and leave x_d unidentified). The local sparse grid is 5 × 5
models over (−0.15, 0.15)² m with (3 × 3) × (3 × 3) inducing inputs (velocities ±0.12 m/s),
weights of length scale half the centre spacing, models below half the largest weight untouched
(≈ 1.8 models per sample on the paper's paths).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from impenv.estimators.gp.impedance import ImpedanceModel
from impenv.estimators.gp.kernels import GPInputs, SquaredExponential
from impenv.estimators.gp.learning import (
    DEFAULT_HYPERPRIOR_KEYS,
    DEFAULT_HYPERPRIOR_STD,
    IMPEDANCE_PARAMS,
    fit_impedance_hyperparameters,
    get_impedance_params,
)
from impenv.estimators.gp.naive import NaiveModel
from impenv.estimators.gp.regression import ExactGP
from impenv.estimators.gp.sparse import LocalSparseGP, columns_to_inputs, make_local_grid

__all__ = ["MODELS", "THETAS", "AxisParameters", "IntentionEstimator", "principal_axes"]

MODELS = ("impedance", "naive")
THETAS = ("state", "position", "time")
_DEFAULT_XD = {  # (variance m² (None: from force_scale), length scales: m / m/s / s)
    "state": (None, (0.02, 0.3)),
    "position": (None, (0.02,)),
    "time": (1e-2, (0.1,)),
}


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


def _impedance_matrix(name: str, value, dim: int) -> np.ndarray:
    """A scalar, ``dim`` per-axis values or a symmetric (dim, dim) matrix -> (dim, dim) matrix."""
    arr = np.asarray(value, dtype=float)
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


def _hyperprior(std: float | dict[str, float] | None) -> dict[str, float] | None:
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


def _positive(name: str, value: float) -> float:
    v = float(value)
    if not (np.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be a finite value > 0, got {value!r}")
    return v


@dataclass
class _Group:
    """Axes sharing one covariance, with their sparse GP (or exact GPs)."""

    axes: np.ndarray
    sparse: LocalSparseGP | None


class IntentionEstimator:
    """Online estimate of the human's interaction force and desired trajectory.

    Args:
        dim: number of Cartesian axes.
        model: ``"impedance"`` (Medina et al. eqs. 9-18, deterministic impedance, equilibrium
            prior) or ``"naive"`` (GP(0, SE) on [x, ẋ]).
        theta: ``"state"`` (θ = [x, ẋ], default, the paper's local sparse setting),
            ``"position"`` (θ = x) or ``"time"`` (θ = t, exact GP only; pass ``t``).
        sparse: local sparse online GP (default) or exact GP.
        mu_m, mu_d, mu_k: expected human mass (kg), damping (Ns/m), stiffness (N/m); a scalar,
            one value per axis, or a symmetric (dim, dim) matrix for a coupled Cartesian
            impedance (e.g. an arm's ``J⁻ᵀ K_q J⁻¹``). The paper's model is diagonal, so with a
            non-diagonal ``mu_k`` each single-output model runs along one principal axis of
            ``mu_k`` (rows of :attr:`rotation`): inputs and forces are rotated into that frame and
            the estimates back (variances combine as independent axes); ``mu_d`` and ``mu_m``
            enter as their diagonals in that frame (exact for D ∝ K, as for the arm's muscles).
            The SE length scales are the same on every axis, so the kernels are unchanged by
            the rotation.
        xd_prior: ``"equilibrium"`` (eq. 18, μ_xd = x) or a constant μ_xd (m); ``None``: the
            equilibrium for state/position, 0 m for time.
        xd_variance: k_xd signal variance (m²); ``None``: ``(force_scale / μ_k)²`` per axis under
            the equilibrium prior (quasi-statically |x_d − x| ≈ |u| / k), 1e-2 for θ = t.
        force_scale: typical interaction force (N) that sets the default ``xd_variance``.
        xd_length_scale: k_xd length scales (standard convention): (position m, velocity m/s)
            for state, (position m,) for position, (time s,) for time; ``None``: the defaults.
        noise_variance: force noise σ_τ² (N²).
        residual_variance: variance of k_îint (N², SE with ``naive_length_scale``); 0 = absent.
        naive_variance, naive_length_scale: initial naive SE hyperparameters (N²; m, m/s).
        n_centres: local models per axis (grid over ``workspace``, m).
        n_position, n_velocity: inducing grid per local model, per axis (B = n_position^dim ·
            n_velocity^dim); velocities over ``velocity_range`` (m/s).
        weight_lengthscale: λ_w of the local weights (m); default half the centre spacing.
        threshold: relative weight below which a local model is not touched.
        forgetting: KRLS-T forgetting factor λ in (0, 1] (1 = none).
        max_points: exact GP: number of most recent samples kept.
        optimize_points: samples (evenly spaced) used to learn hyperparameters in ``fit``.
        n_restarts: random restarts of the hyperparameter search (integer >= 0).
        seed: seed of those restarts.
        hyperprior_std: impedance model only: standard deviation (natural-log units) of the
            log-normal hyperpriors on the learned μ_m, μ_d, μ_k and k_xd length scales, centred
            at the values given here, so ``fit(optimize=True)`` is type-II MAP rather than ML.
            A float applies to all four, a dict sets them by name (``learning.IMPEDANCE_PARAMS``),
            ``None`` is pure maximum likelihood. Default 0.5 (``DEFAULT_HYPERPRIOR_STD``: a factor
            e^0.5 ≈ 1.65 per standard deviation). Why: the likelihood cannot fix the absolute
            impedance (it sees μ·σ_xd only) and is nearly flat in μ_d (see ``learning``).

    Attributes:
        rotation: (dim, dim) orthogonal, rows = the model axes (identity unless ``mu_k`` is a
            non-diagonal matrix); ``mu_m``, ``mu_d``, ``mu_k`` hold the per-model-axis values.
        n_samples: samples absorbed; n_skipped: non-finite samples skipped.
        n_fit_failed: axes whose hyperparameter fit in the last ``fit(optimize=True)`` raised
            (ValueError / LinAlgError on uninformative data) and kept their previous
            hyperparameters; 0 after ``reset()`` or a fit without ``optimize``.
        valid: True once at least one sample was absorbed.
    """

    def __init__(
        self,
        dim: int = 2,
        model: str = "impedance",
        theta: str = "state",
        sparse: bool = True,
        mu_m: float | Sequence[float] | np.ndarray = 3.0,
        mu_d: float | Sequence[float] | np.ndarray = 15.0,
        mu_k: float | Sequence[float] | np.ndarray = 300.0,
        xd_prior: str | float | None = None,
        xd_variance: float | None = None,
        force_scale: float = 0.8,
        xd_length_scale: Sequence[float] | None = None,
        noise_variance: float = 1e-2,
        residual_variance: float = 0.0,
        naive_variance: float = 1.0,
        naive_length_scale: tuple[float, float] = (0.02, 0.1),
        n_centres: int = 5,
        workspace: tuple[float, float] = (-0.15, 0.15),
        n_position: int = 3,
        n_velocity: int = 3,
        velocity_range: tuple[float, float] = (-0.12, 0.12),
        weight_lengthscale: float | None = None,
        threshold: float = 0.5,
        forgetting: float = 1.0,
        max_points: int = 2000,
        optimize_points: int = 400,
        n_restarts: int = 2,
        seed: int = 0,
        hyperprior_std: float | dict[str, float] | None = DEFAULT_HYPERPRIOR_STD,
    ) -> None:
        if not (isinstance(dim, int | np.integer) and dim >= 1):
            raise ValueError(f"dim must be a positive integer, got {dim!r}")
        if model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}, got {model!r}")
        if theta not in THETAS:
            raise ValueError(f"theta must be one of {THETAS}, got {theta!r}")
        self.dim = int(dim)
        self.model = model
        self.theta = theta
        self.sparse = bool(sparse)
        mats = {
            n: _impedance_matrix(n, v, self.dim)
            for n, v in (("mu_m", mu_m), ("mu_d", mu_d), ("mu_k", mu_k))
        }
        self.rotation = principal_axes(mats["mu_k"])
        self.rotated = not np.array_equal(self.rotation, np.eye(self.dim))
        R = self.rotation
        self.mu_m, self.mu_d, self.mu_k = (
            np.diag(R @ mats[n] @ R.T).copy() for n in ("mu_m", "mu_d", "mu_k")
        )  # per model axis
        if np.any(np.concatenate([self.mu_m, self.mu_d, self.mu_k]) < 0):
            raise ValueError("mu_m, mu_d, mu_k must be >= 0 along the principal axes of mu_k")
        if self.theta == "time" and self.sparse and model == "impedance":
            raise ValueError("theta='time' needs sparse=False (the inducing grid is in x, ẋ)")
        dvar, dls = _DEFAULT_XD[self.theta]
        if xd_prior is None:
            xd_prior = 0.0 if self.theta == "time" else "equilibrium"
        if not (xd_prior == "equilibrium" or (np.isscalar(xd_prior) and np.isfinite(xd_prior))):
            raise ValueError(f"xd_prior must be 'equilibrium' or a finite float, got {xd_prior!r}")
        self.xd_prior = xd_prior if xd_prior == "equilibrium" else float(xd_prior)
        self.force_scale = _positive("force_scale", force_scale)
        if xd_variance is not None:
            self.xd_variance = np.full(self.dim, _positive("xd_variance", xd_variance))
        elif dvar is not None:
            self.xd_variance = np.full(self.dim, dvar)
        else:
            if np.any(self.mu_k <= 0):
                raise ValueError("mu_k must be > 0 unless xd_variance is given")
            self.xd_variance = (self.force_scale / self.mu_k) ** 2
        ls = dls if xd_length_scale is None else tuple(xd_length_scale)
        if len(ls) != len(dls):
            raise ValueError(f"xd_length_scale for theta={self.theta!r} has {len(dls)} entries")
        self.xd_length_scale = tuple(_positive("xd_length_scale", v) for v in ls)
        self.noise_variance = _positive("noise_variance", noise_variance)
        self.residual_variance = float(residual_variance)
        if not (np.isfinite(self.residual_variance) and self.residual_variance >= 0):
            raise ValueError(f"residual_variance must be >= 0, got {residual_variance!r}")
        self.naive_variance = _positive("naive_variance", naive_variance)
        self.naive_length_scale = tuple(
            _positive("naive_length_scale", v) for v in naive_length_scale
        )
        if len(self.naive_length_scale) != 2:
            raise ValueError("naive_length_scale is (position m, velocity m/s)")
        lo, hi = (float(v) for v in workspace)
        vlo, vhi = (float(v) for v in velocity_range)
        if not lo < hi:
            raise ValueError(f"workspace must be (low, high) with low < high, got {workspace!r}")
        if not vlo < vhi:
            raise ValueError(f"velocity_range must be (low, high), low < high: {velocity_range!r}")
        for name, v in (("n_centres", n_centres), ("n_position", n_position)):
            if not (isinstance(v, int | np.integer) and v >= 1):
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if not (isinstance(n_velocity, int | np.integer) and n_velocity >= 1):
            raise ValueError(f"n_velocity must be a positive integer, got {n_velocity!r}")
        self._grid = make_local_grid(
            (n_centres,) * self.dim,
            ((lo, hi),) * self.dim,
            (n_position,) * self.dim,
            (n_velocity,) * self.dim,
            ((vlo, vhi),) * self.dim,
        )
        self.weight_lengthscale = (
            0.5 * float(self._grid.spacing[0])
            if weight_lengthscale is None
            else _positive("weight_lengthscale", weight_lengthscale)
        )
        if not 0 <= threshold <= 1:
            raise ValueError(f"threshold must be in [0, 1], got {threshold!r}")
        if not 0 < forgetting <= 1:
            raise ValueError(f"forgetting must be in (0, 1], got {forgetting!r}")
        self.threshold = float(threshold)
        self.forgetting = float(forgetting)
        if int(max_points) < 1 or int(optimize_points) < 2:
            raise ValueError("max_points must be >= 1 and optimize_points >= 2")
        self.max_points = int(max_points)
        self.optimize_points = int(optimize_points)
        if isinstance(n_restarts, bool) or not (
            isinstance(n_restarts, int | np.integer) and n_restarts >= 0
        ):
            raise ValueError(f"n_restarts must be an integer >= 0, got {n_restarts!r}")
        self.n_restarts = int(n_restarts)
        self.seed = int(seed)
        self.hyperprior_std = _hyperprior(hyperprior_std)
        self.uses_acceleration = self.model == "impedance" and self.theta != "state"
        self.uses_time = self.model == "impedance" and self.theta == "time"
        self._ncols = (3 if self.uses_acceleration else 2) * self.dim + int(self.uses_time)
        self._to_inputs = self._time_inputs if self.uses_time else columns_to_inputs(self.dim)
        blocks = (self._ncols - int(self.uses_time)) // self.dim
        self._rotate_row = np.eye(self._ncols)  # one update row -> model frame, block-diagonal
        for j in range(blocks):
            self._rotate_row[
                j * self.dim : (j + 1) * self.dim, j * self.dim : (j + 1) * self.dim
            ] = self.rotation
        self._rotation_sq = self.rotation**2
        self.models = self._default_models()
        self._build()

    # ------------------------------------------------------------------ construction
    def _default_models(self) -> list:
        d = self.dim
        if self.model == "naive":
            ls = np.concatenate(
                [np.full(d, self.naive_length_scale[0]), np.full(d, self.naive_length_scale[1])]
            )
            kernel = SquaredExponential(self.naive_variance, ls, length_scale_bounds=(1e-3, 1e2))
            return [NaiveModel(d, kernel, self.noise_variance) for _ in range(d)]
        if self.theta == "state":
            ls = np.concatenate(
                [np.full(d, self.xd_length_scale[0]), np.full(d, self.xd_length_scale[1])]
            )
        elif self.theta == "position":
            ls = np.full(d, self.xd_length_scale[0])
        else:
            ls = np.array([self.xd_length_scale[0]])
        xd_prior = (
            [self.xd_prior] * d
            if self.xd_prior == "equilibrium"
            else list(self.rotation @ np.full(d, self.xd_prior))
        )
        k_hat = None
        if self.residual_variance > 0:
            nls = np.concatenate(
                [np.full(d, self.naive_length_scale[0]), np.full(d, self.naive_length_scale[1])]
            )
            k_hat = SquaredExponential(self.residual_variance, nls)
        return [
            ImpedanceModel(
                dim=d,
                axis=i,
                theta=self.theta,
                mu_m=self.mu_m[i],
                mu_d=self.mu_d[i],
                mu_k=self.mu_k[i],
                k_xd=SquaredExponential(float(self.xd_variance[i]), ls.copy()),
                k_hat=k_hat,
                noise_variance=self.noise_variance,
                xd_prior=xd_prior[i],
                zero_higher=self.theta == "state",
            )
            for i in range(d)
        ]

    @staticmethod
    def _cov_key(m) -> tuple:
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

    def _build(self) -> None:
        """Group axes by covariance and build their (empty) sparse GPs; reset the data."""
        keys: dict[tuple, list[int]] = {}
        for i, m in enumerate(self.models):
            keys.setdefault(self._cov_key(m), []).append(i)
        inducing = self._grid.inducing
        if self.uses_acceleration:  # inducing inputs carry ẍ = 0
            L, B, _ = inducing.shape
            inducing = np.concatenate([inducing, np.zeros((L, B, self.dim))], axis=-1)
        self._groups = []
        for axes in keys.values():
            sp = None
            if self.sparse:
                sp = LocalSparseGP(
                    [self.models[i] for i in axes],
                    self._grid.centres,
                    inducing,
                    noise_var=self.models[axes[0]].noise_variance,
                    to_inputs=self._to_inputs,
                    weight_lengthscale=self.weight_lengthscale,
                    threshold=self.threshold,
                    forgetting=self.forgetting,
                )
            self._groups.append(_Group(np.array(axes), sp))
        self.reset()

    def reset(self) -> None:
        """Forget all data (hyperparameters are kept)."""
        for g in self._groups:
            if g.sparse is not None:
                g.sparse.reset()
        self._Z = np.empty((0, self._ncols))
        self._U = np.empty((0, self.dim))
        self._exact: list[ExactGP] | None = None
        self.n_samples = 0
        self.n_skipped = 0
        self.n_fit_failed = 0

    @property
    def valid(self) -> bool:
        """Whether any sample has been absorbed (predictions are the prior before that)."""
        return self.n_samples > 0

    @property
    def has_intention(self) -> bool:
        """Whether the model has a desired trajectory (the impedance model)."""
        return self.model == "impedance"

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

    # ------------------------------------------------------------------ inputs
    def _time_inputs(self, z: np.ndarray) -> GPInputs:
        d = self.dim
        return GPInputs(z[:, :d], z[:, d : 2 * d], z[:, 2 * d : 3 * d], t=z[:, 3 * d])

    def _to_model(self, a: np.ndarray) -> np.ndarray:
        """Cartesian rows (n, dim) -> model-axis rows (the principal axes of ``mu_k``)."""
        return a @ self.rotation.T if self.rotated else a

    def _to_cartesian(self, mean: np.ndarray, var: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Model-axis (mean, var) rows -> Cartesian; the model axes are independent."""
        if not self.rotated:
            return mean, var
        return mean @ self.rotation, var @ self._rotation_sq

    def _rows(
        self, x: ArrayLike, xdot: ArrayLike, xddot: ArrayLike | None, t: ArrayLike | None
    ) -> np.ndarray:
        x = np.asarray(x, dtype=float).reshape(-1, self.dim)
        xdot = np.asarray(xdot, dtype=float).reshape(-1, self.dim)
        if x.shape != xdot.shape:
            raise ValueError(f"x and xdot must have the same shape, got {x.shape}, {xdot.shape}")
        cols = [self._to_model(x), self._to_model(xdot)]
        if self.uses_acceleration:
            xdd = np.zeros_like(x) if xddot is None else np.asarray(xddot, float)
            if xdd.size != x.size:
                raise ValueError(f"xddot must have shape {x.shape}, got {xdd.shape}")
            cols.append(self._to_model(xdd.reshape(x.shape)))
        if self.uses_time:
            if t is None:
                raise ValueError("theta='time' needs the sample times t (s)")
            tt = np.asarray(t, dtype=float).reshape(-1, 1)
            if tt.shape[0] != x.shape[0]:
                raise ValueError(f"t must have {x.shape[0]} entries, got {tt.shape[0]}")
            cols.append(tt)
        return np.hstack(cols)

    # ------------------------------------------------------------------ data
    def fit(
        self,
        x: ArrayLike,
        xdot: ArrayLike,
        xddot: ArrayLike | None,
        u: ArrayLike,
        optimize: bool = False,
        t: ArrayLike | None = None,
    ) -> IntentionEstimator:
        """Forget previous data and absorb a batch (n, dim) of samples in order.

        With ``optimize=True`` the hyperparameters are first learned by the log marginal
        likelihood on ``optimize_points`` evenly spaced samples: the naive SE per axis, or for
        the impedance model μ_m, μ_d, μ_k, the k_xd length scales and the noise (the k_xd
        variance stays fixed: the likelihood depends on μ·σ_xd only), with the log-normal
        hyperpriors of ``hyperprior_std`` centred at the constructor's values (MAP-II); an axis
        whose fit fails keeps its hyperparameters and is counted in ``n_fit_failed``. Non-finite
        rows are skipped and counted. ``t`` (n,) s is needed for ``theta="time"`` only.
        """
        Z = self._rows(x, xdot, xddot, t)
        U = np.asarray(u, dtype=float).reshape(-1, self.dim)
        if U.shape[0] != Z.shape[0]:
            raise ValueError(f"u has {U.shape[0]} rows, expected {Z.shape[0]}")
        U = self._to_model(U)
        ok = np.isfinite(Z).all(1) & np.isfinite(U).all(1)
        Z, U = Z[ok], U[ok]
        if optimize and Z.shape[0] >= 2:
            self._learn(Z, U)
        else:
            self.reset()
        self.n_skipped = int(np.count_nonzero(~ok))
        self._absorb(Z, U)
        return self

    def _learn(self, Z: np.ndarray, U: np.ndarray) -> None:
        idx = np.linspace(0, Z.shape[0] - 1, min(self.optimize_points, Z.shape[0]))
        idx = np.unique(idx.round().astype(int))
        A = self._to_inputs(Z[idx])
        rng = np.random.default_rng(self.seed)
        centres = self._default_models()  # hyperprior centres: the constructor's values
        failed = 0
        for i, m in enumerate(self.models):
            try:
                if isinstance(m, NaiveModel):
                    m.fit_hyperparameters(
                        A,
                        U[idx, i],
                        n_restarts=self.n_restarts,
                        random_state=rng,
                        max_points=self.optimize_points,
                    )
                else:
                    fit_impedance_hyperparameters(
                        m,
                        A,
                        U[idx, i],
                        n_restarts=self.n_restarts,
                        random_state=rng,
                        max_points=self.optimize_points,
                        log_prior_std=self.hyperprior_std,
                        log_prior_mean=get_impedance_params(centres[i]),
                    )
            except (ValueError, np.linalg.LinAlgError):
                failed += 1  # uninformative data: keep this axis' current hyperparameters
        self._build()  # resets the data and the counters
        self.n_fit_failed = failed

    def _absorb(self, Z: np.ndarray, U: np.ndarray) -> None:
        if Z.shape[0] == 0:
            return
        self.n_samples += Z.shape[0]
        if self.sparse:
            for g in self._groups:
                g.sparse.update_batch(Z, U[:, g.axes])
        else:
            self._Z = np.vstack([self._Z, Z])[-self.max_points :]
            self._U = np.vstack([self._U, U])[-self.max_points :]
            self._exact = None

    def update(
        self,
        x: ArrayLike,
        xdot: ArrayLike,
        xddot: ArrayLike | None,
        u: ArrayLike,
        t: float | None = None,
    ) -> bool:
        """Absorb one sample: ``x`` m, ``xdot`` m/s, ``xddot`` m/s² (used with θ = x or t only,
        else may be None), ``u`` N, each (dim,); ``t`` in s for θ = t.

        Returns False (and counts it in ``n_skipped``) if the sample is not finite.
        """
        parts = [np.asarray(x, dtype=float).reshape(-1), np.asarray(xdot, dtype=float).reshape(-1)]
        if self.uses_acceleration:
            parts.append(np.asarray(xddot, dtype=float).reshape(-1))
        if self.uses_time:
            parts.append(np.array([np.nan if t is None else float(t)]))
        z = np.concatenate(parts)
        u = np.asarray(u, dtype=float).reshape(-1)
        if z.shape[0] != self._ncols or u.shape[0] != self.dim:
            raise ValueError(f"update expects (dim,) = ({self.dim},) arrays")
        if not (np.isfinite(z).all() and np.isfinite(u).all()):
            self.n_skipped += 1
            return False
        if self.rotated:  # x, ẋ (, ẍ) blocks into the model frame (t unchanged)
            z = self._rotate_row @ z
            u = self.rotation @ u
        self.n_samples += 1
        if self.sparse:
            for g in self._groups:
                g.sparse.update(z, u[g.axes])
        else:
            self._Z = np.vstack([self._Z, z])[-self.max_points :]
            self._U = np.vstack([self._U, u])[-self.max_points :]
            self._exact = None
        return True

    # ------------------------------------------------------------------ prediction
    def _exact_gps(self) -> list[ExactGP]:
        if self._exact is None:
            A = self._to_inputs(self._Z)
            self._exact = [ExactGP(m).fit(A, self._U[:, i]) for i, m in enumerate(self.models)]
        return self._exact

    def _predict(
        self, Z: np.ndarray, desired: bool, include_noise: bool
    ) -> tuple[np.ndarray, np.ndarray]:
        n = Z.shape[0]
        mean = np.full((n, self.dim), np.nan)
        var = np.full((n, self.dim), np.nan)
        ok = np.isfinite(Z).all(1)
        if not ok.any():
            return mean, var
        Zo = Z[ok]
        if self.sparse:
            rows = np.flatnonzero(ok)
            for g in self._groups:
                f = g.sparse.predict_desired if desired else g.sparse.predict
                m, v = f(Zo)
                if n == 1:
                    mean[0, g.axes] = m[0]
                    var[0, g.axes] = v[0]
                else:
                    mean[np.ix_(rows, g.axes)] = m
                    var[np.ix_(rows, g.axes)] = v
        else:
            S = self._to_inputs(Zo)
            for i, m in enumerate(self.models):
                if self.n_samples == 0 or self._Z.shape[0] == 0:
                    mu = m.prior_mean_xd(S) if desired else m.mean(S)
                    v = m.prior_var_xd(S) if desired else m.diag(S)
                else:
                    gp = self._exact_gps()[i]
                    mu, sd = gp.predict_desired(S) if desired else gp.predict(S, return_std=True)
                    v = sd**2
                mean[ok, i] = mu
                var[ok, i] = v
        if include_noise and not desired:
            var[ok] += np.array([m.noise_variance for m in self.models])
        return mean, var

    def predict_force(
        self,
        x: ArrayLike,
        xdot: ArrayLike,
        xddot: ArrayLike | None = None,
        include_noise: bool = False,
        t: ArrayLike | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Posterior of u_int at (n, dim) states: mean (n, dim) N, variance (n, dim) N².

        ``xddot`` is used only by the impedance model with θ = x or t, ``t`` (n,) s only with
        θ = t. With ``include_noise`` the variance is that of a measured force (as MSLL needs).
        Rows with non-finite inputs give NaN.
        """
        return self._to_cartesian(
            *self._predict(self._rows(x, xdot, xddot, t), False, include_noise)
        )

    def predict_desired(
        self, x: ArrayLike, xdot: ArrayLike, t: ArrayLike | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Posterior of the desired position x_d at (n, dim) states: mean (n, dim) m, var m².

        Only for the impedance model (``has_intention``); ``t`` (n,) s for θ = t. Rows with
        non-finite inputs give NaN.
        """
        if not self.has_intention:
            raise ValueError("model='naive' has no desired trajectory; use model='impedance'")
        x = np.asarray(x, dtype=float).reshape(-1, self.dim)
        if self.sparse and x.shape[0] == 1 and not self.uses_acceleration:  # per-sample path
            z = np.concatenate([x[0], np.asarray(xdot, dtype=float).reshape(-1)])[None]
            if z.shape[1] == self._ncols and np.isfinite(z).all():
                if self.rotated:
                    z = (self._rotate_row[: 2 * self.dim, : 2 * self.dim] @ z[0])[None]
                mean = np.empty((1, self.dim))
                var = np.empty((1, self.dim))
                for g in self._groups:
                    m, v = g.sparse.predict_desired(z)
                    mean[0, g.axes] = m[0]
                    var[0, g.axes] = v[0]
                return self._to_cartesian(mean, var)
        return self._to_cartesian(
            *self._predict(self._rows(x, xdot, np.zeros_like(x), t), True, False)
        )
