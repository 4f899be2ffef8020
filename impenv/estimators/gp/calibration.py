"""Honest x_d bands: a model-error scale learned from the innovations, and a matrix-valued
stiffness mixture.

Model-error scale (:class:`LongRunVariance`). The GP's posterior variance assumes white force
noise of variance σ_τ² and an exact impedance model. A simulated or real human breaks both: the
neural noise is low-pass (coloured), the impedance varies with posture and activation, an
identified impedance leaves excitation-band force in the slow stream. What makes the force
unpredictable shows in the GP's own one-step-ahead (prequential) force innovations ``z_i = (u_i
− E[u_i | past]) / sd[u_i | past]``; an impedance error the GP's x_d(θ) absorbs (a wrong but
consistent K, D or M) does not, and only the declared spreads below cover it. Under the model
the innovations are i.i.d. N(0, 1), so the long-run variance of their
partial sums, ``lim Var(Σ_{i≤h} z_i) / h``, is 1. A posterior mean is a linear functional of the
data; when the residuals have long-run variance ``ρ`` instead of 1 (stationary, short memory)
its variance is ``ρ`` times the model's (the heteroscedasticity-and-autocorrelation-consistent,
HAC, correction of a regression with correlated errors), so the x_d posterior variance is
multiplied by ``ρ``. ``ρ`` is estimated per model axis by non-overlapping batch means at block
lengths ``h`` = 1, 2, 4, … samples up to a horizon, ``ρ_h = (n_0 + Σ_b S_b² / h) / (n_0 +
n_b)`` (``S_b`` the block sums; ``n_0`` prior blocks at 1, a conjugate-style shrinkage so that
few blocks stay near the model's value), and the largest ``ρ_h`` is used: correlation at any
lag up to the horizon widens the band, none narrows it beyond what the shortest blocks show.
An optional ``floor`` (1: ρ only widens) keeps innovations smaller than the model's from
narrowing the band: a filtered or over-stated force noise makes them small, while the x_d
errors the GP's x_d(θ) absorbs (an impedance error, a structural misfit) never show in them.

Damping and mass uncertainty (:func:`dynamic_variance`). Quasi-statically ``K̂ e + D̂ ė +
M̂ ë = u``; errors ``ΔD``, ``ΔM`` of D̂ and M̂ move the deviation by ``−K⁻¹ (ΔD ė + ΔM ë)``
to first order, on top of the stiffness term the mixture carries: the GP's x_d absorbs them
as it absorbs a stiffness error, and near the hand's resonance ``D ė`` and ``M ë`` are as
large as ``K e``. The rates are not functions of the query: the state-θ model sets θ̈ = 0 (it
carries no ``ë``) and a query row carries no force, so the band uses their stationary second
moments over the stream (:class:`RateMoments`, from the mass-term observer's rows): a marginal
band, the same for every query row (right for batch queries), not the conditional one of the
latest state. ``ΔD``, ``ΔM`` have the declared covariances (a scale ``s`` of a given matrix:
``s² vech D̂ vech D̂ᵀ``; identified: the identifier's blocks) and, with a posture model, the
mean offset ``D̂(x) − D̄`` of the local matrices from the ones in use.

Given posture model (:class:`PostureScaleBand`). A posture model declared up to a
stiffness scale gives the local stiffness ``K̂(x)`` exactly, so the x_d error of a GP run with
K̄ is ``(c K̂(x)⁻¹ K̄ − I) δ`` with no expansion in ``K̂(x) − K̄`` (the first-order band of
:mod:`~impenv.estimators.gp.posture` understates it where the arm is more compliant than K̄,
``(1 − r)⁻¹ − 1 > r``).

Matrix-valued stiffness uncertainty (:class:`StiffnessMixture`). Quasi-statically the GP's
deviation is ``x̂_d − x ≈ K̂⁻¹ u``; with the true stiffness K it is ``K⁻¹ u = T (x̂_d − x)``,
``T = K⁻¹ K̂``. With ``K = K̂^{1/2} exp(S) K̂^{1/2}`` and ``S`` a symmetric Gaussian matrix
(first order: ``S ≈ K̂^{-1/2} δK K̂^{-1/2}``, ``δK`` with the identifier's covariance of
vech K), ``T = K̂^{-1/2} exp(−S) K̂^{1/2}`` widens the band along every direction of uncertainty,
including the rotations an isotropic scale cannot represent. ``T`` is normalised to mean I over
a fixed, antithetic sample of ``S`` (the compliance is unbiased: the point estimate stays the
GP's mean), and the mixture variance of axis ``i`` is ``Σ_ab E[T_ia T_ib] (V_ab + δ_a δ_b) −
δ_i²`` for the GP's posterior covariance ``V`` and deviation ``δ``; the moment tensor
``E[T_ia T_ib]`` is computed once per impedance update, so a prediction costs O(dim³) per row.
For a pure scale uncertainty (``S = s ξ I``) this is the closed form ``e^{s²} V_ii + (e^{s²} −
1) δ_i²`` of :func:`~impenv.estimators.gp.excited.scale_mixture_variance`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from impenv.estimators.identification import PostureImpedance, unvech
from impenv.estimators.identification.parameters import (
    FeaturePairs,
    posture_features,
    posture_features_one,
    sym_basis,
)

__all__ = [
    "DynamicBand",
    "LongRunVariance",
    "PostureScaleBand",
    "RateMoments",
    "StiffnessMixture",
    "doubling_horizons",
    "dynamic_variance",
]

#: rows between refreshes of the deviation's rate moments (they change slowly)
RATE_REFRESH = 16
#: samples of S in the stiffness mixture (antithetic pairs)
MIXTURE_SAMPLES = 512
#: largest |entry| of the whitened log-stiffness S kept in the mixture (exp(±8) ~ 3e3)
MAX_LOG_STIFFNESS = 8.0


def doubling_horizons(longest: int) -> tuple[int, ...]:
    """Block lengths 1, 2, 4, … up to ``longest`` samples (``longest`` itself included)."""
    longest = max(1, int(longest))
    out = [1]
    while out[-1] * 2 < longest:
        out.append(out[-1] * 2)
    if out[-1] != longest:
        out.append(longest)
    return tuple(out)


class LongRunVariance:
    """Batch-means long-run variance of standardised innovations, per channel (module doc).

    ``dim`` channels, block lengths ``horizons`` (samples, >= 1), ``prior_blocks`` the weight
    ``n_0`` of the model's value 1, ``floor`` (>= 0) the smallest ρ returned (0: none; 1: ρ
    only widens the band). :meth:`add` buffers rows; :meth:`ratio` returns ρ (dim,).
    Non-finite rows are ignored.
    """

    def __init__(
        self,
        dim: int,
        horizons: Sequence[int],
        prior_blocks: float = 4.0,
        floor: float = 0.0,
    ) -> None:
        self.dim = int(dim)
        self.horizons = tuple(max(1, int(h)) for h in horizons)
        if not self.horizons:
            raise ValueError("horizons must contain at least one block length")
        self.prior_blocks = float(prior_blocks)
        if not (np.isfinite(self.prior_blocks) and self.prior_blocks > 0):
            raise ValueError(f"prior_blocks must be finite > 0, got {prior_blocks!r}")
        self.floor = float(floor)
        if not (np.isfinite(self.floor) and self.floor >= 0):
            raise ValueError(f"floor must be finite >= 0, got {floor!r}")
        self.reset()

    def reset(self) -> None:
        """Forget every innovation."""
        nh = len(self.horizons)
        self._buf: list[np.ndarray] = []
        self._ss = np.zeros((nh, self.dim))
        self._nb = np.zeros(nh)
        self._part = [np.empty((0, self.dim)) for _ in self.horizons]
        self.n = 0
        self._ratio = np.full(self.dim, max(1.0, self.floor))
        self._fresh = True

    def add(self, z: np.ndarray) -> None:
        """Standardised innovations ``z`` (n, dim) (or (dim,)), in stream order."""
        z = np.asarray(z, dtype=float).reshape(-1, self.dim)
        if z.shape[0]:
            self._buf.append(z)
            self._fresh = False

    def _flush(self) -> None:
        if not self._buf:
            return
        Z = np.concatenate(self._buf) if len(self._buf) > 1 else self._buf[0]
        self._buf = []
        Z = Z[np.all(np.isfinite(Z), axis=1)]
        self.n += Z.shape[0]
        for k, h in enumerate(self.horizons):
            data = np.concatenate([self._part[k], Z]) if self._part[k].shape[0] else Z
            nb = data.shape[0] // h
            if nb:
                s = data[: nb * h].reshape(nb, h, self.dim).sum(axis=1)
                self._ss[k] += np.sum(s * s, axis=0) / h
                self._nb[k] += nb
            self._part[k] = data[nb * h :]
        n0 = self.prior_blocks
        rho = np.max((n0 + self._ss) / (n0 + self._nb[:, None]), axis=0)
        self._ratio = np.maximum(rho, self.floor)

    def ratio(self) -> np.ndarray:
        """ρ per channel (``max(1, floor)`` before any innovation): the largest shrunk
        batch-means estimate, at least ``floor``."""
        if not self._fresh:
            self._flush()
            self._fresh = True
        return self._ratio.copy()


def _sym_inverse(vech: np.ndarray, dim: int) -> np.ndarray:
    """Inverses (n, dim, dim) of the symmetric matrices with upper triangles ``vech`` (n, q)
    (closed form for dim 2)."""
    if dim != 2:
        return np.linalg.inv(unvech(vech, dim))
    a, b, c = vech[:, 0], vech[:, 1], vech[:, 2]
    det = a * c - b * b
    out = np.empty((vech.shape[0], 2, 2))
    out[:, 0, 0], out[:, 1, 1] = c / det, a / det
    out[:, 0, 1] = out[:, 1, 0] = -b / det
    return out


def _unit_products(basis: np.ndarray, moment: np.ndarray) -> np.ndarray:
    """``E_q S E_r`` (..., q, q, dim, dim) for the symmetric unit matrices ``basis`` (q, dim,
    dim) and second moments ``S`` (..., dim, dim)."""
    return np.einsum("qab,...bc,rcd->...qrad", basis, moment, basis)


def dynamic_variance(
    compliance: np.ndarray,
    rate_moment: np.ndarray,
    accel_moment: np.ndarray,
    damping_cov: np.ndarray,
    mass_cov: np.ndarray,
    damping_offset: np.ndarray | None = None,
    mass_offset: np.ndarray | None = None,
) -> np.ndarray:
    """Extra x_d variance (n, dim) m² from damping and mass errors (module doc): the second
    moment per axis of ``P (ΔD ė + ΔM ë)`` with ``P`` the ``compliance`` K⁻¹ (dim, dim) or
    (n, dim, dim) m/N, ``ė``, ``ë`` of second moments ``rate_moment`` E[ė ėᵀ] (m²/s²) and
    ``accel_moment`` E[ë ëᵀ] (m²/s⁴), (dim, dim) or (n, dim, dim) (one row's rate v: ``v vᵀ``),
    and ``vech ΔD``, ``vech ΔM`` independent of them and of each other, of means
    ``damping_offset``, ``mass_offset`` ((dim, dim) or (n, dim, dim) symmetric; None: zero)
    and covariances ``damping_cov`` (N²s²/m²), ``mass_cov`` (kg²), (q, q) or (n, q, q) (upper
    triangle row by row). The D and M parts add (``E[ė ëᵀ]`` is taken as zero, as for a
    stationary deviation). A relative scale ``s`` of a given D̂ is ``s² vech D̂ vech D̂ᵀ``."""
    P = np.asarray(compliance, dtype=float)
    dim = P.shape[-1]
    basis = sym_basis(dim)
    total = 0.0
    parts = ((rate_moment, damping_cov, damping_offset), (accel_moment, mass_cov, mass_offset))
    for moment, cov, offset in parts:
        cov = np.asarray(cov, dtype=float)
        if not np.all(np.isfinite(cov)):
            raise ValueError("damping_cov and mass_cov must be finite")
        S = np.asarray(moment, dtype=float)
        # L = Σ_qr Σ_qr E_q S E_r + Δ S Δ: the second moment of ΔX v
        inner = _unit_products(basis, S)
        L = np.einsum("...qr,...qrad->...ad", 0.5 * (cov + np.swapaxes(cov, -1, -2)), inner)
        if offset is not None:
            L = L + np.asarray(offset) @ S @ np.swapaxes(np.asarray(offset), -1, -2)
        total = total + np.einsum("...ia,...ab,...ib->...i", P, L, P)
    return np.atleast_2d(total)


class PostureScaleBand:
    """The x_d band of a given posture model declared up to a stiffness scale (module doc):
    ``stiffness`` K̄ (dim, dim) N/m the GP uses, ``posture`` a
    :class:`~impenv.estimators.identification.PostureImpedance` with ``rel_std`` (its K entry
    is the log-standard deviation ``s`` of the compliance scale c: log-normal, E[c] = 1,
    E[c²] = e^{s²}, as :meth:`StiffnessMixture.scale`)."""

    def __init__(self, stiffness: np.ndarray, posture: PostureImpedance) -> None:
        if posture.rel_std is None:
            raise ValueError("posture needs a declared rel_std (PostureImpedance.fit)")
        self.stiffness = np.asarray(stiffness, dtype=float)
        self.posture = posture
        self.s2 = float(posture.rel_std[2]) ** 2
        self._theta_k = posture.block(2)[0]
        self._one = posture.row_layout()
        self._g = float(np.exp(self.s2))
        self._k_list = self.stiffness.tolist()

    def variance_one(
        self, x: Sequence[float], dev: Sequence[float], cov: Sequence[Sequence[float]]
    ) -> list[float]:
        """:meth:`variance` of one row as floats: position ``x`` (dim,) m, deviation ``dev``
        (dim,) m, covariance ``cov`` (dim × dim) m²; (dim,) m². For dim 2 the closed-form
        inverse of K̂(x), no arrays beyond the features' product."""
        h = posture_features_one(x, *self._one)
        kv = np.dot(h, self._theta_k).tolist()
        g = self._g
        if len(kv) != 3:  # dim != 2
            A = np.linalg.inv(unvech(np.array([kv]), len(x))[0]) @ self.stiffness
            ad, dv = A @ np.asarray(dev), np.asarray(dev)
            spread = np.sum((A @ np.asarray(cov)) * A, axis=1)
            return ((ad - dv) ** 2 + (g - 1.0) * ad**2 + g * spread).tolist()
        a, b, c = kv
        det = a * c - b * b
        (k00, k01), (k10, k11) = self._k_list
        # A = K̂(x)⁻¹ K̄ with K̂(x)⁻¹ = [[c, −b], [−b, a]] / det
        a00, a01 = (c * k00 - b * k10) / det, (c * k01 - b * k11) / det
        a10, a11 = (a * k10 - b * k00) / det, (a * k11 - b * k01) / det
        d0, d1 = dev
        (s00, s01), (s10, s11) = cov
        ad0, ad1 = a00 * d0 + a01 * d1, a10 * d0 + a11 * d1
        sp0 = a00 * (a00 * s00 + a01 * s10) + a01 * (a00 * s01 + a01 * s11)
        sp1 = a10 * (a10 * s00 + a11 * s10) + a11 * (a10 * s01 + a11 * s11)
        return [
            (ad0 - d0) ** 2 + (g - 1.0) * ad0 * ad0 + g * sp0,
            (ad1 - d1) ** 2 + (g - 1.0) * ad1 * ad1 + g * sp1,
        ]

    def variance(self, x: np.ndarray, dev: np.ndarray, cov: np.ndarray) -> np.ndarray:
        """Variance (n, dim) m² about the GP's mean at positions ``x`` (n, dim) m, for the GP's
        deviations ``dev = x̂_d − x`` (n, dim) m and Cartesian covariances ``cov`` (n, dim,
        dim) m². Quasi-statically the true deviation is ``c A (δ + ν)``, ``A = K̂(x)⁻¹ K̄``,
        ``ν ~ N(0, cov)``, so the second moment about ``δ`` is ``((A − I) δ)² + (e^{s²} − 1)
        (A δ)² + e^{s²} diag(A cov Aᵀ)``, exact in ``K̂(x) − K̄``; ``A = I`` gives the scale
        mixture."""
        post = self.posture
        h = posture_features(x, post.center, post.scale, post.quadratic)
        A = _sym_inverse(h @ self._theta_k, x.shape[1]) @ self.stiffness
        g = self._g
        ad = np.einsum("nij,nj->ni", A, dev)
        spread = np.einsum("nia,nab,nib->ni", A, cov, A)
        return (ad - dev) ** 2 + (g - 1.0) * ad**2 + g * spread


class DynamicBand:
    """:func:`dynamic_variance` for one impedance in use, precomputed per update of the rate
    moments (:meth:`update`), so a query costs a few small products (``factor`` multiplies it,
    e.g. E[c²] of a declared stiffness scale).

    Constant: ``compliance`` K̄⁻¹ (dim, dim) m/N, ``damping_cov``, ``mass_cov`` (q, q) of vech ΔD,
    vech ΔM. Posture: ``posture`` a
    :class:`~impenv.estimators.identification.PostureImpedance` and the ``damping``, ``mass``
    (dim, dim) in use: per query position the local compliance ``K̂(x)⁻¹``, the offsets
    ``D̂(x) − D̄``, ``M̂(x) − M̄`` and the covariances ``h(x)ᵀ Σ h(x)`` of the model, i.e.
    ``L(x) = Σ_jl h_j h_l Λ_jl`` with ``Λ`` precomputed from the model's blocks.
    """

    def __init__(
        self,
        *,
        compliance: np.ndarray | None = None,
        damping_cov: np.ndarray | None = None,
        mass_cov: np.ndarray | None = None,
        posture: PostureImpedance | None = None,
        damping: np.ndarray | None = None,
        mass: np.ndarray | None = None,
        factor: float = 1.0,
    ) -> None:
        self.factor = float(factor)
        self.posture = posture
        self.count = -1  # rows of the moments last used (:meth:`update`)
        self._out: np.ndarray | None = None
        self._out_one: list[float] = []
        if posture is None:
            self._const = (np.asarray(compliance, dtype=float), damping_cov, mass_cov)
            return
        dim = posture.center.shape[0]
        self._theta_k = posture.block(2)[0]
        self._parts = []
        for j, mean in ((1, damping), (0, mass)):  # D, M
            coef, cov = posture.block(j)
            mats = unvech(coef, dim)
            mats[0] -= mean  # offsets: Σ_j h_j X_j − X̄ (h_0 = 1)
            self._parts.append((mats, cov))
        self._basis = sym_basis(dim)
        self._lam: np.ndarray | None = None
        self._pairs: FeaturePairs | None = None  # one row's [vech K̂(x), vech L(x)]
        self._iu = np.triu_indices(dim)

    def update(self, rate_moment: np.ndarray, accel_moment: np.ndarray, count: int) -> None:
        """New second moments E[ė ėᵀ], E[ë ëᵀ] (dim, dim) over ``count`` rows."""
        self.count = count
        if self.posture is None:
            P, cd, cm = self._const
            self._out = self.factor * dynamic_variance(P, rate_moment, accel_moment, cd, cm)
            self._out_one = self._out[0].tolist()
            return
        lam = 0.0
        for (mats, cov), S in zip(self._parts, (rate_moment, accel_moment), strict=True):
            lam = lam + np.einsum("jab,bc,ldc->jlad", mats, S, mats)
            lam = lam + np.einsum("jqlr,qrad->jlad", cov, _unit_products(self._basis, S))
        self._lam = lam  # (G, G, dim, dim)
        self._pairs = FeaturePairs(self.posture, self._theta_k, lam[:, :, self._iu[0], self._iu[1]])

    def variance(self, x: np.ndarray) -> np.ndarray:
        """Variance (n, dim) m² at positions ``x`` (n, dim) m ((1, dim) for a constant
        impedance: the same for every row)."""
        if self.posture is None:
            return self._out
        post = self.posture
        h = posture_features(x, post.center, post.scale, post.quadratic)
        P = _sym_inverse(h @ self._theta_k, x.shape[1])
        L = np.einsum("nj,jlad,nl->nad", h, self._lam, h)
        return self.factor * np.einsum("nia,nab,nib->ni", P, L, P)

    def variance_one(self, x: Sequence[float]) -> list[float]:
        """:meth:`variance` of one position ``x`` (dim,) m as floats: (dim,) m². One product
        of the features with the precomputed ``[θ_K, Λ]`` (:class:`~impenv.estimators.
        identification.parameters.FeaturePairs`) gives vech K̂(x) and vech L(x); for dim 2
        the rest in floats (the closed-form inverse of K̂(x))."""
        if self.posture is None:
            return self._out_one
        kl = self._pairs.at_one(x)
        q = len(kl) // 2
        kv, lv = kl[:q], kl[q:]
        if q != 3:  # dim != 2
            dim = len(x)
            P = np.linalg.inv(unvech(np.array([kv]), dim)[0])
            L = unvech(np.array([lv]), dim)[0]
            return (self.factor * np.sum((P @ L) * P, axis=1)).tolist()
        a, b, c = kv
        l00, l01, l11 = lv
        f = self.factor / (a * c - b * b) ** 2  # P = [[c, −b], [−b, a]] / det
        return [
            f * (c * c * l00 - 2.0 * c * b * l01 + b * b * l11),
            f * (b * b * l00 - 2.0 * a * b * l01 + a * a * l11),
        ]


class RateMoments:
    """Running second moments E[ė ėᵀ], E[ë ëᵀ] of the deviation's rate (m/s) and
    acceleration (m/s²) from the mass-term observer's rows (Cartesian, module doc).

    The observer turns the slow force ``u_s = M ë + D ė + K e`` into ``ũ = D ė + K e``, so
    ``ë = M⁻¹ (u_s − ũ)`` and, from the change of ũ between consecutive rows
    (``ũ̇ = K ė + D ë``), ``ė = K⁻¹ (ũ̇ − D ë)``, both midway between the rows (the difference
    of ũ over the row spacing, the mean of the two rows' ë).
    :meth:`set_impedance` (the matrices the observer uses, the row spacing) starts afresh.
    Rows are buffered by :meth:`add` and folded in by :meth:`moments`.
    """

    def __init__(self, dim: int) -> None:
        self.dim = int(dim)
        self._mats: tuple[np.ndarray, np.ndarray, np.ndarray, float] | None = None
        self.reset()

    def set_impedance(
        self, mass_inverse: np.ndarray, damping: np.ndarray, stiffness: np.ndarray, step: float
    ) -> None:
        """M⁻¹ (1/kg), D (Ns/m), K (N/m), (dim, dim) each, and the row spacing (s); resets."""
        self._mats = (mass_inverse, damping, np.linalg.inv(stiffness), float(step))
        self.reset()

    def reset(self) -> None:
        """No rows (the observer restarts from rest)."""
        self._buf: list[tuple[np.ndarray, np.ndarray]] = []
        self._prev: tuple[np.ndarray, np.ndarray] | None = None  # the last row's ũ and ë
        self._sums = np.zeros((2, self.dim, self.dim))
        self.count = self._pending = 0
        zero = np.zeros((self.dim, self.dim))
        self._moments = (zero, zero.copy())

    def add(self, slow_force: np.ndarray, massless_force: np.ndarray) -> None:
        """Consecutive rows (n, dim) N of ``u_s`` and the observer's ``ũ``, in stream order."""
        self._buf.append((slow_force, massless_force))
        self._pending += slow_force.shape[0]

    def moments(self) -> tuple[np.ndarray, np.ndarray]:
        """(E[ė ėᵀ], E[ë ëᵀ]), (dim, dim) each, over the rows folded in so far (every
        ``RATE_REFRESH`` rows, and the first ones at once; zeros before two rows);
        :attr:`count` rows."""
        early = self.count < RATE_REFRESH
        if self._buf and self._mats is not None and (early or self._pending >= RATE_REFRESH):
            self._fold()
        return self._moments

    def _fold(self) -> None:
        """Fold the buffered rows into the sums."""
        us = np.concatenate([b[0] for b in self._buf])
        ut = np.concatenate([b[1] for b in self._buf])
        self._buf = []
        minv, damping, kinv, step = self._mats
        acc = (us - ut) @ minv.T
        if self._prev is not None:
            ut, acc = np.vstack([self._prev[0], ut]), np.vstack([self._prev[1], acc])
        self._prev = (ut[-1].copy(), acc[-1].copy())
        mid = 0.5 * (acc[1:] + acc[:-1])  # ė and ë midway between rows
        rate = (np.diff(ut, axis=0) / step - mid @ damping.T) @ kinv.T
        ok = np.all(np.isfinite(rate) & np.isfinite(mid), axis=1)
        self._sums[0] += rate[ok].T @ rate[ok]
        self._sums[1] += mid[ok].T @ mid[ok]
        self.count += int(ok.sum())
        self._pending = 0
        if self.count:
            self._moments = (self._sums[0] / self.count, self._sums[1] / self.count)


def _sym_fn(mats: np.ndarray, fn) -> np.ndarray:
    """``fn`` applied to the eigenvalues of symmetric matrices (..., d, d)."""
    w, v = np.linalg.eigh(mats)
    return (v * fn(w)[..., None, :]) @ np.swapaxes(v, -1, -2)


class StiffnessMixture:
    """Moment tensor ``E[T_ia T_ib]`` of the compliance map ``T = K⁻¹ K̂`` (module doc).

    Build with :meth:`scale` (a relative log-standard deviation ``s`` of the whole matrix) or
    :meth:`matrix` (a covariance of vech K around a symmetric positive definite K̂, N²/m²).
    :meth:`variance` applies it to Cartesian posterior covariances and deviations.
    """

    def __init__(self, moments: np.ndarray | None, dim: int) -> None:
        self.dim = int(dim)
        self.moments = moments  # (dim, dim, dim) E[T_ia T_ib], None = exact impedance
        self._flat = None if moments is None else moments.reshape(self.dim, -1).T.copy()

    @classmethod
    def scale(cls, s2: float, dim: int) -> StiffnessMixture:
        """Pure scale uncertainty: compliance log-normal, mean 1, log-variance ``s2``."""
        if not s2 > 0:
            return cls(None, dim)
        eye = np.eye(dim)
        return cls(np.exp(s2) * np.einsum("ia,ib->iab", eye, eye), dim)

    @classmethod
    def matrix(cls, stiffness: np.ndarray, cov_vech: np.ndarray, seed: int = 0) -> StiffnessMixture:
        """Stiffness K̂ (dim, dim) SPD with covariance ``cov_vech`` (q, q) of its upper triangle
        (row by row, :func:`~impenv.estimators.identification.vech_indices` order)."""
        dim = stiffness.shape[0]
        q = dim * (dim + 1) // 2
        cov = 0.5 * (cov_vech + cov_vech.T)
        if not np.any(np.abs(cov) > 0):
            return cls(None, dim)
        w, v = np.linalg.eigh(cov)
        half = v * np.sqrt(np.maximum(w, 0.0))
        xi = np.random.default_rng(seed).standard_normal((MIXTURE_SAMPLES // 2, q))
        xi = np.concatenate([xi, -xi])  # antithetic: E[δK] = 0 exactly
        dk = unvech(xi @ half.T, dim)
        kh = 0.5 * (stiffness + stiffness.T)
        r = _sym_fn(kh, lambda e: 1.0 / np.sqrt(e))  # K̂^{-1/2}
        rh = _sym_fn(kh, np.sqrt)  # K̂^{1/2}
        S = np.clip(r @ dk @ r, -MAX_LOG_STIFFNESS, MAX_LOG_STIFFNESS)
        T = r @ _sym_fn(S, lambda e: np.exp(-e)) @ rh  # K⁻¹ K̂, K = K̂^½ e^S K̂^½
        T = T @ np.linalg.inv(T.mean(axis=0))  # E[T] = I: the compliance is unbiased
        return cls(np.einsum("nia,nib->iab", T, T) / T.shape[0], dim)

    def variance(self, cov: np.ndarray, dev: np.ndarray) -> np.ndarray:
        """Mixture variance (n, dim) for posterior covariances ``cov`` (n, dim, dim) (m²) and
        deviations ``dev = x̂_d − x`` (n, dim) (m); the diagonal of ``cov`` without
        uncertainty."""
        n, d = dev.shape
        diag = cov.reshape(n, d * d)[:, :: d + 1]
        if self.moments is None:
            return diag.copy()
        second = (cov + dev[:, :, None] * dev[:, None, :]).reshape(n, d * d)
        out = second @ self._flat - dev * dev
        return np.maximum(out, diag)  # E[T] = I makes out >= diag; guards rounding only
