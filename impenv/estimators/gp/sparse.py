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
    Var[x_d*] = k_xd** − cᵀ (Q − QΣQ) c.

With inducing inputs equal to the training inputs (γ² = 0 there) all of this is the exact GP.

Local models: centres ``c_l`` on a grid over the workspace (positions), weight
``w_l(z) = exp(−½ |p(z) − c_l|² / λ_w²)`` on the position columns ``p(z)``; a sample updates every
model with normalised weight ``w_l / max_l w_l ≥ threshold`` (at least the nearest one), and
predictions are the ``w``-weighted averages of those models' means and variances.

Covariance models follow the core API (``ImpedanceModel``, ``NaiveModel``; one output each):
``cov(A, B)``, ``diag(A)``, ``mean(A)`` and, for the desired trajectory, ``cross_xd(A, S)``,
``prior_var_xd(S)``, ``prior_mean_xd(S)``, where ``A``, ``B``, ``S`` are whatever ``to_inputs(z)``
returns (by default :class:`GPInputs` built from the columns ``z = [x, ẋ(, ẍ)]``). Internally
everything is kept as rows of ``z``.

Hot path: for ``ImpedanceModel(theta="state", zero_higher=True)`` with deterministic impedance
(the paper's local sparse configuration) the kernel row, the prior variance and the x_d
cross-covariance of one sample against all used inducing inputs come from one closed-form
evaluation of the SE time derivatives (:class:`StateImpedanceRows`, checked against the model's
``cov``/``diag``/``cross_xd`` in the tests); other models use their own methods.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import scipy.linalg

from impenv.estimators.gp.kernels import GPInputs, SquaredExponential

__all__ = [
    "CovarianceModel",
    "LocalGrid",
    "LocalSparseGP",
    "StateImpedanceRows",
    "columns_to_inputs",
    "jittered_inverse",
    "make_local_grid",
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


def jittered_inverse(K: np.ndarray, jitter: float = 1e-10, max_tries: int = 8) -> np.ndarray:
    """Inverse of a symmetric PSD matrix by Cholesky, adding ``jitter · mean(diag)`` ×10 per retry.

    Never raises on ill-conditioning: after ``max_tries`` it falls back to the pseudo-inverse.
    """
    K = 0.5 * (K + K.T)
    scale = max(float(np.mean(np.diag(K))), 1e-300)
    eye = np.eye(K.shape[0])
    eps = 0.0
    for i in range(max_tries):
        try:
            c, low = scipy.linalg.cho_factor(K + eps * eye, lower=True, check_finite=False)
            inv = scipy.linalg.cho_solve((c, low), eye, check_finite=False)
            return 0.5 * (inv + inv.T)
        except np.linalg.LinAlgError:
            eps = jitter * scale * 10.0**i
    return np.linalg.pinv(K, hermitian=True)


def columns_to_inputs(dim: int) -> Callable[[np.ndarray], GPInputs]:
    """``z = [x, ẋ]`` (n, 2·dim) or ``[x, ẋ, ẍ]`` (n, 3·dim) rows → :class:`GPInputs`."""

    def to_inputs(z: np.ndarray) -> GPInputs:
        xdd = z[:, 2 * dim : 3 * dim] if z.shape[1] >= 3 * dim else None
        return GPInputs(z[:, :dim], z[:, dim : 2 * dim], xdd)

    return to_inputs


class StateImpedanceRows:
    """Closed-form rows of the state-θ impedance kernel for one sample against many inputs.

    For θ = [x, ẋ] with θ̇ = [ẋ, 0], θ̈ = 0 (``zero_higher``), deterministic impedance and the SE
    ``k_xd = σ² exp(−Σ w (θ − θ')²)``: with r = θ − θ', a = θ̇, b = θ̇',
    α = −2 Σ a w r, α' = 2 Σ b w r, β = −2 Σ a w a, β' = −2 Σ b w b, γ = 2 Σ a w b, every
    ``∂^{i+j} k_xd / ∂t^i ∂t'^j`` is ``k_xd · P_ij`` (P_10 = α, P_20 = α² + β, P_11 = αα' + γ,
    P_21 = α²α' + 2αγ + βα', P_22 = α²α'² + α²β' + βα'² + 4αα'γ + 2γ² + ββ', and the mirrored
    terms), and ``k_imp = Σ μ_i μ_j k_xd P_ij``, ``Cov[u, x_d'] = Σ μ_i k_xd P_i0`` (μ_0 = μ_k,
    μ_1 = μ_d, μ_2 = μ_m). ``k_hat`` (if any) is added through the model's own kernel.
    """

    def __init__(self, model: Any) -> None:
        self.dim = int(model.dim)
        self.mu = (float(model.mu_k), float(model.mu_d), float(model.mu_m))
        self.var = float(model.k_xd.variance)
        w = model.k_xd.weights(2 * self.dim)
        self.w = w
        self.k_hat = model.k_hat

    @classmethod
    def supports(cls, model: Any) -> bool:
        """True for ``ImpedanceModel(theta="state", zero_higher=True)``, deterministic, eq. 18."""
        return (
            isinstance(getattr(model, "theta", None), str)
            and model.theta == "state"
            and bool(getattr(model, "zero_higher", False))
            and getattr(model, "sigma_m2", 1.0) == 0.0
            and getattr(model, "k_d", 1) is None
            and getattr(model, "k_k", 1) is None
            and getattr(model, "xd_prior", None) == "equilibrium"
            and isinstance(getattr(model, "k_xd", None), SquaredExponential)
        )

    def rows(self, U: np.ndarray, z1: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
        """``(cov(U, z), cov(z, z), cross_xd(U, z))`` for rows ``U`` (n, ≥2D) and one ``z1``."""
        D = self.dim
        w = self.w
        wp = w[:D]
        r = U[:, : 2 * D] - z1[: 2 * D]
        f = self.var * np.exp(-(r * r) @ w)
        a = U[:, D : 2 * D]  # θ̇ of U = [ẋ, 0]: only the position block of w, r enters
        b = z1[D : 2 * D]
        rp = r[:, :D] * wp
        al = -2.0 * (a * rp).sum(1)
        alp = 2.0 * (rp @ b)
        be = -2.0 * ((a * a) @ wp)
        bep = -2.0 * float((b * b) @ wp)
        ga = 2.0 * (a @ (wp * b))
        mk, md, mm = self.mu
        p10, p01 = al, alp
        p20, p02 = al * al + be, alp * alp + bep
        p11 = al * alp + ga
        cross = mk + md * al + mm * p20
        k = mk * mk + mk * md * (p10 + p01) + md * md * p11
        if mm != 0.0:
            p21 = al * al * alp + 2.0 * al * ga + be * alp
            p12 = al * alp * alp + 2.0 * alp * ga + bep * al
            p22 = (
                al * al * alp * alp
                + al * al * bep
                + be * alp * alp
                + 4.0 * al * alp * ga
                + 2.0 * ga * ga
                + be * bep
            )
            k = k + mk * mm * (p20 + p02) + md * mm * (p21 + p12) + mm * mm * p22
        bw = 2.0 * float((b * b) @ wp)  # γ at coincident points; α = α' = 0 there
        kzz = self.var * (
            mk * mk + md * md * bw + mm * mk * (-2.0 * bw) + mm * mm * (bw * bw + 2.0 * bw * bw)
        )
        k = f * k
        if self.k_hat is not None:
            xi_u = U[:, : 2 * D]
            xi_z = z1[None, : 2 * D]
            k = k + self.k_hat(xi_u, xi_z)[:, 0]
            kzz += float(self.k_hat.diag(xi_z)[0])
        return k, kzz, f * cross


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
        threshold: float = 0.2,
        forgetting: float = 1.0,
        jitter: float = 1e-8,
    ) -> None:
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
        L, B, D = self.inducing.shape
        p = self.centres.shape[1]
        self.to_inputs = columns_to_inputs(p) if to_inputs is None else to_inputs
        self.weight_columns = np.arange(p) if weight_columns is None else np.asarray(weight_columns)
        lw = np.broadcast_to(np.asarray(weight_lengthscale, dtype=float), (p,))
        if np.any(lw <= 0):
            raise ValueError("weight_lengthscale must be > 0")
        self._inv_lw = 1.0 / lw
        self.noise_var = noise_var
        self.threshold = float(threshold)
        self.forgetting = float(forgetting)
        self.n_outputs = len(self.models)
        cov_model = self.models[0]
        self._fast = (
            StateImpedanceRows(cov_model) if StateImpedanceRows.supports(cov_model) else None
        )
        self._has_xd = hasattr(cov_model, "cross_xd")
        self._kuu = np.empty((L, B, B))
        self._q = np.empty((L, B, B))
        for l_ in range(L):
            Ul = self.to_inputs(self.inducing[l_])
            kuu = cov_model.cov(Ul, Ul)
            self._kuu[l_] = 0.5 * (kuu + kuu.T)
            self._q[l_] = jittered_inverse(self._kuu[l_], jitter)
        U_all = self.to_inputs(self.inducing.reshape(L * B, D))
        # prior means at the inducing inputs, (L, B, P)
        self._m_u = np.stack([m.mean(U_all).reshape(L, B) for m in self.models], axis=-1)
        self.n_updates = np.zeros(L, dtype=np.int64)
        self._cache: tuple[bytes, np.ndarray, np.ndarray] | None = None
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Back to the prior: Σ_l = K_UU, a_l = 0."""
        L, B = self.inducing.shape[:2]
        self.sigma = self._kuu.copy()
        self.a = np.zeros((L, B, self.n_outputs))
        self.n_updates[:] = 0
        self._cache = None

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
        d = (self.centres - z1[self.weight_columns]) * self._inv_lw
        logw = -0.5 * np.sum(d * d, axis=1)
        w = np.exp(logw - logw.max())
        idx = np.flatnonzero(w >= self.threshold)
        return idx, w[idx]

    def _rows(
        self, idx: np.ndarray, z: np.ndarray, need_k: bool, need_c: bool
    ) -> tuple[np.ndarray | None, float, np.ndarray | None]:
        """Kernel rows (nt, B), prior variance and x_d cross rows (nt, B) of one sample ``z`` (1, D)."""
        B, D = self.inducing.shape[1:]
        U = self.inducing[idx].reshape(-1, D)
        if self._fast is not None:
            k, kzz, c = self._fast.rows(U, z[0])
            return k.reshape(idx.size, B), kzz, c.reshape(idx.size, B)
        model = self.models[0]
        Ui, zi = self.to_inputs(U), self.to_inputs(z)
        k = model.cov(Ui, zi).reshape(idx.size, B) if need_k else None
        kzz = float(model.diag(zi)[0]) if need_k else 0.0
        c = model.cross_xd(Ui, zi).reshape(idx.size, B) if need_c and self._has_xd else None
        return k, kzz, c

    # ----------------------------------------------------------------- update
    def update(self, z: np.ndarray, y: np.ndarray) -> None:
        """One observation: ``z`` (D,), ``y`` (P,) in N. O(B²) per used local model."""
        z = np.asarray(z, dtype=float).reshape(1, -1)
        y = np.asarray(y, dtype=float).reshape(-1)
        idx, _ = self._touched(z[0])
        k, kzz, c = self._rows(idx, z, need_k=True, need_c=False)
        if c is not None:  # reused by predict_desired at the same input
            self._cache = (z.tobytes(), idx, c)
        zi = self.to_inputs(z)
        r0 = y - np.array([float(m.mean(zi)[0]) for m in self.models])
        lam = self.forgetting
        for j, l_ in enumerate(idx):
            S = self.sigma[l_]
            a = self.a[l_]
            if lam < 1.0:
                S *= lam
                S += (1.0 - lam) * self._kuu[l_]
                a *= np.sqrt(lam)
            q = self._q[l_] @ k[j]
            h = S @ q
            gamma2 = max(kzz - k[j] @ q, 0.0)
            s = self.noise_var + gamma2 + q @ h
            a += h[:, None] * ((r0 - q @ a) / s)
            S -= h[:, None] * (h / s)
        self.n_updates[idx] += 1

    def update_batch(self, Z: np.ndarray, Y: np.ndarray, chunk: int = 256) -> None:
        """Observations ``Z`` (n, D), ``Y`` (n, P) in order; equal to :meth:`update` per row.

        Per local model and chunk of its samples: the exact Kalman update for a block of
        observations that are independent given f_U (Woodbury on a chunk × chunk innovation).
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
        for l_ in range(self.n_models):
            rows = np.flatnonzero(W[:, l_])
            Ul = self.to_inputs(self.inducing[l_])
            for start in range(0, rows.size, chunk):
                sel = rows[start : start + chunk]
                Zi = self.to_inputs(Z[sel])
                Kxu = model.cov(Zi, Ul)  # (c, B)
                Phi = Kxu @ self._q[l_]  # rows are qᵀ
                gamma2 = np.maximum(model.diag(Zi) - np.einsum("ij,ij->i", Kxu, Phi), 0.0)
                M = np.stack([m.mean(Zi) for m in self.models], axis=-1)
                S = self.sigma[l_]
                PS = Phi @ S  # (c, B)
                inn = PS @ Phi.T
                inn[np.diag_indices_from(inn)] += self.noise_var + gamma2
                G = PS.T @ jittered_inverse(inn, 1e-12)  # (B, c) Kalman gain
                self.a[l_] += G @ (Y[sel] - M - Phi @ self.a[l_])
                S = S - G @ PS
                self.sigma[l_] = 0.5 * (S + S.T)
            self.n_updates[l_] += rows.size

    # ---------------------------------------------------------------- predict
    def _combine_one(self, z: np.ndarray, cross: bool) -> tuple[np.ndarray, np.ndarray]:
        """Single-row prediction: one kernel evaluation for all used models."""
        zi = self.to_inputs(z)
        if cross:
            prior_mean = np.array([float(m.prior_mean_xd(zi)[0]) for m in self.models])
            pv = float(self.models[0].prior_var_xd(zi)[0])
            hit = self._cache is not None and self._cache[0] == z.tobytes()
            if hit:
                _, idx, k = self._cache
                w = self._touched(z[0])[1]
            else:
                idx, w = self._touched(z[0])
                k = self._rows(idx, z, need_k=False, need_c=True)[2]
        else:
            prior_mean = np.array([float(m.mean(zi)[0]) for m in self.models])
            idx, w = self._touched(z[0])
            k, pv, _ = self._rows(idx, z, need_k=True, need_c=False)
        mean = np.zeros(self.n_outputs)
        var = 0.0
        for j, l_ in enumerate(idx):
            q = self._q[l_] @ k[j]
            mean += w[j] * (q @ self.a[l_])
            var += w[j] * (pv - k[j] @ q + q @ (self.sigma[l_] @ q))
        wsum = float(np.sum(w))
        var = max(var / wsum, 1e-12 * max(pv, 1e-300))
        return (prior_mean + mean / wsum).reshape(1, -1), np.full((1, self.n_outputs), var)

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
        W = self.weights(z)
        mean = np.zeros((n, self.n_outputs))
        var = np.zeros(n)
        for l_ in np.flatnonzero(W.any(axis=0)):
            rows = np.flatnonzero(W[:, l_])
            Ul, zl = self.to_inputs(self.inducing[l_]), self.to_inputs(z[rows])
            k = model.cross_xd(Ul, zl).T if cross else model.cov(zl, Ul)
            q = k @ self._q[l_]
            v_l = (
                prior_var[rows]
                - np.einsum("ij,ij->i", k, q)
                + np.einsum("ij,ij->i", q @ self.sigma[l_], q)
            )
            mean[rows] += W[rows, l_, None] * (q @ self.a[l_])
            var[rows] += W[rows, l_] * v_l
        wsum = W.sum(axis=1)
        mean = prior_mean + mean / wsum[:, None]
        var = np.maximum(var / wsum, 1e-12 * np.maximum(prior_var, 1e-300))
        return mean, np.repeat(var[:, None], self.n_outputs, axis=1)

    def predict(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Latent force posterior at ``z`` (n, D): mean (n, P) in N, variance (n, P) in N²."""
        return self._combine(np.atleast_2d(np.asarray(z, dtype=float)), cross=False)

    def predict_desired(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Desired-trajectory posterior at ``z`` (n, D): mean (n, P) in m, variance (n, P) in m²."""
        if not self._has_xd:
            raise ValueError("this model has no desired trajectory (cross_xd); use an impedance model")
        return self._combine(np.atleast_2d(np.asarray(z, dtype=float)), cross=True)
