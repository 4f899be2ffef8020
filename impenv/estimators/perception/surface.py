"""Surface properties from the stiffness matrix (paper 2, section III, eqs. 13-23).

On a flat surface with normal n and friction direction t (unit, n ⊥ t) the stiffness matrix
through the virtual finger is K = [n t] λ nᵀ with λ = [κ, γ], γ = κμ (eq. 14): n·δf = κ n·δp
and t·δf = γ n·δp, f being the force applied BY the probe ON the surface (so n·f < 0 when
pressing, κ > 0). With vec stacking columns, vec K = L λ, L = n ⊗ [n, t], and Π = P ⊗ S:

    V_L = (Lᵀ Π⁻¹ L)⁻¹ = ((nᵀP⁻¹n) [n t]ᵀ S⁻¹ [n t])⁻¹,   h = Lᵀ Π⁻¹ k̂ = [n t]ᵀ S⁻¹ K̂ P⁻¹ n,
    λ̂_L = V_L h (16),   D̂_L = k̂ᵀΠ⁻¹k̂ − hᵀV_L h (17) = (k̂ − L λ̂_L)ᵀ Π⁻¹ (k̂ − L λ̂_L)
    (the second, cancellation-free form is the one evaluated),
    κ bound (20): (κ − κ̂_L)² ≤ (1 + D̂_L) V_L[0, 0];  μ bound: (1 + D̂_L) V_L[1, 1] / κ̂²,
    Φ_n = max(0, κ̂_L)² / ((1 + D̂_L) V_L[0, 0]) (21),  Φ_t = tᵀP⁻¹t / ((1 + D̂_L) tr S) (23),
    Φ = Φ_n Φ_t.

Φ is unchanged by n → −n or t → −t, so the search runs over lines; the signs are fixed
afterwards (:meth:`SearchResult.oriented`). The search (section III.D, :func:`search_surface`):
the paper's τ̂ minimises τᵀK̂ᵀS⁻¹K̂τ / τᵀPτ; for a rank-1 K̂ in 3-D that minimum is a 2-D null
space, so τ̂ alone does not fix the frame. Here the start is the rank-1 fit of K̂ in the metric
of Π (the frame minimising D̂_L, closed form by an SVD) with t searched on the circle of its
null space, then {n, t} rotated within their plane (one angle), then a damped-Newton polish of
log Φ over rotations of the frame (1 parameter in 2-D, 3 in 3-D) that stops at a verified
maximum (negative definite Hessian, negligible Newton decrement). The 1-D searches are
vectorised grids over [0, π) (``grid`` points).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

_NEG = -1e300  # log Φ where Φ = 0 (κ̂_L <= 0)


def _rowdot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Row-wise dot products of two (N, d) arrays."""
    return np.einsum("ij,ij->i", x, y)


@dataclass(frozen=True)
class SurfaceEstimate:
    """Surface properties at one instant (SI units).

    Attributes:
        normal: unit normal (d,), oriented out of the surface toward the probe (n·f̄ < 0).
        tangent: unit friction direction (d,) ⊥ normal: the direction of the friction force
            on the probe, i.e. against the mean sliding velocity (so μ̂ > 0 for a correct
            force sign); γ >= 0 decides when the probe does not slide.
        stiffness: κ̂ (N/m) through the virtual finger; stiffness_bound: half-width of eq. (20).
        friction: μ̂ = γ̂/κ̂; friction_bound: half-width sqrt((1 + D̂_L) V_L[1,1]) / |κ̂|.
        in_contact: gate k̂ᵀΠ⁻¹k̂ > 1 and a significant compressive normal force.
        valid: True when the numbers are informative (see ImpedancePerception.surface).
        criterion: Φ(n̂, t̂); distance: D̂_L(n̂, t̂); gate: k̂ᵀΠ⁻¹k̂.
    """

    normal: np.ndarray
    tangent: np.ndarray
    stiffness: float
    stiffness_bound: float
    friction: float
    friction_bound: float
    in_contact: bool
    valid: bool
    criterion: float = 0.0
    distance: float = 0.0
    gate: float = 0.0

    @classmethod
    def invalid(cls, dim: int) -> SurfaceEstimate:
        """An uninformative estimate: zeros everywhere, ``valid=False``."""
        return cls(np.zeros(dim), np.zeros(dim), 0.0, 0.0, 0.0, 0.0, False, False)


@dataclass(frozen=True)
class SearchResult:
    """Maximiser of Φ and the quantities of eqs. (15)-(23) there."""

    normal: np.ndarray
    tangent: np.ndarray
    kappa: float
    gamma: float
    v_l: np.ndarray  # V_L (2 × 2)
    distance: float  # D̂_L
    criterion: float  # Φ
    gate: float  # k̂ᵀ Π⁻¹ k̂
    correlation: float = 1.0  # c: bounds and gate use Π_c = c Π (see calibrated())
    converged: bool = True  # step 3 stopped at a verified maximum (not at its iteration cap)
    iterations: int = 0  # step-3 iterations used

    def calibrated(self, correlation: float) -> SearchResult:
        """The same maximiser with its uncertainty evaluated for Π_c = c Π (c >= 1).

        With correlated residuals (low-pass filtered data) Π = P ⊗ S understates the spread of
        K̂ by their integrated autocorrelation time c. Scaling S by c maps D̂_L → D̂_L / c and
        V_L → c V_L, so the bound of eq. (20) becomes (κ − κ̂_L)² <= (c + D̂_L) V_L[0, 0] (and
        likewise for μ) and the gate k̂ᵀΠ_c⁻¹k̂ = gate / c. The search itself keeps the paper's
        Φ (eqs. 21-23) on the unscaled Π."""
        return dataclasses.replace(self, correlation=float(correlation))

    @property
    def calibrated_gate(self) -> float:
        """k̂ᵀ Π_c⁻¹ k̂."""
        return self.gate / self.correlation

    @property
    def stiffness_bound(self) -> float:
        return float(np.sqrt((self.correlation + self.distance) * self.v_l[0, 0]))

    @property
    def friction(self) -> float:
        return self.gamma / self.kappa if self.kappa != 0.0 else 0.0

    @property
    def friction_bound(self) -> float:
        if self.kappa == 0.0:
            return float("inf")
        return float(np.sqrt((self.correlation + self.distance) * self.v_l[1, 1]) / abs(self.kappa))

    def oriented(
        self, mean_force: np.ndarray | None, mean_velocity: np.ndarray | None = None
    ) -> SearchResult:
        """Fix the signs left free by Φ (K is unchanged by (n, t) → (−n, −t)).

        n: n·``mean_force`` <= 0 (the probe presses on the surface). t: against the tangential
        part of ``mean_velocity`` (friction on the probe opposes sliding), so a wrong force sign
        shows up as μ̂ < 0; without a usable velocity, the sign that makes γ >= 0."""
        n, t, g, v = self.normal, self.tangent, self.gamma, self.v_l
        if mean_force is not None and float(n @ mean_force) > 0.0:
            n, t = -n, -t
        flip = g < 0.0
        if mean_velocity is not None:
            vt = float(t @ mean_velocity)
            if abs(vt) > 1e-3 * float(np.linalg.norm(mean_velocity)) and vt != 0.0:
                flip = vt > 0.0
        if flip:
            t, g = -t, -g
            v = v * np.array([[1.0, -1.0], [-1.0, 1.0]])
        return dataclasses.replace(self, normal=n, tangent=t, gamma=g, v_l=v)


class SurfaceCriterion:
    """Vectorised evaluation of λ̂_L, V_L, D̂_L and log Φ for batches of {n, t} pairs."""

    def __init__(self, k: np.ndarray, p: np.ndarray, s: np.ndarray) -> None:
        self.k = np.asarray(k, dtype=np.float64)
        self.p = np.asarray(p, dtype=np.float64)
        self.a = np.linalg.inv(s)  # S⁻¹
        self.a = 0.5 * (self.a + self.a.T)
        self.b = np.linalg.inv(p)  # P⁻¹
        self.b = 0.5 * (self.b + self.b.T)
        self.w = self.a @ self.k @ self.b  # S⁻¹ K̂ P⁻¹
        self.la_t = np.linalg.cholesky(self.a).T  # S⁻¹ = La Laᵀ
        self.lb = np.linalg.cholesky(self.b)  # P⁻¹ = Lb Lbᵀ
        self.log_tr_s = float(np.log(np.trace(s)))
        self.k_white = self.la_t @ self.k @ self.lb  # Laᵀ K̂ Lb
        self.gate = float(np.sum(self.k_white**2))

    def evaluate(self, n: np.ndarray, t: np.ndarray) -> dict[str, np.ndarray]:
        """For n, t of shape (N, d): kappa, gamma, v11, v12, v22, distance, log_phi (N,)."""
        rows = _rowdot
        size = n.shape[0]
        nt = np.concatenate((n, t))
        ua, ub = nt @ self.a, nt @ self.b  # S⁻¹ n, S⁻¹ t, P⁻¹ n, P⁻¹ t (rows; symmetric)
        wn = n @ self.w.T  # S⁻¹ K̂ P⁻¹ n
        a11, a12, a22 = rows(ua[:size], n), rows(ua[:size], t), rows(ua[size:], t)
        bnn, tbt = rows(ub[:size], n), rows(ub[size:], t)
        h1, h2 = rows(wn, n), rows(wn, t)  # h = [n t]ᵀ S⁻¹ K̂ P⁻¹ n
        det = bnn * (a11 * a22 - a12 * a12)
        v11 = a22 / det
        v12 = -a12 / det
        v22 = a11 / det
        kappa = v11 * h1 + v12 * h2
        gamma = v12 * h1 + v22 * h2
        # D̂_L = ‖Laᵀ (K̂ − K_L) Lb‖²_F, K_L = (κ n + γ t) nᵀ: eq. (17) without its cancellation
        x = (kappa[:, None] * n + gamma[:, None] * t) @ self.la_t.T  # Laᵀ (κ n + γ t)
        r = self.k_white[None] - x[:, :, None] * (n @ self.lb)[:, None, :]
        dist = np.einsum("ijk,ijk->i", r, r)
        ok = (kappa > 0.0) & (det > 0.0)  # (det = 0 only for n ∥ t)
        log_phi = (
            2.0 * np.log(np.where(ok, kappa, 1.0))
            - np.log(np.where(ok, v11, 1.0))
            + np.log(tbt)
            - 2.0 * np.log1p(dist)
            - self.log_tr_s
        )
        log_phi = np.where(ok & np.isfinite(log_phi), log_phi, _NEG)
        return {
            "kappa": kappa,
            "gamma": gamma,
            "v11": v11,
            "v12": v12,
            "v22": v22,
            "distance": dist,
            "log_phi": log_phi,
        }

    def rank_one(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The rank-1 matrix a nᵀ closest to K̂ in the metric of Π: (n (d,), a (d,), null).

        D(a nᵀ) = ‖Laᵀ (a nᵀ − K̂) Lb‖²_F (S⁻¹ = La Laᵀ, P⁻¹ = Lb Lbᵀ), so by Eckart-Young the
        SVD Laᵀ K̂ Lb = U Σ Vᵀ gives n ∝ Lb⁻ᵀ v₁ and a ∝ La⁻ᵀ u₁ σ₁. Every L λ (eq. 14) is
        rank 1 and every rank-1 matrix is an L λ, so this minimises D̂_L over all frames. The
        rows of ``null`` (d − 1, d), τ_i = Lb v_i (i >= 2), are the generalised eigenvectors
        of K̂ᵀS⁻¹K̂ τ = σ² P τ that the fit leaves free; they span n⊥ exactly."""
        u, sv, vt = np.linalg.svd(self.k_white)
        n = np.linalg.solve(self.lb.T, vt[0])
        size = float(np.linalg.norm(n))
        a = np.linalg.solve(self.la_t, u[:, 0]) * (sv[0] * size)
        return n / size, a, (self.lb @ vt[1:].T).T


def _rotate(frame: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Rotate the rows of ``frame`` (k, d) by each rotation parameter in omega (N, g): (N, k, d).

    d = 2: g = 1 (angle, rad); d = 3: g = 3 (rotation vector, Rodrigues' formula)."""
    if frame.shape[1] == 2:
        c, s = np.cos(omega[:, 0]), np.sin(omega[:, 0])
        perp = np.stack((-frame[:, 1], frame[:, 0]), axis=1)  # frame rotated by +90°
        return c[:, None, None] * frame[None] + s[:, None, None] * perp[None]
    theta = np.linalg.norm(omega, axis=1)
    safe = np.where(theta > 0.0, theta, 1.0)
    axis = (omega / safe[:, None])[:, None, :]  # (N, 1, 3)
    c, s = np.cos(theta)[:, None, None], np.sin(theta)[:, None, None]
    v = frame[None]
    kxv = np.cross(axis, v)
    kdv = np.sum(axis * v, axis=2, keepdims=True)
    return v * c + kxv * s + axis * (kdv * (1.0 - c))


def _best_on_arc(
    crit: SurfaceCriterion,
    u: np.ndarray,
    w: np.ndarray,
    grid: int,
    fixed_n: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Maximise Φ on a grid of β ∈ [0, π) (Φ is π-periodic in β, β = 0 included): (n, t, c),
    c the |second difference| of log Φ at the best point (rad⁻², 0 if unknown).

    ``fixed_n`` given: n = ``fixed_n`` and t = cos β u + sin β w. Otherwise the frame rotates
    within the plane: n = cos β u + sin β w, t = cos β w − sin β u."""
    beta = np.pi * np.arange(grid) / grid
    c, s = np.cos(beta)[:, None], np.sin(beta)[:, None]
    if fixed_n is not None:
        t = c * u + s * w
        n = np.broadcast_to(fixed_n, t.shape)
    else:
        n = c * u + s * w
        t = c * w - s * u
    lp = crit.evaluate(n, t)["log_phi"]
    i = int(np.argmax(lp))
    f = lp[[i - 1, i, (i + 1) % grid]]  # Φ is π-periodic: the grid wraps around
    curvature = abs(f[0] - 2.0 * f[1] + f[2]) / (np.pi / grid) ** 2 if f.min() > _NEG else 0.0
    return (*_orthonormal_pair(n[i], t[i]), float(curvature))


def _orthonormal_pair(n: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = n / np.linalg.norm(n)
    t = t - (t @ n) * n
    return n, t / np.linalg.norm(t)


def _stencil(g: int) -> np.ndarray:
    """Unit finite-difference points (0, ±e_i, ±e_i ± e_j for i < j) in R^g."""
    pts = [np.zeros(g)]
    eye = np.eye(g)
    for i in range(g):
        pts += [eye[i], -eye[i]]
    for i in range(g):
        for j in range(i + 1, g):
            for si in (1.0, -1.0):
                for sj in (1.0, -1.0):
                    pts.append(si * eye[i] + sj * eye[j])
    return np.array(pts)


def _derivatives(lp: np.ndarray, g: int, h: float) -> tuple[float, np.ndarray, np.ndarray]:
    """log Φ, gradient and Hessian (central differences) from the stencil values ``lp``."""
    f0 = float(lp[0])
    fp, fm = lp[1 : 1 + 2 * g : 2], lp[2 : 2 + 2 * g : 2]
    grad = (fp - fm) / (2.0 * h)
    hess = np.diag((fp - 2.0 * f0 + fm) / h**2)
    k = 1 + 2 * g
    for i in range(g):
        for j in range(i + 1, g):
            pp, pm, mp, mm = lp[k : k + 4]
            hess[i, j] = hess[j, i] = (pp - pm - mp + mm) / (4.0 * h * h)
            k += 4
    return f0, grad, hess


# Finite-difference step h = _H_REL · ℓ, ℓ = 1/sqrt(max |eig H|) the length (rad) over which
# log Φ changes by O(1): small enough for a sharply peaked Φ (precise K̂), large against the
# round-off of log Φ. Steps are clipped to [_H_MIN, _H_MAX] rad.
_H_REL, _H_MIN, _H_MAX = 2e-3, 1e-12, 1e-3
_DECREMENT_TOL = 1e-12  # predicted increase of log Φ below which a maximum is reached
_STEP_TOL = 1e-8  # rad: a Newton step this short is the last one
_SHIFTS = 4.0 ** np.arange(-12, 7)  # damping ladder μ / max|eig H| of the step (H − μI) s = −g

_Evaluation = dict[str, np.ndarray]


def _polish(
    crit: SurfaceCriterion, n: np.ndarray, t: np.ndarray, iterations: int, curvature: float = 0.0
) -> tuple[np.ndarray, bool, int, _Evaluation | None]:
    """Step 3: maximise log Φ over rotations of the frame {n, t}.

    Returns the frame (2, d) (rows n, t), whether a maximum was verified, the iterations used
    and the criterion's evaluation at the frame (None if it was not evaluated there).
    ``curvature`` (rad⁻², 0: unknown) is a first guess of |∂² log Φ| that sizes the first
    finite-difference step.

    Damped Newton (Levenberg-Marquardt form of a trust region): gradient and Hessian of log Φ
    by central differences over rotation parameters (1 in 2-D, a rotation vector in 3-D), with
    the step ``h`` matched to the curvature; then, in one vectorised batch, the Newton step
    (when the Hessian is negative definite) and the damped steps s(μ) = −(H − μI)⁻¹ ∇ for a
    ladder of μ above max(0, max eig H); the best is taken if it increases log Φ. Converged:
    the Hessian is negative definite and the Newton decrement ½ ∇ᵀ(−H)⁻¹∇ (the predicted
    gain) is below 1e-12, or the Newton step is shorter than 1e-8 rad (then taken, if it does
    not lose). When no step gains, the stencil is refined (fallback)."""
    d = n.shape[0]
    g = 1 if d == 2 else 3
    unit = _stencil(g)
    frame = np.stack((n, t))
    here: _Evaluation | None = None  # evaluation at ``frame``
    h = min(max(_H_REL / np.sqrt(curvature), _H_MIN), _H_MAX) if curvature > 0.0 else 1e-4
    for it in range(iterations):
        fr = _rotate(frame, unit * h)
        ev = crit.evaluate(fr[:, 0], fr[:, 1])
        here = {key: v[:1] for key, v in ev.items()}
        lp = ev["log_phi"]
        if np.any(lp <= _NEG):  # the stencil reaches κ̂_L <= 0: refine it
            if h <= _H_MIN:
                return frame, False, it, here
            h = max(0.01 * h, _H_MIN)
            continue
        f0, grad, hess = _derivatives(lp, g, h)
        lam, q = np.linalg.eigh(hess)
        scale = float(np.max(np.abs(lam)))
        if not (np.isfinite(scale) and np.all(np.isfinite(grad))):
            return frame, False, it, here
        if scale == 0.0:  # flat to round-off at this resolution
            if h <= _H_MIN:
                return frame, False, it, here
            h = max(0.01 * h, _H_MIN)
            continue
        h_fit = min(max(_H_REL / np.sqrt(scale), _H_MIN), _H_MAX)
        if h_fit < 0.25 * h:  # the stencil is too coarse for this curvature: redo
            h = h_fit
            continue
        gq = q.T @ grad
        definite = bool(lam[-1] < 0.0)
        if definite:
            decrement = 0.5 * float(np.sum(gq * gq / -lam))
            newton = -(q @ (gq / lam))
            if decrement < _DECREMENT_TOL:
                return frame, True, it, here
            if float(np.linalg.norm(newton)) < _STEP_TOL:
                fr = _rotate(frame, newton[None])
                last = crit.evaluate(fr[:, 0], fr[:, 1])
                if last["log_phi"][0] >= f0:
                    return np.stack(_orthonormal_pair(fr[0, 0], fr[0, 1])), True, it, last
                return frame, True, it, here
        else:
            decrement = np.inf
        mus = max(float(lam[-1]), 0.0) + scale * _SHIFTS
        if definite:
            mus = np.concatenate([[0.0], mus])
        steps = -(gq[None, :] / (lam[None, :] - mus[:, None])) @ q.T  # rows s(μ)
        length = np.linalg.norm(steps, axis=1)
        steps *= np.minimum(1.0, 0.5 * np.pi / np.maximum(length, 1e-300))[:, None]
        fr = _rotate(frame, steps)
        cand = crit.evaluate(fr[:, 0], fr[:, 1])["log_phi"]
        i = int(np.argmax(cand))
        h = h_fit
        if not cand[i] > f0:
            if definite and decrement < 1e3 * _DECREMENT_TOL:  # the round-off floor of log Φ
                return frame, True, it, here
            if h <= _H_MIN:
                return frame, False, it, here
            h = max(0.1 * h, _H_MIN)
            continue
        frame = np.stack(_orthonormal_pair(fr[i, 0], fr[i, 1]))
        here = None
    return frame, False, iterations, here


def search_surface(
    k: np.ndarray, p: np.ndarray, s: np.ndarray, grid: int = 180, iterations: int = 60
) -> SearchResult | None:
    """Run the section III.D search on K̂ (d × d), P, S (SPD d × d, d = 2 or 3). None if Φ = 0
    everywhere or P, S are not finite and positive definite; wrong shapes raise ValueError.

    Start: the rank-1 fit K̂ ≈ a nᵀ closest in the metric of Π (:meth:`SurfaceCriterion.rank_one`,
    the minimiser of D̂_L over every frame) gives n'; t' is the best direction on the circle of
    the fit's null space n'⊥ (in 2-D, the one perpendicular), the fit's own tangential direction
    of a included. Step 2: {n, t} rotated within the plane of n', t' (one angle). Step 3:
    :func:`_polish` to a maximum of Φ over all frames. ``grid`` points per 1-D search,
    ``iterations`` caps step 3."""
    k, p, s = (np.asarray(x, dtype=np.float64) for x in (k, p, s))
    d = k.shape[0] if k.ndim == 2 else 0
    if d not in (2, 3) or not k.shape == p.shape == s.shape == (d, d):
        raise ValueError(
            f"k, p and s must be square matrices of one shape (2, 2) or (3, 3), got "
            f"{k.shape}, {p.shape} and {s.shape}"
        )
    if not np.all(np.isfinite(np.stack((k, p, s)))):
        return None
    try:
        crit = SurfaceCriterion(k, p, s)
        n0, a, null = crit.rank_one()
    except np.linalg.LinAlgError:  # P or S singular or not positive definite
        return None
    ta = a - (a @ n0) * n0
    if float(np.linalg.norm(ta)) > 1e-12 * float(np.linalg.norm(a)):
        u = ta  # the fit's own tangential direction (β = 0 of the circle below)
    else:
        u = null[0] - (null[0] @ n0) * n0
    u = u / np.linalg.norm(u)
    if d == 2:
        t1 = u
    else:  # step 1: t on the circle n0⊥ (the null space of the rank-1 fit)
        _, t1, _ = _best_on_arc(crit, u, np.cross(n0, u), grid, fixed_n=n0)
    n2, t2, curvature = _best_on_arc(crit, n0, t1, grid)
    frame, converged, used, r = _polish(crit, n2, t2, iterations, curvature)
    n3, t3 = frame
    if r is None:
        r = crit.evaluate(frame[:1], frame[1:])
    if not r["log_phi"][0] > _NEG:
        return None
    v = np.array([[r["v11"][0], r["v12"][0]], [r["v12"][0], r["v22"][0]]])
    return SearchResult(
        normal=n3,
        tangent=t3,
        kappa=float(r["kappa"][0]),
        gamma=float(r["gamma"][0]),
        v_l=v,
        distance=float(r["distance"][0]),
        criterion=float(np.exp(r["log_phi"][0])),
        gate=crit.gate,
        converged=converged,
        iterations=used,
    )
