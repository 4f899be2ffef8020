"""Surface properties from the stiffness matrix (paper 2, section III, eqs. 13-23).

On a flat surface with normal n and friction direction t (unit, n ⊥ t) the stiffness matrix
through the virtual finger is K = [n t] λ nᵀ with λ = [κ, γ], γ = κμ (eq. 14): n·δf = κ n·δp
and t·δf = γ n·δp, f being the force applied BY the probe ON the surface (so n·f < 0 when
pressing, κ > 0). With vec stacking columns, vec K = L λ, L = n ⊗ [n, t], and Π = P ⊗ S:

    V_L = (Lᵀ Π⁻¹ L)⁻¹ = ((nᵀP⁻¹n) [n t]ᵀ S⁻¹ [n t])⁻¹,   h = Lᵀ Π⁻¹ k̂ = [n t]ᵀ S⁻¹ K̂ P⁻¹ n,
    λ̂_L = V_L h (16),   D̂_L = k̂ᵀΠ⁻¹k̂ − hᵀV_L h (17) = (k̂ − L λ̂_L)ᵀ Π⁻¹ (k̂ − L λ̂_L)
    (the second, cancellation-free form is used when k̂ᵀΠ⁻¹k̂ is very large),
    κ bound (20): (κ − κ̂_L)² ≤ (1 + D̂_L) V_L[0, 0];  μ bound: (1 + D̂_L) V_L[1, 1] / κ̂²,
    Φ_n = max(0, κ̂_L)² / ((1 + D̂_L) V_L[0, 0]) (21),  Φ_t = tᵀP⁻¹t / ((1 + D̂_L) tr S) (23),
    Φ = Φ_n Φ_t.

Φ is unchanged by n → −n or t → −t, so the search runs over lines; the signs are fixed
afterwards (:meth:`SearchResult.oriented`). The search (section III.D): the analytic τ̂
minimising τᵀK̂ᵀS⁻¹K̂τ / τᵀPτ (a generalised eigenvector), then 1) n ⊥ τ̂ maximising
Φ(n, τ̂) (a circle in 3-D; in 2-D n is fixed by τ̂), 2) {n, t} in the plane spanned by n', τ̂
(one angle), 3) steepest ascent of log Φ over rotations of the frame {n, t} (1 parameter in 2-D,
3 in 3-D), scaled by the inverse Hessian when it is negative definite, with backtracking. The
1-D searches are vectorised grids over [0, π) (``grid`` points); step 3 refines the grid point.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

_NEG = -1e300  # log Φ where Φ = 0 (κ̂_L <= 0)
# Above this gate value D̂_L is computed from the residual K̂ − K_L rather than by the
# subtraction of eq. (17), whose relative round-off is ~1e-16 · k̂ᵀΠ⁻¹k̂.
_DIRECT_GATE = 1e9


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
        self.gate = float(np.sum((self.la_t @ self.k @ self.lb) ** 2))

    def evaluate(self, n: np.ndarray, t: np.ndarray) -> dict[str, np.ndarray]:
        """For n, t of shape (N, d): kappa, gamma, v11, v12, v22, distance, log_phi (N,)."""
        u = np.stack((n, t), axis=1)  # (N, 2, d): rows n, t
        ut = u.transpose(0, 2, 1)
        qa = u @ self.a @ ut  # [n t]ᵀ S⁻¹ [n t]
        qb = u @ self.b @ ut  # [n t]ᵀ P⁻¹ [n t]
        hh = u @ (self.w @ n[:, :, None])  # h = [n t]ᵀ S⁻¹ K̂ P⁻¹ n, (N, 2, 1)
        a11, a12, a22 = qa[:, 0, 0], qa[:, 0, 1], qa[:, 1, 1]
        bnn, tbt = qb[:, 0, 0], qb[:, 1, 1]
        h1, h2 = hh[:, 0, 0], hh[:, 1, 0]
        det = bnn * (a11 * a22 - a12 * a12)
        v11 = a22 / det
        v12 = -a12 / det
        v22 = a11 / det
        kappa = v11 * h1 + v12 * h2
        gamma = v12 * h1 + v22 * h2
        if self.gate < _DIRECT_GATE:  # D̂_L = k̂ᵀΠ⁻¹k̂ − hᵀV_L h (17), cancellation negligible
            dist = np.maximum(self.gate - (h1 * kappa + h2 * gamma), 0.0)
        else:  # very precise K̂: evaluate ‖Laᵀ (K̂ − K_L) Lb‖²_F directly
            e = self.k - (kappa[:, None] * n + gamma[:, None] * t)[:, :, None] * n[:, None, :]
            dist = np.sum((self.la_t @ e @ self.lb) ** 2, axis=(1, 2))
        log1d = np.log1p(dist)
        with np.errstate(divide="ignore", invalid="ignore"):
            log_phi = (
                2.0 * np.log(np.maximum(kappa, 0.0))
                - np.log(v11)
                + np.log(tbt)
                - 2.0 * log1d
                - self.log_tr_s
            )
        log_phi = np.where(np.isfinite(log_phi) & (kappa > 0.0), log_phi, _NEG)
        return {
            "kappa": kappa,
            "gamma": gamma,
            "v11": v11,
            "v12": v12,
            "v22": v22,
            "distance": dist,
            "log_phi": log_phi,
        }

    def initial_tangent(self) -> np.ndarray:
        """τ̂ = argmin τᵀK̂ᵀS⁻¹K̂τ / τᵀPτ (unit vector), via P = LLᵀ and a symmetric eigenproblem."""
        lp = np.linalg.cholesky(self.p)
        m = np.linalg.solve(lp, np.linalg.solve(lp, self.k.T @ self.a @ self.k).T)
        _, vec = np.linalg.eigh(0.5 * (m + m.T))
        tau = np.linalg.solve(lp.T, vec[:, 0])
        return tau / np.linalg.norm(tau)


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
    crit: SurfaceCriterion, u: np.ndarray, w: np.ndarray, fixed_t: np.ndarray | None, grid: int
) -> tuple[np.ndarray, np.ndarray]:
    """Maximise Φ over n = cos β u + sin β w on a grid of β ∈ [0, π) (Φ is π-periodic in β):
    t = ``fixed_t``, or t = −sin β u + cos β w (the frame rotated within the plane)."""
    beta = np.pi * np.arange(grid) / grid
    c, s = np.cos(beta)[:, None], np.sin(beta)[:, None]
    n = c * u + s * w
    t = np.broadcast_to(fixed_t, n.shape) if fixed_t is not None else c * w - s * u
    i = int(np.argmax(crit.evaluate(n, t)["log_phi"]))
    return n[i] / np.linalg.norm(n[i]), t[i] / np.linalg.norm(t[i])


def _stencil(g: int, h: float) -> np.ndarray:
    """Finite-difference points (0, ±h e_i, ±h e_i ± h e_j for i < j) in R^g."""
    pts = [np.zeros(g)]
    eye = np.eye(g)
    for i in range(g):
        pts += [h * eye[i], -h * eye[i]]
    for i in range(g):
        for j in range(i + 1, g):
            for si in (1.0, -1.0):
                for sj in (1.0, -1.0):
                    pts.append(h * (si * eye[i] + sj * eye[j]))
    return np.array(pts)


def _ascent(
    crit: SurfaceCriterion, n: np.ndarray, t: np.ndarray, iterations: int, h: float = 1e-4
) -> tuple[np.ndarray, np.ndarray]:
    """Step 3: maximise log Φ over frame rotations, starting from (n, t).

    Each iteration evaluates, in one vectorised batch, a finite-difference stencil (gradient and
    Hessian of log Φ, step ``h`` shrinking with the last move so a sharply peaked Φ is still
    resolved) and then a backtracking line along the ascent direction (Newton direction when
    the Hessian is negative definite, else the gradient)."""
    d = n.shape[0]
    g = 1 if d == 2 else 3
    unit_stencil = _stencil(g, 1.0)
    scales = 0.5 ** np.arange(0, 40, 2)  # backtracking over 12 decades
    frame = np.stack((n, t))
    for _ in range(iterations):
        fr = _rotate(frame, unit_stencil * h)
        lp = crit.evaluate(fr[:, 0], fr[:, 1])["log_phi"]
        if np.any(lp <= _NEG):
            break
        f0 = lp[0]
        fp, fm = lp[1 : 1 + 2 * g : 2], lp[2 : 2 + 2 * g : 2]
        grad = (fp - fm) / (2.0 * h)
        hess = np.diag((fp - 2.0 * f0 + fm) / h**2)
        k = 1 + 2 * g
        for i in range(g):
            for j in range(i + 1, g):
                pp, pm, mp, mm = lp[k : k + 4]
                hess[i, j] = hess[j, i] = (pp - pm - mp + mm) / (4.0 * h * h)
                k += 4
        if np.all(np.linalg.eigvalsh(hess) < 0.0):
            direction = -np.linalg.solve(hess, grad)
        else:  # plain steepest ascent, initial step 0.1 rad
            gn = float(np.linalg.norm(grad))
            direction = grad * (0.1 / gn) if gn > 0.0 else grad
        steps = scales[:, None] * direction[None, :]
        fr = _rotate(frame, steps)
        cand = crit.evaluate(fr[:, 0], fr[:, 1])["log_phi"]
        i = int(np.argmax(cand))
        if not cand[i] > f0:
            if h <= 1e-9:
                break
            h = max(0.01 * h, 1e-9)  # no progress at this resolution: refine the stencil
            continue
        nn, tt = fr[i]
        tt = tt - (tt @ nn) * nn
        frame = np.stack((nn / np.linalg.norm(nn), tt / np.linalg.norm(tt)))
        moved = float(np.linalg.norm(steps[i]))
        if moved < 1e-9:
            break
        h = min(1e-4, max(0.1 * moved, 1e-9))
    return frame[0], frame[1]


def search_surface(
    k: np.ndarray, p: np.ndarray, s: np.ndarray, grid: int = 180, iterations: int = 60
) -> SearchResult | None:
    """Run the section III.D search on K̂ (d × d), P, S (SPD d × d). None if Φ = 0 everywhere."""
    crit = SurfaceCriterion(k, p, s)
    d = crit.k.shape[0]
    tau = crit.initial_tangent()
    if d == 2:
        n1 = np.array([-tau[1], tau[0]])
    else:
        # step 1: n ⊥ τ̂ on a circle, t = τ̂
        u = np.linalg.svd(tau[None, :])[2][1:]  # orthonormal basis of τ̂⊥
        n1, _ = _best_on_arc(crit, u[0], u[1], tau, grid)
    # step 2: {n, t} in the plane spanned by n', τ̂ (⊥ v' = n' × τ̂)
    tau = tau - (tau @ n1) * n1
    tau /= np.linalg.norm(tau)
    n2, t2 = _best_on_arc(crit, n1, tau, None, grid)
    # step 3: ascent over rotations of the frame
    n3, t3 = _ascent(crit, n2, t2, iterations)
    r = crit.evaluate(n3[None, :], t3[None, :])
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
    )
