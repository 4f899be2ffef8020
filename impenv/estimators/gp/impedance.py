"""Impedance-based GP prior of the interaction force for one Cartesian axis (Medina et al. IV).

Model (eqs. 8-10, one axis i, sign convention of the project: u_int is the force the human
applies to the handle, positive along +x_i)::

    u_int = m e_dd + d(xi) e_d + k(xi) e + u_hat(xi) + eps,    e = x_d(theta) - x_i
    m ~ N(mu_m, sigma_m2),  d ~ GP(mu_d, k_d),  k ~ GP(mu_k, k_k),  x_d ~ GP(mu_xd, k_xd),
    u_hat ~ GP(0, k_hat),   eps ~ N(0, noise_variance)

with xi = [x, xdot] (all axes; no acceleration, see NOTES "admittance leak") and theta built by
``kernels.theta_path`` ("time", "position" or "state"). The covariance is the exact second
moment for independent coefficients and signals (Cov[aX, bY] = Cov[a,b]Cov[X,Y] +
Cov[a,b] E[X]E[Y] + E[a]E[b]Cov[X,Y]); it reproduces eqs. 13-14 and is checked against Monte Carlo
in the tests. ``sigma_m2 = 0`` and ``k_d = k_k = None`` give the deterministic-impedance case.

Prior of x_d (``xd_prior``): ``"equilibrium"`` (eq. 18: mu_xd = x_i at the sample, so
E[e] = E[e_d] = E[e_dd] = 0 and E[u_int] = 0), or a float c (constant mu_xd = c m, so
E[e] = c - x_i, E[e_d] = -xdot_i, E[e_dd] = -xddot_i).
The mean is eq. 11 with the stiffness coefficient restored (NOTES erratum):
E[u_imp] = mu_m E[e_dd] + mu_d E[e_d] + mu_k E[e].
"""

from __future__ import annotations

import numpy as np

from impenv.estimators.gp.inputs import THETA_MODES, GPInputs, ThetaPath, theta_dim, theta_path
from impenv.estimators.gp.kernels import Kernel, SquaredExponential


def default_xd_kernel(theta: str, dim: int) -> SquaredExponential:
    """Default k_xd: variance 1e-4 m^2 (|x_d - x| ~ 1 cm), standard-convention length scales
    0.02 m per position axis, 0.1 m/s per velocity axis (state), 0.2 s (time).

    Sized for the paper's 4 cm paths (NOTES: the paper's 0.2 m is far too smooth)."""
    if theta == "time":
        ls = np.array([0.2])
    elif theta == "position":
        ls = np.full(dim, 0.02)
    else:
        ls = np.concatenate([np.full(dim, 0.02), np.full(dim, 0.1)])
    return SquaredExponential(variance=1e-4, length_scale=ls)


def _check_finite_nonneg(name: str, value: float) -> float:
    v = float(value)
    if not np.isfinite(v) or v < 0:
        raise ValueError(f"{name} must be a finite value >= 0, got {value!r}")
    return v


class ImpedanceModel:
    """Prior mean and covariance of u_int on one axis, and its cross-covariance with x_d.

    Parameters (SI units)
    ---------------------
    dim: number of Cartesian axes D of the inputs (default 2).
    axis: the output axis i this model describes (0 <= axis < dim).
    theta: "position" (theta = x, default), "state" (theta = [x, xdot]) or "time" (theta = t).
    mu_m, mu_d, mu_k: expected mass (kg), damping (Ns/m) and stiffness (N/m).
    sigma_m2: variance of the mass (kg^2); 0 = deterministic mass.
    k_xd: kernel of x_d on theta (default ``default_xd_kernel``), m^2.
    k_d, k_k: kernels of d(xi), k(xi) on xi = [x, xdot] ((Ns/m)^2, (N/m)^2); None = deterministic.
    k_hat: kernel of u_hat(xi) on xi (N^2), None = absent (NOTES: it can absorb the signal).
    noise_variance: sigma_tau^2 (N^2), white noise of u_int on the diagonal.
    xd_prior: "equilibrium" (eq. 18) or a constant mu_xd (m).
    zero_higher: for theta="state", set acceleration and jerk in theta_dot, theta_ddot to 0.
    block_size: rows per block when building large covariance matrices (bounds memory).
    """

    def __init__(
        self,
        dim: int = 2,
        axis: int = 0,
        theta: str = "position",
        mu_m: float = 3.0,
        mu_d: float = 15.0,
        mu_k: float = 300.0,
        sigma_m2: float = 0.0,
        k_xd: SquaredExponential | None = None,
        k_d: Kernel | None = None,
        k_k: Kernel | None = None,
        k_hat: Kernel | None = None,
        noise_variance: float = 1e-2,
        xd_prior: str | float = "equilibrium",
        zero_higher: bool = False,
        block_size: int = 512,
    ) -> None:
        if theta not in THETA_MODES:
            raise ValueError(f"theta must be one of {THETA_MODES}, got {theta!r}")
        if not (isinstance(dim, int | np.integer) and dim >= 1):
            raise ValueError(f"dim must be a positive integer, got {dim!r}")
        if not (0 <= int(axis) < dim):
            raise ValueError(f"axis must be in [0, {dim}), got {axis!r}")
        if not (
            xd_prior == "equilibrium" or (np.isscalar(xd_prior) and np.isfinite(float(xd_prior)))
        ):
            raise ValueError(f"xd_prior must be 'equilibrium' or a finite float, got {xd_prior!r}")
        self.dim = int(dim)
        self.axis = int(axis)
        self.theta = theta
        self.mu_m = _check_finite_nonneg("mu_m", mu_m)
        self.mu_d = _check_finite_nonneg("mu_d", mu_d)
        self.mu_k = _check_finite_nonneg("mu_k", mu_k)
        self.sigma_m2 = _check_finite_nonneg("sigma_m2", sigma_m2)
        self.noise_variance = _check_finite_nonneg("noise_variance", noise_variance)
        self.k_xd = default_xd_kernel(theta, self.dim) if k_xd is None else k_xd
        if not isinstance(self.k_xd, SquaredExponential):
            raise ValueError("k_xd must be a SquaredExponential (its time derivatives are needed)")
        self.k_xd.weights(theta_dim(theta, self.dim))  # validates the length-scale size
        self.k_d = k_d
        self.k_k = k_k
        self.k_hat = k_hat
        self.xd_prior = xd_prior
        self.zero_higher = bool(zero_higher)
        if int(block_size) < 1:
            raise ValueError(f"block_size must be >= 1, got {block_size!r}")
        self.block_size = int(block_size)

    # ------------------------------------------------------------------ structure helpers
    @property
    def mass_active(self) -> bool:
        """Whether the mass term (order-2 time derivatives, theta_ddot) enters the model."""
        return self.mu_m != 0.0 or self.sigma_m2 != 0.0

    def coefficients(self) -> list[tuple[int, float]]:
        """(derivative order of e, expected coefficient): e: mu_k, e_d: mu_d, e_dd: mu_m."""
        out = [(0, self.mu_k), (1, self.mu_d)]
        if self.mass_active:
            out.append((2, self.mu_m))
        return out

    def path(self, A: GPInputs, dtheta: bool = True, ddtheta: bool | None = None) -> ThetaPath:
        """theta path of inputs A for this model (ddtheta only when the mass term is active)."""
        self._check_dim(A)
        dd = self.mass_active if ddtheta is None else ddtheta
        return theta_path(A, self.theta, self.zero_higher, need_dtheta=dtheta, need_ddtheta=dd)

    def _check_dim(self, A: GPInputs) -> None:
        if A.dim != self.dim:
            raise ValueError(f"inputs have {A.dim} axes, the model was built for dim={self.dim}")

    def error_means(self, A: GPInputs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(E[e], E[e_d], E[e_dd]) at A, each (n,), in m, m/s, m/s^2."""
        self._check_dim(A)
        n = A.n
        if self.xd_prior == "equilibrium":
            z = np.zeros(n)
            return z, z, z
        i = self.axis
        e0 = float(self.xd_prior) - A.x[:, i]
        e1 = -A.xdot[:, i]
        if self.mass_active:
            if A.xddot is None:
                raise ValueError(
                    "inputs.xddot is required for a constant xd_prior with a mass term"
                )
            e2 = -A.xddot[:, i]
        else:
            e2 = np.zeros(n)
        return e0, e1, e2

    def mean(self, A: GPInputs) -> np.ndarray:
        """E[u_int] at A (n,) in N: eq. 11 with mu_k (zero under the equilibrium prior)."""
        e0, e1, e2 = self.error_means(A)
        return self.mu_k * e0 + self.mu_d * e1 + self.mu_m * e2

    # ------------------------------------------------------------------ covariances
    def _orders(self) -> list[tuple[int, int]]:
        idx = [o for o, _ in self.coefficients()]
        return [(i, j) for i in idx for j in idx]

    def _assemble(
        self,
        D: dict[tuple[int, int], np.ndarray],
        A: GPInputs,
        B: GPInputs,
        diagonal: bool,
    ) -> np.ndarray:
        """Combine the k_xd time derivatives D into k_imp + k_hat (``diagonal``: A = B, (n,))."""
        coef = self.coefficients()
        K = 0.0
        for oi, mi in coef:
            for oj, mj in coef:
                if mi != 0.0 and mj != 0.0:
                    K = K + (mi * mj) * D[(oi, oj)]
        K = K + np.zeros_like(D[(0, 0)])
        if self.sigma_m2 or self.k_d is not None or self.k_k is not None:
            eA, eB = self.error_means(A), self.error_means(B)

            def outer(u: np.ndarray, v: np.ndarray) -> np.ndarray:
                return u * v if diagonal else np.outer(u, v)

            def kern(k: Kernel) -> np.ndarray:
                return k.diag(A.xi) if diagonal else k(A.xi, B.xi)

            if self.sigma_m2:
                K = K + self.sigma_m2 * (D[(2, 2)] + outer(eA[2], eB[2]))
            if self.k_d is not None:
                K = K + kern(self.k_d) * (D[(1, 1)] + outer(eA[1], eB[1]))
            if self.k_k is not None:
                K = K + kern(self.k_k) * (D[(0, 0)] + outer(eA[0], eB[0]))
        if self.k_hat is not None:
            K = K + (self.k_hat.diag(A.xi) if diagonal else self.k_hat(A.xi, B.xi))
        return K

    def _cov_block(self, A: GPInputs, B: GPInputs, PA: ThetaPath, PB: ThetaPath) -> np.ndarray:
        D = self.k_xd.time_derivatives(PA, PB, self._orders())
        return self._assemble(D, A, B, diagonal=False)

    def cov(self, A: GPInputs, B: GPInputs | None = None, noise: bool = False) -> np.ndarray:
        """Prior covariance Cov[u_int(A), u_int(B)] (n, m) in N^2: k_imp + k_hat.

        With ``B=None`` (B = A) and ``noise=True`` sigma_tau^2 is added on the diagonal.
        """
        same = B is None
        B = A if same else B
        PA, PB = self.path(A), self.path(B)
        bs = self.block_size
        if A.n <= bs:
            K = self._cov_block(A, B, PA, PB)
        else:
            K = np.empty((A.n, B.n))
            for s in range(0, A.n, bs):
                sl = slice(s, min(s + bs, A.n))
                K[sl] = self._cov_block(A.subset(sl), B, PA.subset(sl), PB)
        if same:
            K = 0.5 * (K + K.T)
            if noise:
                K[np.diag_indices_from(K)] += self.noise_variance
        return K

    def diag(self, A: GPInputs, noise: bool = False) -> np.ndarray:
        """Prior variance Var[u_int(A)] (n,) in N^2 (+ sigma_tau^2 with ``noise``)."""
        P = self.path(A)
        D = self.k_xd.time_derivatives(P, P, self._orders(), diagonal=True)
        d = self._assemble(D, A, A, diagonal=True)
        return d + self.noise_variance if noise else d

    def cross_xd(self, A: GPInputs, S: GPInputs) -> np.ndarray:
        """Cov[u_int(A), x_d(theta(S))] (n, m) in N m (NOTES erratum to the text below eq. 16):
        mu_k k_xd + mu_d dk_xd/dt + mu_m d^2k_xd/dt^2, derivatives w.r.t. the time of A."""
        return self._cross(A, S, 0)

    def cross_xd_dot(self, A: GPInputs, S: GPInputs) -> np.ndarray:
        """Cov[u_int(A), xdot_d(theta(S))] (n, m) in N m/s (needs theta_dot of S)."""
        return self._cross(A, S, 1)

    def _cross(self, A: GPInputs, S: GPInputs, j: int) -> np.ndarray:
        PA = self.path(A)
        PS = self.path(S, dtheta=j >= 1, ddtheta=False)
        orders = [(o, j) for o, _ in self.coefficients()]
        out = np.empty((A.n, S.n))
        bs = self.block_size
        for s in range(0, A.n, bs) if A.n else []:
            sl = slice(s, min(s + bs, A.n))
            D = self.k_xd.time_derivatives(PA.subset(sl), PS, orders)
            blk = 0.0
            for o, mu in self.coefficients():
                blk = blk + mu * D[(o, j)]
            out[sl] = blk
        return out

    def prior_mean_xd(self, S: GPInputs) -> np.ndarray:
        """Prior mean of x_d(theta(S)) (m,) in m: x_i (equilibrium) or the constant."""
        self._check_dim(S)
        if self.xd_prior == "equilibrium":
            return S.x[:, self.axis].copy()
        return np.full(S.n, float(self.xd_prior))

    def prior_var_xd(self, S: GPInputs) -> np.ndarray:
        """Prior variance k_xd(theta*, theta*) (m,) in m^2."""
        self._check_dim(S)
        return np.full(S.n, self.k_xd.variance)

    def prior_mean_xd_dot(self, S: GPInputs) -> np.ndarray:
        """Prior mean of d/dt x_d(theta(S)) (m,) in m/s: xdot_i (equilibrium) or 0."""
        self._check_dim(S)
        if self.xd_prior == "equilibrium":
            return S.xdot[:, self.axis].copy()
        return np.zeros(S.n)

    def row_evaluator(self) -> StateImpedanceRows | None:
        """Closed-form rows for the sparse GP's hot path, or None where they do not apply.

        They apply to the paper's local sparse configuration: θ = [x, ẋ] with acceleration and
        jerk zeroed, deterministic impedance (no σ_m², k_d, k_k), the equilibrium prior and an
        SE ``k_xd`` of exactly this class (a subclass may change the formula)."""
        ok = (
            self.theta == "state"
            and self.zero_higher
            and self.sigma_m2 == 0.0
            and self.k_d is None
            and self.k_k is None
            and self.xd_prior == "equilibrium"
            and type(self.k_xd) is SquaredExponential
        )
        return StateImpedanceRows(self) if ok else None

    def prior_var_xd_dot(self, S: GPInputs) -> np.ndarray:
        """Prior variance of d/dt x_d(theta(S)) (m,) in (m/s)^2: d^2k/dt dt' at theta = theta'."""
        P = self.path(S, ddtheta=False)
        return self.k_xd.time_derivatives(P, P, [(1, 1)], diagonal=True)[(1, 1)]


class StateImpedanceRows:
    """Closed-form rows of the state-θ impedance kernel for one sample against many inputs.

    For θ = [x, ẋ] with θ̇ = [ẋ, 0], θ̈ = 0 (``zero_higher``), deterministic impedance and the SE
    ``k_xd = σ² exp(−Σ w (θ − θ')²)``: with r = θ − θ', a = θ̇, b = θ̇',
    α = −2 Σ a w r, α' = 2 Σ b w r, β = −2 Σ a w a, β' = −2 Σ b w b, γ = 2 Σ a w b, every
    ``∂^{i+j} k_xd / ∂t^i ∂t'^j`` is ``k_xd · P_ij`` (P_10 = α, P_20 = α² + β, P_11 = αα' + γ,
    P_21 = α²α' + 2αγ + βα', P_22 = α²α'² + α²β' + βα'² + 4αα'γ + 2γ² + ββ', and the mirrored
    terms), and ``k_imp = Σ μ_i μ_j k_xd P_ij``, ``Cov[u, x_d'] = Σ μ_i k_xd P_i0`` (μ_0 = μ_k,
    μ_1 = μ_d, μ_2 = μ_m). ``k_hat`` (if any) is added through the model's own kernel.
    Obtained from :meth:`ImpedanceModel.row_evaluator`, which offers it only where it holds.
    """

    def __init__(self, model: ImpedanceModel) -> None:
        self.dim = int(model.dim)
        self.mu = (float(model.mu_k), float(model.mu_d), float(model.mu_m))
        self.var = float(model.k_xd.variance)
        w = model.k_xd.weights(2 * self.dim)
        self.w = w
        self.k_hat = model.k_hat
        self._wl = w.tolist()
        # the rows of Mᵀ in :meth:`coefficients` (one per quantity, coefficients of the
        # prepared features [1, Σ w u², Σ ẋ w_p x, u, ẋ w_p, β]) are linear in
        # φ = [1, x, ẋ, Σ w z², Σ ẋ w_p x]: the exponent −Σ w (u − z)² = −Σ w z² − Σ w u² +
        # 2 Σ w z u; α = −2 Σ ẋ_U w_p (x_U − x); α' = 2 Σ ẋ w_p (x_U − x); γ = 2 Σ ẋ_U w_p ẋ
        D = self.dim
        F = 4 + 3 * D
        M = np.zeros((4, F, 2 * D + 3))
        M[0, 1, 0], M[0, 0, 2 * D + 1] = -1.0, -1.0
        M[1, 2, 0] = -2.0
        M[2, 0, 2 * D + 2] = -2.0
        for i in range(2 * D):
            M[0, 3 + i, 1 + i] = 2.0 * w[i]
        for i in range(D):
            M[1, 3 + 2 * D + i, 1 + i] = 2.0
            M[2, 3 + i, 1 + D + i] = 2.0 * w[i]
            M[3, 3 + 2 * D + i, 1 + D + i] = 2.0
        self._map = M.reshape(4 * F, 2 * D + 3)

    def beta(self, U: np.ndarray) -> np.ndarray:
        """β = −2 Σ ẋ_U w ẋ_U of input rows ``U`` (depends on U only; precomputable)."""
        D = self.dim
        a = U[..., D : 2 * D]
        return -2.0 * ((a * a) @ self.w[:D])

    def prepared(self, U: np.ndarray) -> np.ndarray:
        """Per-row features of input rows ``U`` (..., ≥2D) that :meth:`geometry` combines with
        one sample (precomputable): ``[1, Σ w u², Σ ẋ w_p x, u (2D), ẋ w_p (D), β]`` with
        ``u = [x, ẋ]`` (the exponent, α, α' and γ are linear in them)."""
        D = self.dim
        w, wp = self.w, self.w[:D]
        u = U[..., : 2 * D]
        awp = u[..., D:] * wp
        one = np.ones((*u.shape[:-1], 1))
        return np.concatenate(
            [
                one,
                ((u * u) @ w)[..., None],
                (awp * u[..., :D]).sum(-1)[..., None],
                u,
                awp,
                self.beta(U)[..., None],
            ],
            axis=-1,
        )

    def rows(
        self, U: np.ndarray, z1: np.ndarray, pre: np.ndarray | None = None
    ) -> tuple[np.ndarray, float, np.ndarray]:
        """``(cov(U, z), cov(z, z), cross_xd(U, z))`` for rows ``U`` (n, ≥2D) and one ``z1``.

        ``pre``: :meth:`prepared` of ``U`` if precomputed."""
        return self.combine(self.geometry(U, z1, pre), U, z1)

    def geometry(
        self, U: np.ndarray, z1: np.ndarray, pre: np.ndarray | None = None
    ) -> tuple[np.ndarray, ...]:
        """The impedance-free part of :meth:`rows` (``exp(−Σ w r²)``, α, α', β, β', γ and γ at
        coincident points): the same for every evaluator with the same weights ``w``. With
        r = u − z expanded, the exponent, α, α' and γ are one product of the :meth:`prepared`
        features with coefficients of ``z1``."""
        if pre is None:
            pre = self.prepared(U)
        mt, bw = self.coefficients(z1)
        g = np.dot(mt, pre.T)  # (4, n), one row per quantity
        e = np.exp(np.minimum(g[0], 0.0))
        return e, g[1], g[2], pre[:, -1], -bw, g[3], bw

    def coefficients(self, z1: np.ndarray) -> tuple[np.ndarray, float]:
        """(4, F) coefficients of the :meth:`prepared` features that give the exponent, α,
        α' and γ of one sample ``z1`` (rows), and γ at coincident points."""
        phi, bw = self._phi(z1)
        return (self._map @ phi).reshape(4, -1), bw

    def cross_coefficients(self, z1: np.ndarray) -> np.ndarray:
        """The exponent and α rows (2, F) of :meth:`coefficients` of one sample ``z1``: all
        that the x_d cross row ``c = σ² e (μ_k + μ_d α)`` of a massless model needs."""
        phi, _ = self._phi(z1)
        return (self._map[: self._map.shape[0] // 2] @ phi).reshape(2, -1)

    def _phi(self, z1: np.ndarray) -> tuple[np.ndarray, float]:
        """``φ = [1, x, ẋ, Σ w z², Σ ẋ w_p x]`` of one sample (:meth:`coefficients` are linear
        in it, ``_map``) and γ at coincident points ``2 Σ ẋ w_p ẋ`` (floats: a few entries)."""
        D = self.dim
        phi = [1.0, *z1[: 2 * D].tolist(), 0.0, 0.0]
        q0 = q1 = q2 = 0.0
        for i, wi in enumerate(self._wl):
            q0 += wi * phi[1 + i] ** 2
        for i in range(D):
            bwp = phi[1 + D + i] * self._wl[i]  # ẋ w_p
            q1 += bwp * phi[1 + i]
            q2 += bwp * phi[1 + D + i]
        phi[-2:] = q0, q1
        return np.array(phi), 2.0 * q2  # α = α' = 0 at coincident points

    def combine(
        self, geom: tuple[np.ndarray, ...], U: np.ndarray, z1: np.ndarray
    ) -> tuple[np.ndarray, float, np.ndarray]:
        """:meth:`rows` from a :meth:`geometry` of the same ``U``, ``z1`` and weights."""
        e, al, alp, be, bep, ga, bw = geom
        f = self.var * e
        mk, md, mm = self.mu
        # Σ_ij μ_i μ_j P_ij factorises as A·B' + γ·(md² + 2 md mm (α + α') + mm² (4αα' + 2γ))
        # with A = Σ_i μ_i P_i0 (the x_d cross term) and B' = Σ_j μ_j P_0j.
        if mm == 0.0:
            cross = mk + md * al
            k = cross * (mk + md * alp) + (md * md) * ga
        else:
            cross = mk + md * al + mm * (al * al + be)
            other = mk + md * alp + mm * (alp * alp + bep)
            k = cross * other + ga * (
                md * md + mm * (2.0 * md * (al + alp) + mm * (4.0 * al * alp + 2.0 * ga))
            )
        kzz = self.var * (
            mk * mk + md * md * bw + mm * mk * (-2.0 * bw) + mm * mm * (bw * bw + 2.0 * bw * bw)
        )
        k = f * k
        if self.k_hat is not None:
            D = self.dim
            xi_u = U[:, : 2 * D]
            xi_z = z1[None, : 2 * D]
            k = k + self.k_hat(xi_u, xi_z)[:, 0]
            kzz += float(self.k_hat.diag(xi_z)[0])
        return k, kzz, f * cross

    @staticmethod
    def stack(evaluators: list[StateImpedanceRows]) -> StackedImpedanceRows | None:
        """The rows of several evaluators with the same weights from one product (None when
        their weights differ)."""
        w = evaluators[0].w
        if any(not np.array_equal(ev.w, w) for ev in evaluators[1:]):
            return None
        return StackedImpedanceRows(evaluators)


class StackedImpedanceRows:
    """:meth:`StateImpedanceRows.combine` of ``G`` evaluators with the same weights at once.

    ``k / (σ² e)`` and ``c / (σ² e)`` are linear in the monomials μ_k², μ_k μ_d, μ_k μ_m, μ_d²,
    μ_d μ_m, μ_m² (``k``) and μ_k, μ_d, μ_m (``c``): with the impedance-free basis columns
    ``Φ = [1, α + α', A₂ + B₂, αα' + γ, αB₂ + α'A₂ + 2γ(α + α'), A₂B₂ + γ(4αα' + 2γ), α, A₂]``
    (``A₂ = α² + β``, ``B₂ = α'² + β'``) every evaluator's ``[k, c]`` is ``e Φ W_g`` with a
    fixed (8, 2) coefficient block ``W_g``, so all ``G`` come from one (n, 8) × (8, 2G) product.
    """

    def __init__(self, evaluators: list[StateImpedanceRows]) -> None:
        self.evaluators = list(evaluators)
        G = len(self.evaluators)
        W = np.zeros((8, G, 2))
        for g, ev in enumerate(self.evaluators):
            mk, md, mm = ev.mu
            W[:6, g, 0] = [mk * mk, mk * md, mk * mm, md * md, md * mm, mm * mm]
            W[[0, 6, 7], g, 1] = [mk, md, mm]
            W[:, g] *= ev.var
        self._wk = W[:6, :, 0].T.tolist()  # per evaluator: the k_zz coefficients
        self._khat = [g for g, ev in enumerate(self.evaluators) if ev.k_hat is not None]
        #: no mass term in any evaluator (μ_m = 0): only Φ's columns 1, α + α', αα' + γ, α
        #: carry weight
        self.massless = all(ev.mu[2] == 0.0 for ev in self.evaluators)
        cols = [0, 1, 3, 6] if self.massless else list(range(8))
        self._wt = W[cols].reshape(len(cols), 2 * G).T.copy()  # (2G, ncols)
        # massless, no k_hat (:meth:`rows_of`): [k; c] from the basis [1, α, α', αα' + γ] · e
        Wm = np.zeros((G, 2, 4))
        for g, ev in enumerate(self.evaluators):
            mk, md, _ = ev.mu
            Wm[g, 0] = [mk * mk, mk * md, mk * md, md * md]
            Wm[g, 1] = [mk, md, 0.0, 0.0]
            Wm[g] *= ev.var
        self._wm = Wm.reshape(2 * G, 4)
        self._wc = Wm[:, 1, :2].copy()  # massless c: [e, eα] coefficients (G, 2)
        self._direct = self.massless and not self._khat

    def rows_of(
        self, evaluator: StateImpedanceRows, U: np.ndarray, z1: np.ndarray, pre: np.ndarray
    ) -> tuple[np.ndarray, list[float]]:
        """:meth:`rows_by_evaluator` of rows ``U`` with their :meth:`~StateImpedanceRows.
        prepared` features ``pre`` (any evaluator with the same weights gives the geometry);
        without mass terms and ``k_hat`` in place on the (4, n) geometry: ``e``, ``eα``,
        ``eα'``, ``e(αα' + γ)`` and one product."""
        if not self._direct:
            return self.rows_by_evaluator(evaluator.geometry(U, z1, pre), U, z1)
        mt, bw = evaluator.coefficients(z1)
        g = np.dot(mt, pre.T)  # exponent, α, α', γ
        e = g[0]
        np.minimum(e, 0.0, out=e)
        np.exp(e, out=e)
        g[3] += g[1] * g[2]
        g[1:] *= e
        kc = (self._wm @ g).reshape(-1, 2, g.shape[1])
        return kc, [a + bw * (d - 2.0 * c) + 3.0 * bw * bw * f for a, _, c, d, _, f in self._wk]

    def cross_of(
        self, evaluator: StateImpedanceRows, U: np.ndarray, z1: np.ndarray, pre: np.ndarray
    ) -> np.ndarray:
        """The x_d cross rows ``c`` (G, n) of every evaluator (the ``c`` of :meth:`rows_of`);
        massless: from the exponent and α of one (2, F) × (F, n) product."""
        if not self.massless:
            return self.rows_by_evaluator(evaluator.geometry(U, z1, pre), U, z1)[0][:, 1]
        g = np.dot(evaluator.cross_coefficients(z1), pre.T)  # exponent, α
        e = g[0]
        np.minimum(e, 0.0, out=e)
        np.exp(e, out=e)
        g[1] *= e
        return self._wc @ g

    def rows(
        self, geom: tuple[np.ndarray, ...], U: np.ndarray, z1: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """``[k, c]`` (n, G, 2) and ``k_zz`` (G,) of every evaluator for a geometry of ``U``,
        ``z1`` (:meth:`StateImpedanceRows.geometry`)."""
        kc, kzz = self.rows_by_evaluator(geom, U, z1)
        return kc.transpose(2, 0, 1), np.array(kzz)

    def rows_by_evaluator(
        self, geom: tuple[np.ndarray, ...], U: np.ndarray, z1: np.ndarray
    ) -> tuple[np.ndarray, list[float]]:
        """:meth:`rows` laid out per evaluator: ``[k; c]`` (G, 2, n) and ``k_zz`` (G floats)."""
        e, al, alp, be, bep, ga, bw = geom
        n = e.shape[0]
        if self.massless:
            phi = np.empty((4, n))
            phi[0] = 1.0
            np.add(al, alp, out=phi[1])
            np.multiply(al, alp, out=phi[2])
            phi[2] += ga
            phi[3] = al
            phi *= e
        else:
            a2 = al * al + be
            b2 = alp * alp + bep
            phi = np.empty((8, n))
            phi[0] = 1.0
            np.add(al, alp, out=phi[1])
            np.add(a2, b2, out=phi[2])
            aa = al * alp
            np.add(aa, ga, out=phi[3])
            phi[4] = al * b2 + alp * a2 + 2.0 * ga * phi[1]
            phi[5] = a2 * b2 + ga * (4.0 * aa + 2.0 * ga)
            phi[6] = al
            phi[7] = a2
            phi *= e
        kc = (self._wt @ phi).reshape(-1, 2, n)
        kzz = [a + bw * (d - 2.0 * c) + 3.0 * bw * bw * f for a, _, c, d, _, f in self._wk]
        if self._khat:
            D = self.evaluators[0].dim
            xi_u = U[:, : 2 * D]
            xi_z = z1[None, : 2 * D]
            for g in self._khat:
                kh = self.evaluators[g].k_hat
                kc[g, 0] += kh(xi_u, xi_z)[:, 0]
                kzz[g] += float(kh.diag(xi_z)[0])
        return kc, kzz
