"""Local sparse online GP: a grid of local models, each a KRLS-T filter on fixed inducing inputs.

Model (Nguyen-Tuong et al. 2010 for the local averaging; Van Vaerenbergh et al. 2012, KRLS-T, for
the per-model recursion; see ``shared/papers/NOTES.md``). Local model ``l`` has ``B`` fixed
inducing inputs ``U_l`` and keeps the Gaussian posterior ``N(m(U_l) + a_l, Σ_l)`` of the latent
force at ``U_l``. Each observation ``y = f(z) + ε``, ``ε ~ N(0, σ_n²)``, is treated with the
FITC-type conditional ``f(z) | f_U ~ N(m(z) + qᵀ(f_U − m_U), γ²)``, ``q = Q k_U(z)``,
``Q = K_UU⁻¹``, ``γ² = k(z, z) − k_U(z)ᵀ q``; one observation is the rank-one Kalman update

    h = Σ q,  s = σ_n² + γ² + qᵀ h,  a ← a + h (y − m(z) − qᵀ a) / s,  Σ ← Σ − h hᵀ / s,

in O(B²). Optional forgetting (λ < 1) before each update: ``Σ ← λΣ + (1 − λ)K_UU``, ``a ← √λ a``.
Prediction of the latent force: mean ``m(z*) + k*ᵀ Q a``, variance ``k** − k*ᵀ Q k* + k*ᵀ QΣQ k*``.
The desired trajectory (which is jointly Gaussian with f) uses the same conditional independence
given f_U, with ``c = Cov[f(U), x_d(θ*)]``:

    E[x_d*]   = μ_xd* + cᵀ Q a
    Var[x_d*] = k_xd** − cᵀ (Q − QΣQ) c                 (``desired_variance="fitc"``)
              = [k_xd** − cᵀQc] + cᵀQΣQc,

the conditional's residual (the prior variance of x_d that the inducing values do not carry,
independent of the data) plus the posterior variance of the inducing-span part.
``desired_variance="projected"`` drops the residual and rescales the span's posterior to the
prior without data: ``v = cᵀQΣQc · k_xd** / cᵀQc`` (``cᵀQΣQc = cᵀ(Q − C)c``; with no data
Σ = K_UU and ``v = k_xd**``). Where the inducing inputs are as far apart as the length scale
the residual is a floor of the sparse approximation (the data pin x_d along the path, but the
conditional independence given f_U forgets them), and it can be most of the FITC band; the
rescaling keeps the band of a model without data at the prior instead of the span's share of
it. It also combines the local models as a mixture, ``Σ_l w_l (v_l + (m_l − m̄)²) / Σ_l w_l``
(the spread of their means added; with several outputs the spread is averaged over them),
where ``"fitc"`` averages their variances.

With inducing inputs equal to the training inputs (γ² = 0 there) all of this is the exact GP.

Stored per model, as in KRLS-T: ``α = Q a`` and ``C = Q − QΣQ`` (so a prediction is one
matrix-vector product): with ``q = Q k``, ``v = q − C k``, ``s = σ_n² + k(z, z) − kᵀ C k``,
``α ← α + v (y − m(z) − kᵀα)/s``, ``C ← C + v vᵀ/s``; forgetting ``C ← λC``, ``α ← √λ α``;
mean ``m(z*) + k*ᵀα``, variance ``k** − k*ᵀ C k*``; x_d: ``μ_xd* + cᵀα``, ``k_xd** − cᵀ C c``.
``a`` and ``Σ`` are available as properties. Per model they are stacked with Q as
``S = [Q; C; αᵀ]``: the products ``S k``, ``S c`` give every term of an update and of the x_d
posterior at its input, and one in-place rank-one update (BLAS ``dger``) on ``[C; αᵀ]`` moves
C and α together.

Local models: centres ``c_l`` on a grid over the workspace (positions), weight
``w_l(z) = exp(−½ |p(z) − c_l|² / λ_w²)`` on the position columns ``p(z)``; a sample updates every
model with normalised weight ``w_l / max_l w_l ≥ threshold`` (at least the nearest one), and
predictions are the ``w``-weighted averages of those models' means and variances.

Covariance models follow the core API (``ImpedanceModel``, ``NaiveModel``; one output each):
``cov(A, B)``, ``diag(A)``, ``mean(A)`` and, for the desired trajectory, ``cross_xd(A, S)``,
``prior_var_xd(S)``, ``prior_mean_xd(S)``, where ``A``, ``B``, ``S`` are whatever ``to_inputs(z)``
returns (by default :class:`GPInputs` built from the columns ``z = [x, ẋ(, ẍ)]``). Internally
everything is kept as rows of ``z``.

Hot path: a model may offer a closed-form evaluator of one sample's kernel row, prior variance
and x_d cross-covariance against all used inducing inputs (``model.row_evaluator()``, a
:class:`RowEvaluator`; the impedance model does for its paper configuration, θ = [x, ẋ] with
acceleration zeroed and deterministic impedance); models that return None use their own
``cov``/``diag``/``cross_xd``. Several GPs on one grid that differ only in their impedance
(one per model axis once the impedance is not isotropic) are updated and queried together by
:class:`FusedLocalGPs`: one weight pass, one kernel geometry and one product for all their rows.
An x_d query at a state that is not the last update's input is served the same way for all GPs
on the grid (one or several): one weight pass and one geometry for their cross rows ``c``, then
per GP and used model one product ``S c`` and its quadratic forms.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from operator import mul
from typing import Any, Protocol

import numpy as np
from scipy.linalg import cho_solve, solve_triangular
from scipy.linalg.blas import dger

from impenv.estimators._linalg import cholesky_jitter, jittered_inverse
from impenv.estimators._validation import check_choice
from impenv.estimators.gp.inputs import GPInputs

#: the x_d variance rules of ``desired_variance`` (module docstring)
DESIRED_VARIANCES = ("fitc", "projected")

__all__ = [
    "DESIRED_VARIANCES",
    "CovarianceModel",
    "FusedLocalGPs",
    "LocalGrid",
    "LocalSparseGP",
    "RowEvaluator",
    "columns_to_inputs",
    "make_local_grid",
    "projected_variance",
]


class CovarianceModel(Protocol):
    """What the sparse GP needs from a (single-output) model; inputs come from ``to_inputs(z)``."""

    def cov(self, A: Any, B: Any) -> np.ndarray:
        """Latent force covariance (nA, nB), without observation noise (N²)."""
        ...

    def diag(self, A: Any) -> np.ndarray:
        """Diagonal of ``cov(A, A)`` (nA,) (N²)."""
        ...

    def mean(self, A: Any) -> np.ndarray:
        """Prior mean of the force (nA,) (N)."""
        ...

    def cross_xd(self, A: Any, star: Any) -> np.ndarray:
        """``Cov[u(A), x_d(star)]`` (nA, n*) (N·m)."""
        ...

    def prior_var_xd(self, star: Any) -> np.ndarray:
        """Prior variance of ``x_d(star)`` (n*,) (m²)."""
        ...

    def prior_mean_xd(self, star: Any) -> np.ndarray:
        """Prior mean of ``x_d(star)`` (n*,) (m)."""
        ...

    def row_evaluator(self) -> RowEvaluator | None:
        """The model's closed-form evaluator of one sample's rows, or None (generic path)."""
        ...


class RowEvaluator(Protocol):
    """Closed-form rows of a model for one sample against many inputs ``z = [x, ẋ]`` rows.

    Offered by the model itself (``row_evaluator()``), so a change of the model's kernel is a
    change of its evaluator; the evaluator assumes zero prior force mean and the prior mean
    x_d = x (the equilibrium prior), as the models that offer one guarantee.
    """

    var: float  # prior variance of x_d (m²)

    def prepared(self, U: np.ndarray) -> np.ndarray:
        """Per-input quantities of rows ``U`` (..., F) that :meth:`rows` may reuse
        (precomputable)."""
        ...

    def rows(
        self, U: np.ndarray, z1: np.ndarray, pre: np.ndarray | None = None
    ) -> tuple[np.ndarray, float, np.ndarray]:
        """``(cov(U, z), cov(z, z), cross_xd(U, z))`` for rows ``U`` and one sample ``z1``."""
        ...


def projected_variance(span: Any, quad: Any, prior: Any) -> Any:
    """The projected x_d variance ``(cᵀQc − cᵀCc) k_xd** / cᵀQc`` of ``span`` = cᵀQc,
    ``quad`` = cᵀCc and ``prior`` = k_xd** (m²; floats or arrays): the inducing-span posterior
    rescaled to the prior without data (module docstring)."""
    return (span - quad) * (prior / np.maximum(span, 1e-300 * prior))


class columns_to_inputs:
    """``z = [x, ẋ]`` (n, 2·dim) or ``[x, ẋ, ẍ]`` (n, 3·dim) rows → :class:`GPInputs`."""

    def __init__(self, dim: int) -> None:
        self.dim = int(dim)

    def __call__(self, z: np.ndarray) -> GPInputs:
        d = self.dim
        xdd = z[:, 2 * d : 3 * d] if z.shape[1] >= 3 * d else None
        return GPInputs(z[:, :d], z[:, d : 2 * d], xdd)


@dataclass(frozen=True)
class LocalGrid:
    """Centres (L, p) in m and inducing inputs (L, B, D) of a grid of local models."""

    centres: np.ndarray
    inducing: np.ndarray
    spacing: np.ndarray  # (p,) distance between neighbouring centres, m


def make_local_grid(
    n_centres: Sequence[int] = (5, 5),
    workspace: Sequence[tuple[float, float]] = ((-0.15, 0.15), (-0.15, 0.15)),
    n_position: Sequence[int] = (3, 3),
    n_velocity: Sequence[int] = (3, 3),
    velocity_range: Sequence[tuple[float, float]] = ((-0.12, 0.12), (-0.12, 0.12)),
) -> LocalGrid:
    """Grid of local models over ``workspace`` (m) with inducing inputs ``z = [x, ẋ]``.

    Centres sit at the middles of ``n_centres`` equal cells. Each model's inducing positions are a
    ``n_position`` grid spanning its own cell (offsets ``±spacing/3`` for 3 points, so the union
    over models is a uniform grid), crossed with a ``n_velocity`` grid over ``velocity_range``
    (m/s): ``B = prod(n_position) · prod(n_velocity)`` inducing inputs per model (81 by default).
    Pass ``n_velocity=()`` for position-only inputs.
    """
    p = len(n_centres)
    if len(workspace) != p or len(n_position) != p:
        raise ValueError("n_centres, workspace and n_position must have the same length")
    spacing = np.array([(hi - lo) / n for (lo, hi), n in zip(workspace, n_centres, strict=True)])
    axes = [
        lo + (np.arange(n) + 0.5) * s
        for (lo, _), n, s in zip(workspace, n_centres, spacing, strict=True)
    ]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, p)
    offsets = [
        (np.arange(n) - (n - 1) / 2) * (s / n) for n, s in zip(n_position, spacing, strict=True)
    ]
    off = np.stack(np.meshgrid(*offsets, indexing="ij"), axis=-1).reshape(-1, p)
    pos = centres[:, None, :] + off[None, :, :]  # (L, Bp, p)
    if len(n_velocity) == 0:
        return LocalGrid(centres, pos, spacing)
    vel_axes = [
        np.linspace(lo, hi, n) if n > 1 else np.array([0.5 * (lo + hi)])
        for (lo, hi), n in zip(velocity_range, n_velocity, strict=True)
    ]
    vel = np.stack(np.meshgrid(*vel_axes, indexing="ij"), axis=-1).reshape(-1, len(n_velocity))
    L, bp = pos.shape[:2]
    bv = vel.shape[0]
    z = np.concatenate(
        [
            np.repeat(pos[:, :, None, :], bv, axis=2),
            np.broadcast_to(vel[None, None, :, :], (L, bp, bv, vel.shape[1])),
        ],
        axis=-1,
    ).reshape(L, bp * bv, p + vel.shape[1])
    return LocalGrid(centres, z, spacing)


class LocalSparseGP:
    """Weighted local sparse online GPs for ``P`` outputs that share one covariance.

    Args:
        models: one model per output (length ``P``), core API (see module docstring). Outputs
            share the covariance of ``models[0]`` (``cov``, ``diag``, ``cross_xd``,
            ``prior_var_xd``) and therefore ``Σ_l``; each output keeps its own means (``mean``,
            ``prior_mean_xd``) and its own ``a_l``. Use one instance per distinct covariance.
        centres: (L, p) local model centres, m.
        inducing: (L, B, D) inducing inputs per model (rows of ``z``).
        noise_var: observation noise variance σ_n² (N²), > 0; default ``models[0].noise_variance``.
        to_inputs: maps rows of ``z`` to the models' input type; default
            :func:`columns_to_inputs` with ``dim = p`` (pass ``lambda z: z`` for array models).
        weight_lengthscale: λ_w of the weight kernel on the position columns, m (scalar or (p,)).
        weight_columns: columns of ``z`` the weights use (default: the first ``p``).
        threshold: a model is used when its weight is ≥ ``threshold`` × the largest weight.
        forgetting: λ in (0, 1]; 1 means no forgetting.
        jitter: relative jitter of the Cholesky of K_UU.
        desired_variance: ``"fitc"`` (the conditional's x_d variance, residual included) or
            ``"projected"`` (the inducing-span posterior rescaled to the prior without data,
            the local models as a mixture; module docstring).
    """

    def __init__(
        self,
        models: Sequence[CovarianceModel],
        centres: np.ndarray,
        inducing: np.ndarray,
        noise_var: float | None = None,
        to_inputs: Callable[[np.ndarray], Any] | None = None,
        weight_lengthscale: float | Sequence[float] = 0.03,
        weight_columns: Sequence[int] | None = None,
        threshold: float = 0.5,
        forgetting: float = 1.0,
        jitter: float = 1e-8,
        desired_variance: str = "fitc",
    ) -> None:
        check_choice("desired_variance", desired_variance, DESIRED_VARIANCES)
        if len(models) == 0:
            raise ValueError("models must contain at least one model")
        noise_var = float(models[0].noise_variance) if noise_var is None else float(noise_var)
        if not noise_var > 0:
            raise ValueError(f"noise_var must be > 0, got {noise_var}")
        if not 0 < forgetting <= 1:
            raise ValueError(f"forgetting must be in (0, 1], got {forgetting}")
        if not 0 <= threshold <= 1:
            raise ValueError(f"threshold must be in [0, 1], got {threshold}")
        self.models = list(models)
        self.centres = np.atleast_2d(np.asarray(centres, dtype=float))
        self.inducing = np.asarray(inducing, dtype=float)
        if self.inducing.ndim != 3 or self.inducing.shape[0] != self.centres.shape[0]:
            raise ValueError("inducing must have shape (L, B, D) with L = len(centres)")
        L = self.inducing.shape[0]
        p = self.centres.shape[1]
        self.to_inputs = columns_to_inputs(p) if to_inputs is None else to_inputs
        self.weight_columns = np.arange(p) if weight_columns is None else np.asarray(weight_columns)
        lw = np.broadcast_to(np.asarray(weight_lengthscale, dtype=float), (p,))
        if np.any(lw <= 0):
            raise ValueError("weight_lengthscale must be > 0")
        self._inv_lw = 1.0 / lw
        # single-row weights (:meth:`_touched`): log w_l − max = h_l − max h with
        # h_l = c_l·p/λ² − |c_l/λ|²/2 (the |p/λ|² term is common to all models)
        self._wcols = slice(0, p) if weight_columns is None else self.weight_columns
        self._wc = self.centres * lw**-2
        self._wn = 0.5 * ((self.centres * self._inv_lw) ** 2).sum(axis=1)
        self.noise_var = noise_var
        self.threshold = float(threshold)
        self._log_threshold = math.log(threshold) if threshold > 0 else -math.inf
        self.forgetting = float(forgetting)
        self.n_outputs = len(self.models)
        cov_model = self.models[0]
        # the closed-form rows assume the column layout z = [x, ẋ] of columns_to_inputs
        self._fast = (
            cov_model.row_evaluator() if isinstance(self.to_inputs, columns_to_inputs) else None
        )
        stack = getattr(self._fast, "stack", None)
        #: the evaluator's rows as a stack of one (its in-place massless rows), or None
        self._stacked = None if stack is None else stack([self._fast])
        self._has_xd = hasattr(cov_model, "cross_xd")
        # equilibrium-prior shortcuts of the fast path: E[u] = 0, E[x_d] = x_axis
        self._axes = [int(m.axis) for m in self.models] if self._fast is not None else None
        self.jitter = float(jitter)
        self.projected = desired_variance == "projected"
        self._prior_matrices()
        self.n_updates = np.zeros(L, dtype=np.int64)
        #: the last fast update's input key and the x_d posterior there: the mean minus the
        #: prior mean (P floats) and the variance (the local models combined)
        self._cache: tuple | None = None
        self.record_innovations = False
        self.reset()

    def _prior_matrices(self) -> None:
        """Storage for K_UU and Q = K_UU⁻¹ per local model (derived from the models: not
        pickled), filled lazily the first time a model absorbs data (:meth:`_prepare`): a
        model that never does needs neither (its α and C stay 0)."""
        L, B = self.inducing.shape[:2]
        P = self.n_outputs
        self._kuu = np.zeros((L, B, B))
        # Q = K_UU⁻¹, C and αᵀ stacked per model: one product gives Q k, C k and αᵀk, and
        # one rank-one update (BLAS dger) moves C and α together
        self._qca = np.zeros((L, 2 * B + P, B))
        self._work = np.zeros((2, 2 * B + P))  # [S k; S c] of one model, S its stack
        self._vy = np.zeros(B + P)  # [v; e] of one rank-one update
        # views of one update: [[Q k, C k], [Q c, C c]], [αᵀk; αᵀc], Q k, C k, S k, S c; per
        # model S and the (Fortran-ordered) transpose of its [C; αᵀ] rows
        w = self._work
        self._views = (
            w[:, : 2 * B].reshape(2, 2, B), w[:, 2 * B :], w[0, :B], w[0, B : 2 * B], w[0], w[1]
        )  # fmt: skip
        self._stacks = list(self._qca)
        self._ca_t = [S[B:].T for S in self._stacks]
        self._ready = np.zeros(L, dtype=bool)
        self._pre = self._fast.prepared(self.inducing) if self._fast is not None else None
        self._rows_cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    def _prepare(self, idx: np.ndarray) -> None:
        """K_UU and Q of the local models ``idx`` that do not have them yet."""
        ready = self._ready[idx]
        if ready.all():
            return
        todo = idx[~ready]
        B = self.inducing.shape[1]
        for l_ in todo:
            Ul = self.to_inputs(self.inducing[l_])
            kuu = self.models[0].cov(Ul, Ul)
            self._kuu[l_] = 0.5 * (kuu + kuu.T)
            self._qca[l_, :B] = jittered_inverse(self._kuu[l_], self.jitter)
        self._ready[todo] = True

    @property
    def _q(self) -> np.ndarray:
        """Q = K_UU⁻¹ per local model (L, B, B), a view into the stacked ``[Q; C; αᵀ]``."""
        return self._qca[:, : self.inducing.shape[1]]

    @property
    def C(self) -> np.ndarray:
        """C = Q − QΣQ per local model (L, B, B), a view into the stacked ``[Q; C; αᵀ]``."""
        B = self.inducing.shape[1]
        return self._qca[:, B : 2 * B]

    @property
    def alpha(self) -> np.ndarray:
        """α = Q a per local model (L, B, P), a view into the stacked ``[Q; C; αᵀ]``."""
        return self._qca[:, 2 * self.inducing.shape[1] :].transpose(0, 2, 1)

    def __getstate__(self) -> dict[str, Any]:
        """Pickle the data-dependent state only: α, and C of the models that were updated."""
        state = self.__dict__.copy()
        for key in ("_kuu", "_qca", "_work", "_vy", "_views", "_stacks", "_ca_t", "_pre",
                    "_rows_cache"):  # fmt: skip
            del state[key]
        state["_ready"] = self._ready.copy()
        used = np.flatnonzero(np.any(self.C != 0.0, axis=(1, 2)))
        state["_c_used"] = (used, self.C[used].copy())
        state["_alpha"] = self.alpha.copy()
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        used, c_used = state.pop("_c_used")
        ready = state.pop("_ready")
        alpha = state.pop("_alpha")
        self.__dict__.update(state)
        self._prior_matrices()  # deterministic: the same K_UU and Q as before pickling
        self._prepare(np.flatnonzero(ready))
        self.C[used] = c_used
        self.alpha[...] = alpha

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to the prior: Σ_l = K_UU, a_l = 0 (α = 0, C = 0)."""
        self._qca[:, self.inducing.shape[1] :] = 0.0  # C and α
        self.n_updates[:] = 0
        self._cache = None
        self._innov: list[np.ndarray | list] = []  # (n, P) rows, concatenated when popped
        self.n_pending_innovations = 0

    def pop_innovations(self) -> np.ndarray:
        """Standardised one-step-ahead innovations (n, P) of the observations since the last
        call (with ``record_innovations``): ``(y − E[y | past]) / sd[y | past]`` of each
        observation's nearest local model (weight 1), in order."""
        out = np.concatenate(self._innov) if self._innov else np.empty((0, self.n_outputs))
        self._innov = []
        self.n_pending_innovations = 0
        return out.reshape(-1, self.n_outputs)

    @property
    def a(self) -> np.ndarray:
        """Posterior mean of f(U) minus its prior mean, (L, B, P): ``K_UU α``."""
        self._prepare(np.arange(self.n_models))
        return self._kuu @ self.alpha

    @property
    def sigma(self) -> np.ndarray:
        """Posterior covariance of f(U), (L, B, B): ``K_UU − K_UU C K_UU``."""
        self._prepare(np.arange(self.n_models))
        return self._kuu - self._kuu @ self.C @ self._kuu

    def kuu_inverse(self, idx: np.ndarray) -> np.ndarray:
        """Q = K_UU⁻¹ (len(idx), B, B) of the local models ``idx`` (factorised on first use)."""
        idx = np.asarray(idx, dtype=np.intp)
        self._prepare(idx)
        return self._q[idx].copy()

    @property
    def n_models(self) -> int:
        """Number of local models L."""
        return self.centres.shape[0]

    # ---------------------------------------------------------------- weights
    def weights(self, z: np.ndarray) -> np.ndarray:
        """Normalised local weights (n, L): ``w_l / max_l w_l`` with below-threshold set to 0."""
        pos = z[:, self.weight_columns]
        d = (pos[:, None, :] - self.centres[None, :, :]) * self._inv_lw
        logw = -0.5 * np.einsum("nlp,nlp->nl", d, d)
        w = np.exp(logw - logw.max(axis=1, keepdims=True))
        w[w < self.threshold] = 0.0
        return w

    def _touched(self, z1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Indices and normalised weights of the models used for one input row ``z1`` (D,)."""
        h = self._wc @ z1[self._wcols]
        h -= self._wn
        top = h.max()
        idx = (h >= top + self._log_threshold).nonzero()[0]
        return idx, np.exp(h[idx] - top)

    def _touched_rows(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """Used models, weights, rows ``[k; c]`` (2, nt·B) and k_zz of one sample ``z`` (1, D)
        (closed-form rows)."""
        idx, w = self._touched(z[0])
        U, pre = self._inducing_rows(idx)
        if self._stacked is not None:
            kc, kzz = self._stacked.rows_of(self._fast, U, z[0], pre)
            return idx, w, kc[0], kzz[0]
        k, kzz, c = self._fast.rows(U, z[0], pre)
        return idx, w, np.stack((k, c)), kzz

    def _inducing_rows(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Inducing rows (nt·B, D) and their precomputed features (``prepared``) of the models
        ``idx`` (cached per set of models: a sample touches one of few neighbourhoods)."""
        key = idx.tobytes()
        hit = self._rows_cache.get(key)
        if hit is None:
            if len(self._rows_cache) >= 4096:
                self._rows_cache.clear()
            hit = self._rows_cache[key] = (
                self.inducing[idx].reshape(-1, self.inducing.shape[2]),
                self._pre[idx].reshape(-1, self._pre.shape[-1]),
            )
        return hit

    def _rows(
        self, idx: np.ndarray, z: np.ndarray, need_k: bool, need_c: bool
    ) -> tuple[np.ndarray | None, float, np.ndarray | None]:
        """Kernel rows (nt, B), prior variance and x_d cross rows (nt, B) of one sample z (1, D)."""
        B, D = self.inducing.shape[1:]
        U = self.inducing[idx].reshape(-1, D)
        model = self.models[0]
        Ui, zi = self.to_inputs(U), self.to_inputs(z)
        k = model.cov(Ui, zi).reshape(idx.size, B) if need_k else None
        kzz = float(model.diag(zi)[0]) if need_k else 0.0
        c = model.cross_xd(Ui, zi).reshape(idx.size, B) if need_c and self._has_xd else None
        return k, kzz, c

    # ----------------------------------------------------------------- update
    def update(self, z: np.ndarray, y: np.ndarray) -> None:
        """One observation: ``z`` (D,), ``y`` (P,) in N. O(B²) per used local model.

        With closed-form rows the x_d posterior at ``z`` after the update is computed on the
        way (:meth:`_update_fast`) and kept for a ``predict_desired`` at the same input."""
        z = np.asarray(z, dtype=float).reshape(1, -1)
        y = np.asarray(y, dtype=float).reshape(-1)
        self._cache = None
        if self._fast is not None:
            idx, w, kc, kzz = self._touched_rows(z)
            self._update_fast(z.tobytes(), y, idx, w, kc, kzz)
            return
        idx, w = self._touched(z[0])
        k, kzz, _ = self._rows(idx, z, need_k=True, need_c=False)
        zi = self.to_inputs(z)
        r0 = y - np.array([float(m.mean(zi)[0]) for m in self.models])
        self._prepare(idx)
        lam = self.forgetting
        B = k.shape[1]
        record = self.record_innovations
        for j, l_ in enumerate(idx):
            C = self.C[l_]
            al = self.alpha[l_]
            kj = k[j]
            if lam < 1.0:
                C *= lam
                al *= np.sqrt(lam)
            qc = self._qca[l_, : 2 * B] @ kj  # [Q k; C k]
            ck = qc[B:]
            v = qc[:B] - ck
            s = self.noise_var + max(kzz - kj @ ck, 0.0)
            e = r0 - kj @ al  # innovation: y − E[y | past] of this model
            if record and w[j] == 1.0:  # the nearest model's
                self._record((e / np.sqrt(s))[None])
                record = False
            al += v[:, None] * (e / s)
            C += v[:, None] * (v / s)
        self.n_updates[idx] += 1

    def _record(self, z: np.ndarray | list) -> None:
        self._innov.append(z)
        self.n_pending_innovations += 1

    def _update_fast(
        self, key: bytes, y: np.ndarray, idx: np.ndarray, w: np.ndarray, kc: np.ndarray,
        kzz: float,
    ) -> None:  # fmt: skip
        """:meth:`update` of the input with bytes ``key``, used models ``idx``, weights ``w``
        and closed-form rows ``kc`` (2, nt·B) = [k; c] (zero prior force mean).

        Per used model, with S = [Q; C; αᵀ] its stack: two products ``S k``, ``S c`` and one
        (2, 2, B) × (B, 2) product with ``[k, c]`` give every scalar of the update and the x_d
        posterior at the input after it (``cᵀα + (cᵀv) e / s``, ``k_xd − cᵀCc − (cᵀv)² / s``
        or, projected, ``(cᵀQc − …) k_xd / cᵀQc``); one in-place BLAS ``dger`` on ``[C; αᵀ]`` does
        ``C ← C + v vᵀ / s`` and ``α ← α + v eᵀ / s``. The models' posteriors are combined
        and kept for ``predict_desired`` at the same input."""
        self._prepare(idx)
        lam = self.forgetting
        B = self.inducing.shape[1]
        record = self.record_innovations
        stacks, ca_t, vy = self._stacks, self._ca_t, self._vy
        work_qc, tail, qk, ck, w0, w1 = self._views
        v = vy[:B]
        yl = y.tolist()
        means, varis = [], []
        wl = w.tolist()
        for j, l_ in enumerate(idx.tolist()):
            S = stacks[l_]
            if lam < 1.0:
                S[B : 2 * B] *= lam
                S[2 * B :] *= math.sqrt(lam)
            kcj = kc if len(wl) == 1 else kc[:, j * B : (j + 1) * B]
            np.dot(S, kcj[0], out=w0)
            np.dot(S, kcj[1], out=w1)
            # [x_s · (S_q x_r)] for x = (k, c), S_q = (Q, C)
            nearest = record and wl[j] == 1.0  # the nearest model's innovation is recorded
            s, e = self._scalar_step(
                (work_qc @ kcj.T).tolist(), tail.tolist(), kzz, yl, nearest, means, varis
            )
            record = record and not nearest
            np.subtract(qk, ck, out=v)  # v = Q k − C k
            vy[B:] = e
            dger(1.0 / s, v, vy, a=ca_t[l_], overwrite_a=True)  # [C, α] += v [v; e]ᵀ / s
        self._keep(key, idx, wl, means, varis)

    def _scalar_step(
        self, scalars: list, tail: list, kzz: float, yl: list, nearest: bool, means: list,
        varis: list,
    ) -> tuple[float, list[float]]:  # fmt: skip
        """The scalars of one model's rank-one update from ``scalars`` (``(S [k, c])ᵀ [k, c]``
        as nested lists: [[kᵀQk, kᵀQc], [kᵀCk, kᵀCc]], [[cᵀQk, cᵀQc], [cᵀCk, cᵀCc]]), ``tail``
        [αᵀk, αᵀc] (P each), ``kzz`` and the observation ``yl`` (P): the innovation variance
        ``s`` and the innovations ``e``, recorded standardised if ``nearest``; the model's x_d
        mean (minus the prior mean) and variance at the input after the update are appended to
        ``means`` and ``varis``."""
        ((_, cqk), (kck, cck)), ((_, cqc), (_, ccc)) = scalars
        ak, ac = tail
        s = self.noise_var + max(kzz - kck, 0.0)
        e = [a - b for a, b in zip(yl, ak, strict=True)]  # y − E[y | past] of this model
        if nearest:
            self._record([[a / math.sqrt(s) for a in e]])
        f = (cqk - cck) / s  # cᵀv / s
        means.append([a + f * b for a, b in zip(ac, e, strict=True)])
        quad = ccc + f * (cqk - cck)  # cᵀCc after the update
        pv = self._fast.var
        if self.projected:  # projected_variance, as floats
            varis.append((cqc - quad) * pv / max(cqc, 1e-300 * pv))
        else:
            varis.append(pv - quad)
        return s, e

    def _keep(
        self, key: bytes, idx: np.ndarray, wl: list[float], means: list, varis: list[float]
    ) -> None:
        """Count an update of the models ``idx`` and keep the x_d posterior at its input
        ``key`` (:meth:`_mix` of the models' means and variances)."""
        if len(wl) == 1:
            self.n_updates[int(idx[0])] += 1
        else:
            self.n_updates[idx] += 1
        mbar, var = self._mix(wl, means, varis)
        self._cache = (key, mbar, var)

    def _mix(self, wl: list[float], means: list, varis: list[float]) -> tuple[list, float]:
        """The x_d posterior at one input from its used models' means (nt lists of P, minus
        the prior mean) and variances, combined with the weights ``wl`` as floats (a few
        models and outputs): the mean (P floats) and the variance (floored at 1e-12 k_xd)."""
        if len(wl) == 1:
            mb, var = list(means[0]), varis[0]
        else:
            wsum = sum(wl)
            cols = list(zip(*means, strict=True))  # per output: the models' means
            mb = [sum(map(mul, wl, col)) / wsum for col in cols]
            var = sum(map(mul, wl, varis)) / wsum
            if self.projected:  # the local models as a mixture
                spread = sum(
                    sum(map(mul, wl, [(m - b) ** 2 for m in col]))
                    for col, b in zip(cols, mb, strict=True)
                )  # fmt: skip
                var += spread / (self.n_outputs * wsum)
        return mb, max(var, 1e-12 * max(self._fast.var, 1e-300))

    def update_batch(self, Z: np.ndarray, Y: np.ndarray, chunk: int = 256) -> None:
        """Observations ``Z`` (n, D), ``Y`` (n, P) in order; equal to :meth:`update` per row.

        Per local model and chunk of its samples: the exact Kalman update for a block of
        observations that are independent given f_U (a chunk × chunk innovation matrix).
        """
        Z = np.atleast_2d(np.asarray(Z, dtype=float))
        Y = np.asarray(Y, dtype=float).reshape(Z.shape[0], self.n_outputs)
        if Z.shape[0] == 0:
            return
        self._cache = None
        if self.forgetting < 1.0:  # forgetting acts per sample: keep the exact order
            for z, y in zip(Z, Y, strict=True):
                self.update(z, y)
            return
        W = self.weights(Z)
        model = self.models[0]
        record = self.record_innovations
        if record:  # each row's innovation comes from its nearest model (weight 1)
            innov = np.full(Y.shape, np.nan)
            nearest = np.argmax(W, axis=1)
        self._prepare(np.flatnonzero(W.any(axis=0)))
        for l_ in range(self.n_models):
            rows = np.flatnonzero(W[:, l_])
            Ul = self.to_inputs(self.inducing[l_])
            for start in range(0, rows.size, chunk):
                sel = rows[start : start + chunk]
                Zi = self.to_inputs(Z[sel])
                Kxu = model.cov(Zi, Ul)  # (c, B)
                C = self.C[l_]
                qk = self._q[l_] @ Kxu.T  # (B, c)
                V = qk - C @ Kxu.T  # columns v = q − C k
                inn = Kxu @ V  # Kxu (Q − C) Kxuᵀ = Φ Σ Φᵀ
                inn = 0.5 * (inn + inn.T)
                gamma2 = np.maximum(model.diag(Zi) - np.einsum("ij,ji->i", Kxu, qk), 0.0)
                inn[np.diag_indices_from(inn)] += self.noise_var + gamma2
                M = np.stack([m.mean(Zi) for m in self.models], axis=-1)
                # the inverse of jittered_inverse(inn, 1e-12), keeping its factor
                inn = 0.5 * (inn + inn.T)
                Li, _ = cholesky_jitter(inn, max_tries=7, initial=1e-12)
                inv = cho_solve((Li, True), np.eye(inn.shape[0]), check_finite=False)
                G = V @ (0.5 * (inv + inv.T))  # (B, c) gain
                resid = Y[sel] - M - Kxu @ self.alpha[l_]
                if record:  # whitened in order = the per-row (sequential) innovations
                    zs = solve_triangular(Li, resid, lower=True, check_finite=False)
                    mine = nearest[sel] == l_
                    innov[sel[mine]] = zs[mine]
                self.alpha[l_] += G @ resid
                Cn = C + G @ V.T
                self.C[l_] = 0.5 * (Cn + Cn.T)
            self.n_updates[l_] += rows.size
        if record:
            self._innov.append(innov)
            self.n_pending_innovations += innov.shape[0]

    # ---------------------------------------------------------------- predict
    def _desired_at_update(self, prior_mean: np.ndarray) -> tuple[np.ndarray, float]:
        """x_d posterior mean (P,) and variance at the last fast update's input (kept by
        :meth:`_update_fast`), for its prior mean (P,) there."""
        _, dev, var = self._cache
        return prior_mean + dev, var

    def _combine_one(self, z: np.ndarray, cross: bool) -> tuple[np.ndarray, np.ndarray]:
        """Single-row prediction: one kernel evaluation for all used models."""
        zi = self.to_inputs(z) if self._axes is None else None
        if cross:
            if zi is None:
                prior_mean, pv = z[0, self._axes], self._fast.var
            else:
                prior_mean = np.array([float(m.prior_mean_xd(zi)[0]) for m in self.models])
                pv = float(self.models[0].prior_var_xd(zi)[0])
            if self._cache is not None and self._cache[0] == z.tobytes():
                mean, var = self._desired_at_update(prior_mean)
                return mean.reshape(1, -1), np.full((1, self.n_outputs), var)
            if self._stacked is not None:
                dev, var = _desired_one([self], self._stacked, z[0])[0]
                return (prior_mean + dev).reshape(1, -1), np.full((1, self.n_outputs), var)
            if self._fast is not None:
                idx, w, kc, _ = self._touched_rows(z)
                k = kc[1].reshape(idx.size, -1)
            else:
                idx, w = self._touched(z[0])
                k = self._rows(idx, z, need_k=False, need_c=True)[2]
        else:
            if zi is None:
                prior_mean = np.zeros(self.n_outputs)
            else:
                prior_mean = np.array([float(m.mean(zi)[0]) for m in self.models])
            if self._fast is not None:
                idx, w, kc, pv = self._touched_rows(z)
                k = kc[0].reshape(idx.size, -1)
            else:
                idx, w = self._touched(z[0])
                k, pv, _ = self._rows(idx, z, need_k=True, need_c=False)
        B = self.inducing.shape[1]
        projected = cross and self.projected
        if projected:
            self._prepare(idx)  # Q of models without data (their C is 0)
        means = np.empty((idx.size, self.n_outputs))
        varis = np.empty(idx.size)
        for j, l_ in enumerate(idx):
            kj = k[j]
            means[j] = kj @ self.alpha[l_]
            qc = self._qca[l_, : 2 * B] @ kj  # [Q k; C k]
            quad = kj @ qc[B:]
            varis[j] = projected_variance(kj @ qc[:B], quad, pv) if projected else pv - quad
        wsum = float(np.sum(w))
        mean = (w @ means) / wsum
        var = float(w @ varis) / wsum
        if projected and idx.size > 1:  # the local models as a mixture
            var += float(w @ ((means - mean) ** 2).mean(axis=1)) / wsum
        var = max(var, 1e-12 * max(pv, 1e-300))
        return (prior_mean + mean).reshape(1, -1), np.full((1, self.n_outputs), var)

    def _combine(self, z: np.ndarray, cross: bool) -> tuple[np.ndarray, np.ndarray]:
        if z.shape[0] == 1:
            return self._combine_one(z, cross)
        zi = self.to_inputs(z)
        model = self.models[0]
        if cross:
            prior_mean = np.stack([m.prior_mean_xd(zi) for m in self.models], axis=-1)
            prior_var = model.prior_var_xd(zi)
        else:
            prior_mean = np.stack([m.mean(zi) for m in self.models], axis=-1)
            prior_var = model.diag(zi)
        n = z.shape[0]
        projected = cross and self.projected
        W = self.weights(z)
        if projected:
            self._prepare(np.flatnonzero(W.any(axis=0)))  # Q of models without data
        mean = np.zeros((n, self.n_outputs))
        second = np.zeros(n)  # Σ_l w_l mean(m_l²) over the outputs (mixture variance)
        var = np.zeros(n)
        for l_ in np.flatnonzero(W.any(axis=0)):
            rows = np.flatnonzero(W[:, l_])
            Ul, zl = self.to_inputs(self.inducing[l_]), self.to_inputs(z[rows])
            k = model.cross_xd(Ul, zl).T if cross else model.cov(zl, Ul)
            quad = np.einsum("ij,ij->i", k @ self.C[l_], k)
            if projected:
                span = np.einsum("ij,ij->i", k @ self._q[l_], k)
                v_l = projected_variance(span, quad, prior_var[rows])
            else:
                v_l = prior_var[rows] - quad
            m_l = k @ self.alpha[l_]
            mean[rows] += W[rows, l_, None] * m_l
            second[rows] += W[rows, l_] * np.mean(m_l * m_l, axis=1)
            var[rows] += W[rows, l_] * v_l
        wsum = W.sum(axis=1)
        mean = mean / wsum[:, None]
        if projected:  # the local models as a mixture: + the spread of their means
            var += np.maximum(second - wsum * np.mean(mean * mean, axis=1), 0.0)
        mean = prior_mean + mean
        var = np.maximum(var / wsum, 1e-12 * np.maximum(prior_var, 1e-300))
        return mean, np.repeat(var[:, None], self.n_outputs, axis=1)

    def predict(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Latent force posterior at ``z`` (n, D): mean (n, P) in N, variance (n, P) in N²."""
        return self._combine(np.atleast_2d(np.asarray(z, dtype=float)), cross=False)

    def predict_desired(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Desired-trajectory posterior at ``z`` (n, D): mean (n, P) in m, variance (n, P) in m²."""
        if not self._has_xd:
            raise ValueError(
                "this model has no desired trajectory (cross_xd); use an impedance model"
            )
        z = np.asarray(z, dtype=float)
        return self._combine(z if z.ndim == 2 else np.atleast_2d(z), cross=True)


def _desired_one(
    gps: Sequence[LocalSparseGP], stacked: Any, z1: np.ndarray
) -> list[tuple[list[float], float]]:
    """x_d posterior of every GP in ``gps`` (closed-form rows on one grid, stacked as
    ``stacked``) at one input row ``z1`` (D,): per GP the mean minus the prior mean (P floats,
    m) and the variance (m²), equal to its ``predict_desired``. One weight evaluation and one
    kernel geometry give every GP's cross rows ``c``; per GP and used model one product
    ``S c = [Q c; C c; αᵀc]`` and two dot products give ``cᵀQc``, ``cᵀCc`` and the mean."""
    lead = gps[0]
    idx, w = lead._touched(z1)
    U, pre = lead._inducing_rows(idx)
    B = lead.inducing.shape[1]
    il = idx.tolist()
    nt = len(il)
    rows = stacked.cross_of(lead._fast, U, z1, pre).reshape(len(gps) * nt, B)
    out = np.empty((rows.shape[0], lead._qca.shape[1]))
    r = 0
    for gp in gps:
        ready = gp._ready
        if gp.projected and not all(ready[l_] for l_ in il):
            gp._prepare(idx)  # Q of models without data (their C is 0)
        stacks = gp._stacks
        for l_ in il:
            np.dot(stacks[l_], rows[r], out=out[r])
            r += 1
    quads = np.matmul(out[:, : 2 * B].reshape(-1, 2, B), rows[:, :, None]).tolist()
    tails = out[:, 2 * B :].tolist()
    wl = w.tolist()
    res = []
    for g, gp in enumerate(gps):
        pv = gp._fast.var
        sl = slice(g * nt, (g + 1) * nt)
        if gp.projected:  # projected_variance, as floats
            varis = [(span - quad) * pv / max(span, 1e-300 * pv) for (span,), (quad,) in quads[sl]]
        else:
            varis = [pv - quad for _, (quad,) in quads[sl]]
        res.append(gp._mix(wl, tails[sl], varis))
    return res


class FusedLocalGPs:
    """Several :class:`LocalSparseGP` on one grid, updated and queried one sample at a time
    together: one weight evaluation, one impedance-free kernel geometry and one product for
    every GP's rows ``[k, c]`` per sample (the GPs differ only in their impedance), then each
    GP's own rank-one update and x_d posterior at the update's input (as its ``update``).

    Built with :meth:`of`, which returns None unless every GP has closed-form rows that can be
    stacked (``row_evaluator().stack``) on the same inducing inputs, centres, weight length
    scales, threshold and number of outputs.
    """

    def __init__(self, gps: Sequence[LocalSparseGP], stacked: Any) -> None:
        self.gps = list(gps)
        self._stacked = stacked
        self._lead = self.gps[0]
        self._scratch()

    def _scratch(self) -> None:
        """Work arrays of one update (per GP as in :meth:`LocalSparseGP._update_fast`) and
        their views: [S k; S c] (G, 2, 2B+P), [v; e] (G, B+P)."""
        G, B, P = len(self.gps), self._lead.inducing.shape[1], self._lead.n_outputs
        self._work = np.zeros((G, 2, 2 * B + P))
        self._vy = np.zeros((G, B + P))
        w = self._work
        self._views = (
            w[:, :, : 2 * B].reshape(G, 2, 2, B), w[:, :, 2 * B :], w[:, 0, :B],
            w[:, 0, B : 2 * B], self._vy[:, :B], list(self._vy), list(self._vy[:, :B]),
            [tuple(r) for r in w],
        )  # fmt: skip

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        for key in ("_work", "_vy", "_views"):
            del state[key]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._scratch()

    @classmethod
    def of(cls, gps: Sequence[LocalSparseGP]) -> FusedLocalGPs | None:
        """The fused engine of ``gps`` (at least two), or None where it does not apply."""
        gps = list(gps)
        if len(gps) < 2 or any(g._fast is None for g in gps):
            return None
        a = gps[0]
        same = all(
            np.array_equal(a.inducing, g.inducing)
            and np.array_equal(a.centres, g.centres)
            and np.array_equal(a._inv_lw, g._inv_lw)
            and np.array_equal(a.weight_columns, g.weight_columns)
            and a.threshold == g.threshold
            and a.projected == g.projected
            and a.n_outputs == g.n_outputs
            and type(g._fast) is type(a._fast)
            for g in gps[1:]
        )
        stack = getattr(a._fast, "stack", None)
        if not same or stack is None:
            return None
        stacked = stack([g._fast for g in gps])
        return None if stacked is None else cls(gps, stacked)

    def update(self, z: np.ndarray, ys: Sequence[Sequence[float]]) -> None:
        """One observation ``z`` (D,) for every GP, ``ys[g]`` (P_g,) in N (arrays or lists of
        floats): equal to ``gps[g].update(z, ys[g])`` for each ``g``."""
        z = np.asarray(z, dtype=float).reshape(1, -1)
        z1 = z[0]
        lead, gps = self._lead, self.gps
        idx, w = lead._touched(z1)
        U, pre = lead._inducing_rows(idx)
        kc, kzz = self._stacked.rows_of(lead._fast, U, z1, pre)
        key = z.tobytes()
        B = lead.inducing.shape[1]
        vy = self._vy
        work_qc, tail, qk, ck, v, vy_g, v_g, work_rows = self._views
        yl = [y.tolist() if isinstance(y, np.ndarray) else [float(a) for a in y] for y in ys]
        wl = w.tolist()
        record = [gp.record_innovations for gp in gps]
        means: list[list] = [[] for _ in gps]
        varis: list[list[float]] = [[] for _ in gps]
        lam = lead.forgetting
        for gp in gps:
            gp._cache = None
        for j, l_ in enumerate(idx.tolist()):
            kcj = kc if len(wl) == 1 else kc[:, :, j * B : (j + 1) * B]  # (G, 2, B)
            for g, gp in enumerate(gps):
                if not gp._ready[l_]:
                    gp._prepare(idx)
                S = gp._stacks[l_]
                if lam < 1.0:
                    S[B : 2 * B] *= lam
                    S[2 * B :] *= math.sqrt(lam)
                wk, wc = work_rows[g]
                np.dot(S, kcj[g, 0], out=wk)
                np.dot(S, kcj[g, 1], out=wc)
            scalars = (work_qc @ kcj.transpose(0, 2, 1)[:, None]).tolist()
            tails = tail.tolist()
            np.subtract(qk, ck, out=v)  # v = Q k − C k per GP
            for g, gp in enumerate(gps):
                nearest = record[g] and wl[j] == 1.0
                s, e = gp._scalar_step(
                    scalars[g], tails[g], float(kzz[g]), yl[g], nearest, means[g], varis[g]
                )
                record[g] = record[g] and not nearest
                vy[g, B:] = e
                dger(1.0 / s, v_g[g], vy_g[g], a=gp._ca_t[l_], overwrite_a=True)
        for g, gp in enumerate(gps):
            gp._keep(key, idx, wl, means[g], varis[g])

    def predict_desired_one(
        self, z: np.ndarray, axes: Sequence[np.ndarray], mean: np.ndarray, var: np.ndarray
    ) -> None:
        """x_d posterior of every GP at one row ``z`` (1, D) into ``mean``, ``var`` (1, dim)
        (m, m²) at each GP's ``axes``: equal to ``gps[g].predict_desired(z)``; from the last
        update when ``z`` is its input (no kernel rows), else from :func:`_desired_one` (one
        geometry for all GPs)."""
        key = z.tobytes()
        row = z[0].tolist()
        gps = self.gps
        if all(gp._cache is not None and gp._cache[0] == key for gp in gps):
            post = [gp._cache[1:] for gp in gps]
        else:
            post = _desired_one(gps, self._stacked, z[0])
        for gp, ax, (dev, v) in zip(gps, axes, post, strict=True):
            for a, i, d in zip(ax.tolist(), gp._axes, dev, strict=True):  # prior mean: x
                mean[0, a] = row[i] + d
                var[0, a] = v
