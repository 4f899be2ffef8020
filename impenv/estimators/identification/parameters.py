"""The parameter layout of the hand identification and its result (SI units).

``θ = [vech M, vech D, vech K]``: the upper triangles (row by row, :func:`vech_indices`) of the
symmetric hand mass (kg), damping (Ns/m) and stiffness (N/m) matrices. :class:`ParameterLayout`
maps θ to the column-major ``vec([M, D, K, I])`` of the hand equation's coefficient matrix and
packs/unpacks the matrices; :class:`HandImpedance` is what the identifier returns. A
posture-dependent model has ``groups`` such blocks, ``θ = [θ_0, θ_1, ...]`` with
``Γ = [M_0, D_0, K_0, M_1, D_1, K_1, ..., I]`` (block ``j`` multiplies the ``j``-th posture
feature), optionally followed by stiffness-only blocks (K quadratic in the position);
:class:`PostureImpedance` is that fit.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from impenv.estimators._validation import as_batch, as_real_array, check_positive

__all__ = [
    "FeaturePairs",
    "HandImpedance",
    "ParameterLayout",
    "PostureImpedance",
    "posture_features",
    "posture_features_one",
    "sym_basis",
    "unvech",
    "vech_indices",
]


def unvech(v: np.ndarray, dim: int) -> np.ndarray:
    """(n, q) upper-triangle vectors (row by row, :func:`vech_indices` order) -> (n, dim, dim)
    symmetric matrices."""
    iu = np.triu_indices(dim)
    out = np.zeros((v.shape[0], dim, dim))
    out[:, iu[0], iu[1]] = v
    out[:, iu[1], iu[0]] = v
    return out


def vech_indices(dim: int) -> list[tuple[int, int]]:
    """Matrix entries ``(i, j)``, ``i <= j``, in the order of one block of the parameter vector
    (upper triangle, row by row)."""
    return [(i, j) for i in range(dim) for j in range(i, dim)]


def posture_features(
    x: np.ndarray, center: np.ndarray, scale: float, quadratic: bool
) -> np.ndarray:
    """Posture features (n, groups) of positions ``x`` (n, dim) m (see
    :class:`PostureImpedance`)."""
    r = (x - center) / scale
    n, dim = r.shape
    i, j = _triu(dim) if quadratic else ((), ())
    out = np.empty((n, 1 + dim + len(i)))
    out[:, 0] = 1.0
    out[:, 1 : 1 + dim] = r
    if quadratic:
        out[:, 1 + dim :] = r[:, i] * r[:, j]
    return out


def posture_features_one(
    x: Sequence[float], center: Sequence[float], scale: float, pairs: Sequence[tuple[int, int]]
) -> list[float]:
    """:func:`posture_features` of one position ``x`` (dim,) m as floats (``pairs`` the
    quadratic features' ``(i, j)``, :func:`vech_indices`, or none for the affine ones; see
    :meth:`PostureImpedance.row_layout`)."""
    r = [(a - c) / scale for a, c in zip(x, center, strict=True)]
    return [1.0, *r, *(r[a] * r[b] for a, b in pairs)]


class FeaturePairs:
    """``[Σ_l h_l(x) A_l, Σ_jl h_j(x) h_l(x) B_jl]`` of a posture model's features h at one
    position, as floats: a position's mean (``first`` A (groups, a)) and quadratic form
    (``pairs`` B (groups, groups, b), e.g. the covariance blocks ``h(x)ᵀ Σ h(x)``) in one
    product. For dim 2 the products ``h_j h_l`` are taken as the monomials ``r0^a r1^b``
    (degree <= 4) they are; otherwise as ``h ⊗ h``."""

    def __init__(self, posture: PostureImpedance, first: np.ndarray, pairs: np.ndarray) -> None:
        groups = first.shape[0]
        joint = np.zeros((groups, groups, first.shape[1] + pairs.shape[2]))
        joint[0, :, : first.shape[1]] = first  # h_0 h_l = h_l
        joint[:, :, first.shape[1] :] = pairs
        self._layout = posture.row_layout()
        center, _, quad = self._layout
        if len(center) != 2:
            self._joint = joint.reshape(groups, -1)
            return
        exps = [(0, 0), (1, 0), (0, 1)] + [
            ((i == 0) + (j == 0), (i == 1) + (j == 1)) for i, j in quad
        ]
        self._exps = sorted({(a + c, b + d) for a, b in exps for c, d in exps})
        index = {e: m for m, e in enumerate(self._exps)}
        self._coef = np.zeros((len(self._exps), joint.shape[2]))
        for j, (a, b) in enumerate(exps):
            for k, (c, d) in enumerate(exps):
                self._coef[index[a + c, b + d]] += joint[j, k]

    def at_one(self, x: Sequence[float]) -> list[float]:
        """The ``a + b`` floats at position ``x`` (dim,) m."""
        center, scale, pairs = self._layout
        if len(center) != 2:
            h = np.array(posture_features_one(x, center, scale, pairs))
            return np.dot(h, np.dot(h, self._joint).reshape(h.shape[0], -1)).tolist()
        r0, r1 = (x[0] - center[0]) / scale, (x[1] - center[1]) / scale
        p0, p1 = [1.0, r0, r0 * r0], [1.0, r1, r1 * r1]
        p0 += [p0[2] * r0, p0[2] * p0[2]]
        p1 += [p1[2] * r1, p1[2] * p1[2]]
        return np.dot([p0[a] * p1[b] for a, b in self._exps], self._coef).tolist()


def sym_basis(dim: int) -> np.ndarray:
    """(q, dim, dim) symmetric unit matrices ``E_q`` of the vech entries (:func:`vech_indices`):
    ``E_q = e_a e_bᵀ + e_b e_aᵀ`` (a ≠ b), ``e_a e_aᵀ`` (a = b)."""
    idx = vech_indices(dim)
    out = np.zeros((len(idx), dim, dim))
    for q, (a, b) in enumerate(idx):
        out[q, a, b] = out[q, b, a] = 1.0
    return out


_TRIU: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _triu(dim: int) -> tuple[np.ndarray, np.ndarray]:
    """``np.triu_indices(dim)`` (the :func:`vech_indices` order), kept per ``dim``."""
    if dim not in _TRIU:
        _TRIU[dim] = np.triu_indices(dim)
    return _TRIU[dim]


@dataclass(frozen=True)
class PostureImpedance:
    """M, D, K as functions of the handle position (SI units): ``X(x) = Σ_j h_j(x) X_j`` with
    the features ``h(x) = [1, r]``, ``r = (x − center) / scale``, and with ``quadratic`` also
    ``r_i r_j`` (``i <= j``, :func:`vech_indices` order; their M and D blocks are zero: only K
    is quadratic).

    ``center`` (dim,) m, ``scale`` m; ``theta`` (groups, block): row ``j`` the block
    ``[vech M_j, vech D_j, vech K_j]`` of feature ``j`` (:func:`vech_indices`), ``groups`` the
    number of features (``1 + dim``, plus ``q`` if quadratic), ``block = 3 q``, ``q = dim (dim +
    1) / 2``; ``covariance`` (groups·block, groups·block) the joint covariance of
    ``theta.ravel()``; ``rel_std`` (3,) the declared relative scale errors of M, D, K when the
    covariance is that declaration (:meth:`fit`), else None.
    """

    center: np.ndarray  # (dim,) m
    scale: float  # m
    theta: np.ndarray  # (groups, block)
    covariance: np.ndarray  # (groups * block, groups * block)
    quadratic: bool = False
    rel_std: np.ndarray | None = None  # (3,) declared scale errors of M, D, K (``fit``)

    @classmethod
    def fit(
        cls,
        x: np.ndarray,
        mass: np.ndarray,
        damping: np.ndarray,
        stiffness: np.ndarray,
        rel_std: float | Sequence[float] = 0.2,
        quadratic: bool = True,
        scale: float = 0.1,
    ) -> PostureImpedance:
        """A given posture model: least squares of the features ``h(x)`` on vech M, D, K of
        known matrices (e.g. an arm's ``J⁻ᵀ X_q J⁻¹`` from its joint impedance and geometry)
        at positions ``x`` (n, dim) m; ``mass``, ``damping``, ``stiffness`` (n, dim, dim)
        symmetric (kg, Ns/m, N/m); the features' ``center`` is the mean position, ``scale``
        m; ``quadratic``: K on the quadratic features too (M and D affine).

        Declared uncertainty ``rel_std`` (>= 0; one value, or three for M, D, K): one relative
        scale error per matrix, ``X(x) → (1 + ε_X) X(x)`` with ``ε_X ~ N(0, s_X²)``
        independent for M, D, K, so each matrix's covariance is ``s_X² vec θ_X vec θ_Xᵀ``
        (rank one over features and entries): the posture dependence and the shape of each
        matrix are taken as known and only their overall size is uncertain, as for a model
        from the literature scaled to one person. Per-entry independent errors would instead
        claim the directions and the posture slope are uncertain independently of the size.
        """
        pos = as_real_array("x", x, "shape (n, dim)").astype(float)
        if pos.ndim != 2 or not np.all(np.isfinite(pos)):
            raise ValueError(f"x must be finite positions of shape (n, dim), got {pos.shape}")
        n, dim = pos.shape
        mats = []
        for name, value in (("mass", mass), ("damping", damping), ("stiffness", stiffness)):
            arr = as_real_array(name, value, f"shape ({n}, {dim}, {dim})").astype(float)
            if arr.shape != (n, dim, dim) or not np.all(np.isfinite(arr)):
                raise ValueError(
                    f"{name} must be finite of shape ({n}, {dim}, {dim}), got {arr.shape}"
                )
            if not np.allclose(arr, np.swapaxes(arr, 1, 2)):
                raise ValueError(f"{name} must hold symmetric matrices")
            mats.append(arr)
        rel = np.atleast_1d(as_real_array("rel_std", rel_std, "one or three values >= 0"))
        if rel.shape not in ((1,), (3,)) or not np.all(np.isfinite(rel) & (rel >= 0)):
            raise ValueError(f"rel_std must be one or three finite values >= 0, got {rel_std!r}")
        rel = np.broadcast_to(rel.astype(float), (3,))
        center = pos.mean(axis=0)
        h = posture_features(pos, center, check_positive("scale", scale), bool(quadratic))
        affine = 1 + dim  # M and D use the affine features only (the class docstring)
        if np.linalg.matrix_rank(h) < h.shape[1]:
            raise ValueError(
                f"x must span the {h.shape[1]} posture features (positions spread over the "
                "plane, not on one line or conic)"
            )
        idx = np.array(vech_indices(dim)).T
        q = idx.shape[1]
        groups = h.shape[1]
        theta = np.zeros((groups, 3 * q))
        cov = np.zeros((groups, 3 * q, groups, 3 * q))
        for j, arr in enumerate(mats):
            cols = slice(j * q, (j + 1) * q)
            feats = h if j == 2 else h[:, :affine]
            sol = np.linalg.lstsq(feats, arr[:, idx[0], idx[1]], rcond=None)[0]
            theta[: feats.shape[1], cols] = sol
            cov[:, cols, :, cols] = rel[j] ** 2 * np.einsum(
                "ja,lb->jalb", theta[:, cols], theta[:, cols]
            )
        size = groups * 3 * q
        cov = cov.reshape(size, size)
        return cls(center, float(scale), theta, cov, bool(quadratic), rel.copy())

    def row_layout(self) -> tuple[list[float], float, list[tuple[int, int]]]:
        """(center as floats, scale, quadratic pairs): the arguments after ``x`` of
        :func:`posture_features_one` for this model."""
        dim = self.center.shape[0]
        pairs = vech_indices(dim) if self.quadratic else []
        return np.asarray(self.center, dtype=float).tolist(), float(self.scale), pairs

    def features(self, x: np.ndarray) -> np.ndarray:
        """``h(x)`` (n, groups) for positions ``x`` (n, dim) m."""
        pos = as_batch("x", x, self.center.shape[0])
        return posture_features(pos, self.center, self.scale, self.quadratic)

    def vector_at(self, x: np.ndarray) -> np.ndarray:
        """``[vech M, vech D, vech K]`` (n, block) at positions ``x`` (n, dim) m."""
        return self.features(x) @ self.theta

    def at(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Symmetric ``(M, D, K)`` (kg, Ns/m, N/m), each (n, dim, dim), at positions ``x``
        (n, dim) m."""
        theta = self.vector_at(x)
        dim = self.center.shape[0]
        q = theta.shape[1] // 3
        m, d, k = (unvech(theta[:, j * q : (j + 1) * q], dim) for j in range(3))
        return m, d, k

    def covariance_at(self, x: np.ndarray) -> np.ndarray:
        """Covariance (n, block, block) of ``[vech M, vech D, vech K]`` at positions ``x``
        (n, dim) m."""
        h = self.features(x)
        groups, block = self.theta.shape
        c4 = self.covariance.reshape(groups, block, groups, block)
        return np.einsum("nj,jalb,nl->nab", h, c4, h)

    def block(self, j: int) -> tuple[np.ndarray, np.ndarray]:
        """The coefficients (groups, q) of matrix ``j`` (0 M, 1 D, 2 K: its vech per feature)
        and their covariance (groups, q, groups, q), symmetrised."""
        groups, block = self.theta.shape
        q = block // 3
        cols = slice(j * q, (j + 1) * q)
        c = self.covariance.reshape(groups, block, groups, block)[:, cols][:, :, :, cols]
        return self.theta[:, cols].copy(), 0.5 * (c + c.transpose(2, 3, 0, 1))

    def stiffness_covariance_at(self, x: np.ndarray) -> np.ndarray:
        """Covariance (n, q, q) of vech K (N²/m², :func:`vech_indices` order) at positions
        ``x`` (n, dim) m."""
        q = self.theta.shape[1] // 3
        return self.covariance_at(x)[:, 2 * q :, 2 * q :]


@dataclass(frozen=True)
class HandImpedance:
    """Identified hand impedance (SI units) with its uncertainty.

    ``covariance`` is the joint covariance of ``θ = [vech M, vech D, vech K]``, each block the
    upper triangle row by row (:func:`vech_indices`: for dim 2, (0,0), (0,1), (1,1)); ``*_se``
    are the square roots of its diagonal laid out as (dim, dim) symmetric matrices.
    ``n_samples``: samples accumulated; ``n_rejected``: samples skipped by the screening;
    ``n_blocks``: effective number of ``block_time`` batches behind the standard errors.
    ``valid`` False: not (enough) excitation, the values are the identifier's vague prior.
    ``posture``: the affine fit behind the averages (identifier ``posture=True``, valid and
    the affine fit identified), else None.
    """

    mass: np.ndarray  # (dim, dim) kg
    damping: np.ndarray  # (dim, dim) Ns/m
    stiffness: np.ndarray  # (dim, dim) N/m
    mass_se: np.ndarray
    damping_se: np.ndarray
    stiffness_se: np.ndarray
    covariance: np.ndarray  # (p, p), p = 3 dim (dim + 1) / 2
    n_samples: int
    n_rejected: int
    valid: bool
    n_blocks: float = 0.0
    posture: PostureImpedance | None = None

    @property
    def vector(self) -> np.ndarray:
        """``θ = [vech M, vech D, vech K]`` in the order of ``covariance``."""
        idx = vech_indices(self.mass.shape[0])
        mats = (self.mass, self.damping, self.stiffness)
        return np.array([m[i, j] for m in mats for i, j in idx])


class ParameterLayout:
    """θ of ``groups`` blocks of (dim, dim) symmetric M, D, K and ``stiffness_groups`` further
    blocks of K only: ``vec(Γ) = P θ + c`` (column-major vec of the dim × ``ny`` coefficient
    matrix ``Γ = [M_0, D_0, K_0, ..., K_g, ..., I]``, ``ny = (3 groups + stiffness_groups + 1)
    dim``), ``gq[q]`` the Γ of the unit vector θ = e_q, ``expand`` (features · block, size) the
    map of θ to the per-feature blocks ``[vech M_j, vech D_j, vech K_j]`` (zeros for M, D of a
    stiffness-only group), and the (un)packing of one block of θ (``block`` entries)."""

    def __init__(self, dim: int, groups: int = 1, stiffness_groups: int = 0) -> None:
        d = self.dim = dim
        self.groups = groups + stiffness_groups  # features
        kinds = [0, 1, 2] * groups + [2] * stiffness_groups  # M, D, K of each Γ block
        ny = self.ny = (len(kinds) + 1) * d
        idx = vech_indices(d)
        nq = len(idx)
        self.block = 3 * nq
        self.size = len(kinds) * nq
        P = np.zeros((ny * d, self.size))
        expand = np.zeros((self.groups * self.block, self.size))
        for m, kind in enumerate(kinds):
            feature = m // 3 if m < 3 * groups else groups + m - 3 * groups
            for q, (i, j) in enumerate(idx):
                P[(m * d + j) * d + i, m * nq + q] = 1.0
                P[(m * d + i) * d + j, m * nq + q] = 1.0
                expand[feature * self.block + kind * nq + q, m * nq + q] = 1.0
        c = np.zeros(ny * d)
        for i in range(d):
            c[(len(kinds) * d + i) * d + i] = 1.0
        self.P, self.c, self.expand = P, c, expand
        self.gq = np.stack([P[:, q].reshape(ny, d).T for q in range(self.size)])  # (p, d, ny)

    def unpack(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One block θ (``block``,) -> the symmetric (M, D, K)."""
        q = len(vech_indices(self.dim))
        m, d, k = (unvech(theta[None, j * q : (j + 1) * q], self.dim)[0] for j in range(3))
        return m, d, k

    def pack(self, mats: Sequence[np.ndarray]) -> np.ndarray:
        """(M, D, K) -> one block θ (``block``,) (their upper triangles)."""
        idx = vech_indices(self.dim)
        return np.array([mat[i, j] for mat in mats for i, j in idx])
