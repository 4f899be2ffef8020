"""Hyperparameter learning by the log marginal likelihood (LML) with analytic gradients.

``log_marginal_likelihood`` evaluates log N(y | m, K) and its gradient from dK/dp and dm/dp
(R&W 2006, eq. 5.9, plus the mean term alpha^T dm/dp). ``minimize_restarts`` runs scipy's L-BFGS-B
from the initial point and from ``n_restarts`` points drawn uniformly in the log-space box
(seeded ``numpy.random.Generator``).

``fit_impedance_hyperparameters`` learns, in log space, mu_m, mu_d, mu_k, the k_xd variance and
length scales and the noise variance of an ``ImpedanceModel``. The impedance covariance is
polynomial in the mu's and linear in the SE time-derivative terms, so all derivatives are closed
form (the length-scale ones by exact forward-mode differentiation of the SE derivative terms,
``SquaredExponential.time_derivatives(..., length_scale_gradient=True)``).

Identifiability: under the equilibrium prior with deterministic impedance, K depends on the mu's
and the k_xd variance only through mu_r * sqrt(variance): scaling every mu by c and the variance
by 1/c^2 leaves the likelihood unchanged. Fix one of them (default: ``xd_variance``). The
posterior x_d - x scales as 1/c under that symmetry (quasi-statically x_d - x ~ u / mu_k), so the
absolute stiffness, which sets the intention estimate, is not learned from forces at all: it comes
from the fixed variance or from a hyperprior. Physically the same holds: for any (m, d, k) some
x_d(t) reproduces the measured u(t) exactly.

What the likelihood does see (the ratios mu_d/mu_k, mu_m/mu_k, through the temporal structure) it
sees weakly under theta = [x, xdot] with acceleration zeroed: the model's e_dot is then
grad_x e . xdot only, and an error e that varies with xdot (a damping lag) is invisible to the
damping term, while mu_k e(theta) alone can represent any force u(theta). On the benchmark's
impedance/low episode the LML at the true (m, d, k) (length scales and noise re-fitted) is within
2 nats of the ML point with mu_d at its 0.1 Ns/m bound, so ML slides along a nearly flat ridge:
mu_d collapses to the bound on three of the four human x preset cases (and overshoots to ~100
Ns/m, truth 52/65, on two_link/high) while mu_m grows to absorb the force. A weak log-normal
hyperprior
(``log_prior_std``, MAP-II) is the remedy ``IntentionEstimator`` uses by default.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import cho_solve
from scipy.optimize import minimize

from impenv.estimators._linalg import cholesky_jitter
from impenv.estimators.gp.impedance import ImpedanceModel
from impenv.estimators.gp.inputs import GPInputs

IMPEDANCE_PARAMS = ("mu_m", "mu_d", "mu_k", "xd_variance", "xd_length_scale", "noise_variance")
# Default hyperprior of ``IntentionEstimator.fit(optimize=True)`` (MAP-II): log-normal, centred
# at the user's starting values, std 0.5 in natural-log units (a factor 1.65 per std) on these.
DEFAULT_HYPERPRIOR_KEYS = ("mu_m", "mu_d", "mu_k", "xd_length_scale")
DEFAULT_HYPERPRIOR_STD = 0.5


def log_marginal_likelihood(
    K: np.ndarray,
    resid: np.ndarray,
    dK: Iterable[np.ndarray] = (),
    dmean: Iterable[np.ndarray | None] | None = None,
) -> tuple[float, np.ndarray]:
    """log N(resid | 0, K) and its gradient for parameter derivatives dK_j, dm_j (mean of y)."""
    dK = list(dK)
    n = resid.shape[0]
    L, _ = cholesky_jitter(K)
    alpha = cho_solve((L, True), resid)
    lml = -0.5 * resid @ alpha - np.log(np.diag(L)).sum() - 0.5 * n * np.log(2.0 * np.pi)
    if not dK:
        return float(lml), np.zeros(0)
    W = np.outer(alpha, alpha) - cho_solve((L, True), np.eye(n))
    grad = np.array([0.5 * np.einsum("ij,ji->", W, G) for G in dK])
    if dmean is not None:
        for j, dm in enumerate(dmean):
            if dm is not None:
                grad[j] += alpha @ dm
    return float(lml), grad


@dataclass
class OptimizationResult:
    """Best point of a restarted L-BFGS-B run (log-space ``x``; ``fun`` = negative LML)."""

    x: np.ndarray
    fun: float
    n_starts: int
    all_fun: list[float] = field(default_factory=list)


def minimize_restarts(
    neg_lml: Callable[[np.ndarray], tuple[float, np.ndarray]],
    x0: np.ndarray,
    bounds: np.ndarray,
    n_restarts: int = 3,
    random_state: int | np.random.Generator | None = None,
    maxiter: int = 200,
    restart_scale: float | None = None,
) -> OptimizationResult:
    """Minimise ``neg_lml`` (value, gradient) by L-BFGS-B from x0 and n_restarts random starts.

    Random starts are uniform in the log-space box (``restart_scale=None``) or
    ``x0 + N(0, restart_scale^2)`` per coordinate, clipped to the box."""
    if isinstance(n_restarts, bool) or not (
        isinstance(n_restarts, int | np.integer) and n_restarts >= 0
    ):
        raise ValueError(f"n_restarts must be an integer >= 0, got {n_restarts!r}")
    rng = np.random.default_rng(random_state)
    bounds = np.asarray(bounds, dtype=np.float64).reshape(-1, 2)

    def safe(x: np.ndarray) -> tuple[float, np.ndarray]:
        try:
            f, g = neg_lml(x)
        except (np.linalg.LinAlgError, ValueError, FloatingPointError):
            return 1e25, np.zeros_like(x)
        if not (np.isfinite(f) and np.all(np.isfinite(g))):
            return 1e25, np.zeros_like(x)
        return f, g

    starts = [np.clip(np.asarray(x0, dtype=np.float64), bounds[:, 0], bounds[:, 1])]
    for _ in range(int(n_restarts)):
        if restart_scale is None:
            starts.append(rng.uniform(bounds[:, 0], bounds[:, 1]))
        else:
            s = starts[0] + restart_scale * rng.normal(size=starts[0].size)
            starts.append(np.clip(s, bounds[:, 0], bounds[:, 1]))
    best_x, best_f, all_f = starts[0], np.inf, []
    for s in starts:
        res = minimize(
            safe, s, jac=True, method="L-BFGS-B", bounds=bounds, options={"maxiter": maxiter}
        )
        all_f.append(float(res.fun))
        if res.fun < best_f:
            best_x, best_f = res.x, float(res.fun)
    return OptimizationResult(np.asarray(best_x), best_f, len(starts), all_f)


# ----------------------------------------------------------------------------------------------
# Impedance model
# ----------------------------------------------------------------------------------------------


def _n_ls(model: ImpedanceModel) -> int:
    return len(model.k_xd.length_scale) if model.k_xd.anisotropic else 1


def get_impedance_params(model: ImpedanceModel) -> dict[str, np.ndarray]:
    """Current values of the learnable parameters (natural units)."""
    return {
        "mu_m": np.array([model.mu_m]),
        "mu_d": np.array([model.mu_d]),
        "mu_k": np.array([model.mu_k]),
        "xd_variance": np.array([model.k_xd.variance]),
        "xd_length_scale": np.atleast_1d(
            np.asarray(model.k_xd.length_scale, dtype=np.float64)
        ).copy(),
        "noise_variance": np.array([model.noise_variance]),
    }


def set_impedance_params(model: ImpedanceModel, params: dict[str, np.ndarray]) -> None:
    """Write parameters (natural units) into ``model`` in place."""
    for name, v in params.items():
        v = np.atleast_1d(np.asarray(v, dtype=np.float64))
        if name in ("mu_m", "mu_d", "mu_k", "noise_variance"):
            setattr(model, name, float(v[0]))
        elif name == "xd_variance":
            model.k_xd.variance = float(v[0])
        elif name == "xd_length_scale":
            model.k_xd.length_scale = v.copy() if model.k_xd.anisotropic else float(v[0])
        else:
            raise ValueError(f"unknown parameter {name!r}; allowed: {IMPEDANCE_PARAMS}")


def impedance_lml(
    model: ImpedanceModel, A: GPInputs, y: np.ndarray, free: Iterable[str] = IMPEDANCE_PARAMS
) -> tuple[float, dict[str, np.ndarray]]:
    """LML of forces y (n,) under ``model`` and its gradient w.r.t. the log of each free parameter.

    Returns ``(lml, {name: d lml / d log p})`` (length-scale entry (q,), others (1,)).
    """
    free = [f for f in free if f in IMPEDANCE_PARAMS]
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    P = model.path(A)
    coef = model.coefficients()
    orders = [(i, j) for i, _ in coef for j, _ in coef]
    D = model.k_xd.time_derivatives(P, P, orders, length_scale_gradient=True)
    val = {o: v for o, (v, _) in D.items()}
    grd = {o: g for o, (_, g) in D.items()}
    n = A.n
    eA = model.error_means(A)
    xi = A.xi

    # parts linear in the k_xd terms (value or length-scale gradient)
    def xd_part(T: dict, lead: tuple = ()) -> np.ndarray:
        out = np.zeros((*lead, n, n))
        for oi, mi in coef:
            for oj, mj in coef:
                out = out + mi * mj * T[(oi, oj)]
        if model.sigma_m2:
            out = out + model.sigma_m2 * T[(2, 2)]
        if model.k_d is not None:
            out = out + model.k_d(xi) * T[(1, 1)]
        if model.k_k is not None:
            out = out + model.k_k(xi) * T[(0, 0)]
        return out

    Kxd = xd_part(val)
    K = Kxd.copy()
    if model.sigma_m2:
        K += model.sigma_m2 * np.outer(eA[2], eA[2])
    if model.k_d is not None:
        K += model.k_d(xi) * np.outer(eA[1], eA[1])
    if model.k_k is not None:
        K += model.k_k(xi) * np.outer(eA[0], eA[0])
    if model.k_hat is not None:
        K += model.k_hat(xi)
    K = 0.5 * (K + K.T)
    K[np.diag_indices(n)] += model.noise_variance
    resid = y - model.mean(A)

    names, dKs, dms = [], [], []
    mus = dict(coef)
    emean = {0: eA[0], 1: eA[1], 2: eA[2]}
    for name, order in (("mu_k", 0), ("mu_d", 1), ("mu_m", 2)):
        if name not in free or order not in mus:
            continue
        G = np.zeros((n, n))
        for oj, mj in coef:
            G += mj * (val[(order, oj)] + val[(oj, order)])
        names.append((name, 1))
        dKs.append(mus[order] * G)
        dms.append(mus[order] * emean[order])
    if "xd_variance" in free:
        names.append(("xd_variance", 1))
        dKs.append(Kxd)
        dms.append(None)
    if "xd_length_scale" in free:
        q = _n_ls(model)
        Gls = xd_part(grd, (q,))
        for j in range(q):
            dKs.append(0.5 * (Gls[j] + Gls[j].T))
            dms.append(None)
        names.append(("xd_length_scale", q))
    if "noise_variance" in free:
        names.append(("noise_variance", 1))
        dKs.append(model.noise_variance * np.eye(n))
        dms.append(None)
    lml, g = log_marginal_likelihood(K, resid, dKs, dms)
    out, i = {}, 0
    for name, k in names:
        out[name] = g[i : i + k]
        i += k
    return lml, out


DEFAULT_LOG_BOUNDS = {
    "mu_m": (0.1, 50.0),  # kg
    "mu_d": (0.1, 500.0),  # Ns/m
    "mu_k": (1.0, 1e4),  # N/m
    "xd_variance": (1e-8, 1e-1),  # m^2
    "xd_length_scale": (1e-3, 10.0),  # theta units (standard convention)
    "noise_variance": (1e-6, 1e2),  # N^2
}


@dataclass
class ImpedanceFitResult:
    """Learned parameters (natural units), the LML (nats) at them and the restart record
    (``optimization.fun`` is the minimised objective: -LML, plus the hyperprior penalty if any)."""

    params: dict[str, np.ndarray]
    log_marginal_likelihood: float
    optimization: OptimizationResult


def fit_impedance_hyperparameters(
    model: ImpedanceModel,
    A: GPInputs,
    y: np.ndarray,
    fixed: Iterable[str] = ("xd_variance",),
    n_restarts: int = 2,
    random_state: int | np.random.Generator | None = None,
    bounds: dict[str, tuple[float, float]] | None = None,
    max_points: int = 600,
    log_prior_std: dict[str, float] | None = None,
    restart_scale: float | None = 1.0,
    log_prior_mean: dict[str, np.ndarray] | None = None,
) -> ImpedanceFitResult:
    """Maximise the LML over the free impedance parameters; updates ``model`` in place.

    Non-finite samples are dropped; at most ``max_points`` evenly spaced samples are used (the
    cost is O(n^3) and the gradient holds (q, n, n) arrays). ``mu_m`` is held fixed when the model
    has no mass term (mu_m = sigma_m2 = 0). Bounds are in natural units (defaults
    ``DEFAULT_LOG_BOUNDS``). Restarts perturb the start by N(0, restart_scale^2) in log space
    (None: uniform in the box). A bound may be an array with one entry per length scale.

    ``log_prior_std`` (optional, e.g. ``{"mu_m": 0.5, "mu_d": 0.5, "mu_k": 0.5}``) adds a
    Gaussian hyperprior on log p (natural log, std per parameter) centred at the starting value
    or at ``log_prior_mean`` (natural units, e.g. the user's priors when the start is a previous
    fit): type-II MAP instead of ML. The reported ``log_marginal_likelihood`` excludes it.
    Why it exists: the ridges described in the module docstring, and the admittance leak: under
    admittance control the data satisfy u = M_r xddot + D_r xdot exactly,
    and the impedance model can reproduce that with a near-linear e(theta) ~ (M_r / mu_m) x
    (long k_xd length scales, mu_d / mu_m -> D_r / M_r, mu_k -> its lower bound): on simulated
    admittance data pure ML prefers this "robot instead of human" explanation (see the report of
    the core helper / NOTES "admittance leak"). A hyperprior keeps the mu's physical.
    """
    fixed = set(fixed)
    unknown = fixed - set(IMPEDANCE_PARAMS)
    if unknown:
        raise ValueError(f"unknown fixed parameters {sorted(unknown)}; allowed: {IMPEDANCE_PARAMS}")
    if not model.mass_active:
        fixed.add("mu_m")
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    mask = A.finite_mask() & np.isfinite(y)
    idx = np.flatnonzero(mask)
    if idx.size > max_points:
        idx = idx[np.linspace(0, idx.size - 1, max_points).round().astype(int)]
    A, y = A.subset(idx), y[idx]
    bnd = dict(DEFAULT_LOG_BOUNDS, **(bounds or {}))
    start = get_impedance_params(model)
    fixed |= {p for p in IMPEDANCE_PARAMS if np.any(start[p] <= 0)}  # log-space needs > 0
    free = [p for p in IMPEDANCE_PARAMS if p not in fixed]
    sizes = {p: start[p].size for p in free}
    x0 = np.log(np.concatenate([start[p] for p in free]))
    lb = np.log(np.concatenate([np.broadcast_to(bnd[p][0], sizes[p]) for p in free]))
    ub = np.log(np.concatenate([np.broadcast_to(bnd[p][1], sizes[p]) for p in free]))
    if not np.all(lb < ub):
        raise ValueError(f"bounds must be (low, high) with 0 < low < high, got {bnd}")

    def unpack(x: np.ndarray) -> dict[str, np.ndarray]:
        out, i = {}, 0
        for p in free:
            out[p] = np.exp(x[i : i + sizes[p]])
            i += sizes[p]
        return out

    prior_std = np.full(x0.size, np.inf)
    for name, std in (log_prior_std or {}).items():
        if name not in IMPEDANCE_PARAMS or not std > 0:
            raise ValueError(f"log_prior_std keys must be in {IMPEDANCE_PARAMS} with std > 0")
        if name in free:
            i = sum(sizes[p] for p in free[: free.index(name)])
            prior_std[i : i + sizes[name]] = std
    centre = dict(start, **(log_prior_mean or {}))
    prior_mean = np.log(np.concatenate([np.broadcast_to(centre[p], sizes[p]) for p in free]))

    def neg(x: np.ndarray) -> tuple[float, np.ndarray]:
        set_impedance_params(model, unpack(x))
        lml, g = impedance_lml(model, A, y, free)
        z = (x - prior_mean) / prior_std
        return -lml + 0.5 * z @ z, -np.concatenate([g[p] for p in free]) + z / prior_std

    res = minimize_restarts(
        neg, x0, np.column_stack([lb, ub]), n_restarts, random_state, restart_scale=restart_scale
    )
    set_impedance_params(model, unpack(res.x))
    lml = impedance_lml(model, A, y, ())[0]
    return ImpedanceFitResult(get_impedance_params(model), lml, res)
