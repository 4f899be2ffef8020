"""The section III search of :mod:`.surface` for E independent (K̂, P, S) at once.

:func:`search_surfaces` runs :func:`.surface.search_surface`'s three steps (rank-1 start, the
in-plane grid, the damped-Newton polish) for a stack of fits: every grid and finite-difference
stencil of all E fits is one array evaluation, and the polish iterates while any fit is still
active, each fit following the single search's branches (refine, converged, Newton, damped
ladder) under a mask. Results equal the single search's to float rounding (the stacked BLAS
products round differently); pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from impenv.estimators.perception.surface import (
    _DECREMENT_TOL,
    _H_MAX,
    _H_MIN,
    _H_REL,
    _NEG,
    _SHIFTS,
    _STEP_TOL,
    _stencil,
)

__all__ = ["BatchedSearch", "search_surfaces"]

_KEYS = ("kappa", "gamma", "v11", "v12", "v22", "distance", "log_phi")


def _dot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Dot products over the last axis."""
    return np.einsum("...i,...i->...", x, y)


def _unit(x: np.ndarray) -> np.ndarray:
    return x / np.sqrt(_dot(x, x))[..., None]


def _orthonormal_pairs(n: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Frames (E, 2, d): n normalised, t made ⊥ n and normalised (rows n, t)."""
    n = _unit(n)
    t = t - _dot(t, n)[..., None] * n
    return np.stack((n, _unit(t)), axis=-2)


def _rotate(frame: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """Rotate frames (E, 2, d) by rotation parameters omega (E, S, g): (E, S, 2, d)."""
    if frame.shape[-1] == 2:
        c, s = np.cos(omega[..., 0]), np.sin(omega[..., 0])
        perp = np.stack((-frame[..., 1], frame[..., 0]), axis=-1)
        return c[..., None, None] * frame[:, None] + s[..., None, None] * perp[:, None]
    theta = np.sqrt(_dot(omega, omega))
    safe = np.where(theta > 0.0, theta, 1.0)
    axis = (omega / safe[..., None])[:, :, None, :]  # (E, S, 1, 3)
    c, s = np.cos(theta)[..., None, None], np.sin(theta)[..., None, None]
    v = frame[:, None]
    kxv = np.cross(axis, v)
    kdv = np.sum(axis * v, axis=-1, keepdims=True)
    return v * c + kxv * s + axis * (kdv * (1.0 - c))


class _Criteria:
    """:class:`.surface.SurfaceCriterion` for E fits (arrays with a leading axis E)."""

    def __init__(self, k: np.ndarray, p: np.ndarray, s: np.ndarray) -> None:
        tr = np.swapaxes
        self.k = k
        a = np.linalg.inv(s)
        self.a = 0.5 * (a + tr(a, 1, 2))
        b = np.linalg.inv(p)
        self.b = 0.5 * (b + tr(b, 1, 2))
        self.w_t = tr(self.a @ k @ self.b, 1, 2)  # (S⁻¹ K̂ P⁻¹)ᵀ
        self.la_t = tr(np.linalg.cholesky(self.a), 1, 2)
        self.la = tr(self.la_t, 1, 2)
        self.lb = np.linalg.cholesky(self.b)
        self.log_tr_s = np.log(np.trace(s, axis1=1, axis2=2))
        self.k_white = self.la_t @ k @ self.lb
        self.gate = np.sum(self.k_white**2, axis=(1, 2))

    def evaluate(self, sel: np.ndarray, n: np.ndarray, t: np.ndarray) -> dict[str, np.ndarray]:
        """For fits ``sel`` (E',) and n, t (E', G, d): the criterion's quantities (E', G)."""
        a, b = self.a[sel], self.b[sel]
        ua_n, ua_t = n @ a, t @ a
        a11, a12, a22 = _dot(ua_n, n), _dot(ua_n, t), _dot(ua_t, t)
        bnn, tbt = _dot(n @ b, n), _dot(t @ b, t)
        wn = n @ self.w_t[sel]
        h1, h2 = _dot(wn, n), _dot(wn, t)
        det = bnn * (a11 * a22 - a12 * a12)
        ok = det > 0.0
        safe = np.where(ok, det, 1.0)
        v11, v12, v22 = a22 / safe, -a12 / safe, a11 / safe
        kappa = v11 * h1 + v12 * h2
        gamma = v12 * h1 + v22 * h2
        x = (kappa[..., None] * n + gamma[..., None] * t) @ self.la[sel]
        r = self.k_white[sel][:, None] - x[..., :, None] * (n @ self.lb[sel])[..., None, :]
        dist = np.einsum("...ij,...ij->...", r, r)
        ok &= kappa > 0.0
        with np.errstate(divide="ignore", invalid="ignore"):
            log_phi = (
                2.0 * np.log(np.where(ok, kappa, 1.0))
                - np.log(np.where(ok, v11, 1.0))
                + np.log(tbt)
                - 2.0 * np.log1p(dist)
                - self.log_tr_s[sel][:, None]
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
        """Per fit: the rank-1 start (n (E, d), a (E, d), null (E, d − 1, d))."""
        u, sv, vt = np.linalg.svd(self.k_white)
        n = np.linalg.solve(np.swapaxes(self.lb, 1, 2), vt[:, 0, :, None])[..., 0]
        size = np.sqrt(_dot(n, n))
        a = np.linalg.solve(self.la_t, u[:, :, :1])[..., 0] * (sv[:, :1] * size[:, None])
        null = vt[:, 1:] @ np.swapaxes(self.lb, 1, 2)
        return n / size[:, None], a, null


def _best_on_arc(
    crit: _Criteria,
    sel: np.ndarray,
    u: np.ndarray,
    w: np.ndarray,
    grid: int,
    fixed_n: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`.surface._best_on_arc` per fit: frames (E', 2, d) and curvatures (E',)."""
    beta = np.pi * np.arange(grid) / grid
    c, s = np.cos(beta)[None, :, None], np.sin(beta)[None, :, None]
    if fixed_n is not None:
        t = c * u[:, None] + s * w[:, None]
        n = np.broadcast_to(fixed_n[:, None], t.shape)
    else:
        n = c * u[:, None] + s * w[:, None]
        t = c * w[:, None] - s * u[:, None]
    lp = crit.evaluate(sel, n, t)["log_phi"]
    i = np.argmax(lp, axis=1)
    rows = np.arange(sel.size)
    f = lp[rows[:, None], np.stack((i - 1, i, (i + 1) % grid), axis=1)]
    curv = np.where(
        f.min(axis=1) > _NEG,
        np.abs(f[:, 0] - 2.0 * f[:, 1] + f[:, 2]) / (np.pi / grid) ** 2,
        0.0,
    )
    return _orthonormal_pairs(n[rows, i], t[rows, i]), curv


def _derivatives(lp: np.ndarray, g: int, h: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per fit: log Φ (E,), gradient (E, g), Hessian (E, g, g) from the stencil values."""
    f0 = lp[:, 0]
    fp, fm = lp[:, 1 : 1 + 2 * g : 2], lp[:, 2 : 2 + 2 * g : 2]
    grad = (fp - fm) / (2.0 * h[:, None])
    hess = np.zeros((lp.shape[0], g, g))
    idx = np.arange(g)
    hess[:, idx, idx] = (fp - 2.0 * f0[:, None] + fm) / (h**2)[:, None]
    k = 1 + 2 * g
    for i in range(g):
        for j in range(i + 1, g):
            pp, pm, mp, mm = (lp[:, k + q] for q in range(4))
            hess[:, i, j] = hess[:, j, i] = (pp - pm - mp + mm) / (4.0 * h * h)
            k += 4
    return f0, grad, hess


class _Polish:
    """State of :func:`.surface._polish` for every fit, advanced one iteration at a time."""

    def __init__(self, crit: _Criteria, frame: np.ndarray, curvature: np.ndarray) -> None:
        e = frame.shape[0]
        self.crit = crit
        self.frame = frame.copy()
        known = curvature > 0.0
        h0 = np.clip(_H_REL / np.sqrt(np.where(known, curvature, 1.0)), _H_MIN, _H_MAX)
        self.h = np.where(known, h0, 1e-4)
        self.active = np.ones(e, dtype=bool)
        self.converged = np.zeros(e, dtype=bool)
        self.used = np.zeros(e, dtype=np.int64)
        self.here = {key: np.zeros(e) for key in _KEYS}
        self.has_here = np.zeros(e, dtype=bool)
        self.failed = np.zeros(e, dtype=bool)  # the single search raises LinAlgError here

    def _finish(self, sel: np.ndarray, converged: bool | np.ndarray, it: int) -> None:
        self.active[sel] = False
        self.converged[sel] = converged
        self.used[sel] = it

    def _store(self, sel: np.ndarray, ev: dict[str, np.ndarray], col: np.ndarray | int) -> None:
        rows = np.arange(sel.size)
        for key in _KEYS:
            self.here[key][sel] = ev[key][rows, col]
        self.has_here[sel] = True

    def _refine(self, sel: np.ndarray, factor: float, it: int) -> None:
        """At the smallest step: stop unconverged; else shrink the step by ``factor``."""
        stop = self.h[sel] <= _H_MIN
        self._finish(sel[stop], False, it)
        keep = sel[~stop]
        self.h[keep] = np.maximum(factor * self.h[keep], _H_MIN)

    def run(self, iterations: int) -> None:
        g = 1 if self.frame.shape[-1] == 2 else 3
        unit = _stencil(g)
        crit = self.crit
        for it in range(iterations):
            sel = np.flatnonzero(self.active)
            if sel.size == 0:
                return
            fr = _rotate(self.frame[sel], unit[None] * self.h[sel, None, None])
            ev = crit.evaluate(sel, fr[..., 0, :], fr[..., 1, :])
            self._store(sel, ev, 0)
            lp = ev["log_phi"]
            bad = np.any(lp <= _NEG, axis=1)
            self._refine(sel[bad], 0.01, it)
            sel, lp = sel[~bad], lp[~bad]
            if sel.size == 0:
                continue
            h = self.h[sel]
            f0, grad, hess = _derivatives(lp, g, h)
            fin = np.all(np.isfinite(hess.reshape(sel.size, -1)), axis=1)
            self.failed[sel[~fin]] = True
            self._finish(sel[~fin], False, it)
            sel, f0, grad, hess, h = sel[fin], f0[fin], grad[fin], hess[fin], h[fin]
            if sel.size == 0:
                continue
            lam, q = np.linalg.eigh(hess)
            scale = np.max(np.abs(lam), axis=1)
            odd = ~(np.isfinite(scale) & np.all(np.isfinite(grad), axis=1))
            self._finish(sel[odd], False, it)
            flat = ~odd & (scale == 0.0)
            self._refine(sel[flat], 0.01, it)
            keep = ~odd & ~flat
            sel, f0, grad, lam, q, h, scale = (x[keep] for x in (sel, f0, grad, lam, q, h, scale))
            if sel.size == 0:
                continue
            h_fit = np.clip(_H_REL / np.sqrt(scale), _H_MIN, _H_MAX)
            coarse = h_fit < 0.25 * h
            self.h[sel[coarse]] = h_fit[coarse]
            keep = ~coarse
            sel, f0, grad, lam, q, scale, h_fit = (
                x[keep] for x in (sel, f0, grad, lam, q, scale, h_fit)
            )
            if sel.size == 0:
                continue
            gq = np.einsum("eji,ej->ei", q, grad)  # qᵀ ∇
            definite = lam[:, -1] < 0.0
            safe_lam = np.where(definite[:, None], lam, -1.0)
            decrement = np.where(definite, 0.5 * np.sum(gq * gq / -safe_lam, axis=1), np.inf)
            newton = -np.einsum("eij,ej->ei", q, gq / safe_lam)
            done = definite & (decrement < _DECREMENT_TOL)
            self._finish(sel[done], True, it)
            short = definite & ~done & (np.sqrt(_dot(newton, newton)) < _STEP_TOL)
            if short.any():
                s_sel = sel[short]
                fr = _rotate(self.frame[s_sel], newton[short][:, None])
                last = crit.evaluate(s_sel, fr[..., 0, :], fr[..., 1, :])
                gain = last["log_phi"][:, 0] >= f0[short]
                take = s_sel[gain]
                self.frame[take] = _orthonormal_pairs(fr[gain, 0, 0], fr[gain, 0, 1])
                self._store(take, {key: v[gain] for key, v in last.items()}, 0)
                self._finish(s_sel, True, it)
            keep = ~done & ~short
            sel, f0, gq, lam, q, scale, h_fit, definite, decrement = (
                x[keep] for x in (sel, f0, gq, lam, q, scale, h_fit, definite, decrement)
            )
            if sel.size == 0:
                continue
            base = np.maximum(lam[:, -1], 0.0)[:, None] + scale[:, None] * _SHIFTS[None]
            first = np.where(definite, 0.0, base[:, 0])[:, None]  # (unused when not definite)
            mus = np.concatenate((first, base), axis=1)  # (E', 1 + len(_SHIFTS))
            steps = -np.einsum(
                "emi,eji->emj", gq[:, None, :] / (lam[:, None, :] - mus[:, :, None]), q
            )
            length = np.sqrt(_dot(steps, steps))
            steps *= np.minimum(1.0, 0.5 * np.pi / np.maximum(length, 1e-300))[..., None]
            fr = _rotate(self.frame[sel], steps)
            cand = crit.evaluate(sel, fr[..., 0, :], fr[..., 1, :])["log_phi"]
            cand[~definite, 0] = -np.inf
            i = np.argmax(cand, axis=1)
            rows = np.arange(sel.size)
            self.h[sel] = h_fit
            gain = cand[rows, i] > f0
            lost = ~gain
            floor = lost & definite & (decrement < 1e3 * _DECREMENT_TOL)
            self._finish(sel[floor], True, it)
            self._refine(sel[lost & ~floor], 0.1, it)
            take = sel[gain]
            self.frame[take] = _orthonormal_pairs(
                fr[rows[gain], i[gain], 0], fr[rows[gain], i[gain], 1]
            )
            self.has_here[take] = False
        self._finish(np.flatnonzero(self.active), False, iterations)


@dataclass(frozen=True)
class BatchedSearch:
    """Per fit (E,): the :class:`.surface.SearchResult` fields; ``ok`` False where the single
    search returns None (or raises ``LinAlgError``): then the other entries are unspecified."""

    ok: np.ndarray
    normal: np.ndarray  # (E, d)
    tangent: np.ndarray  # (E, d)
    kappa: np.ndarray
    gamma: np.ndarray
    v_l: np.ndarray  # (E, 2, 2)
    distance: np.ndarray
    criterion: np.ndarray
    gate: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray


def _factorised(k: np.ndarray, p: np.ndarray, s: np.ndarray) -> tuple[_Criteria | None, np.ndarray]:
    """Criteria of the fits whose P, S factorise (the others are flagged in the mask)."""
    e = k.shape[0]
    ok = np.all(np.isfinite(np.concatenate((k, p, s), axis=1)).reshape(e, -1), axis=1)
    for _ in range(2):
        sel = np.flatnonzero(ok)
        if sel.size == 0:
            return None, ok
        try:
            crit = _Criteria(k[sel], p[sel], s[sel])
            return crit, ok
        except np.linalg.LinAlgError:  # find the fits that do not factorise (rare)
            for i in sel:
                try:
                    _Criteria(k[i : i + 1], p[i : i + 1], s[i : i + 1]).rank_one()
                except np.linalg.LinAlgError:
                    ok[i] = False
    return None, np.zeros(e, dtype=bool)


def search_surfaces(
    k: np.ndarray, p: np.ndarray, s: np.ndarray, grid: int = 180, iterations: int = 60
) -> BatchedSearch:
    """:func:`.surface.search_surface` on each of E fits K̂, P, S (E, d, d), d = 2 or 3."""
    k, p, s = (np.asarray(x, dtype=np.float64) for x in (k, p, s))
    if k.ndim != 3 or k.shape[1] not in (2, 3) or not k.shape == p.shape == s.shape:
        raise ValueError(
            f"k, p and s must be stacks (E, d, d) of one shape with d = 2 or 3, got "
            f"{k.shape}, {p.shape} and {s.shape}"
        )
    e, d = k.shape[:2]
    out = BatchedSearch(
        ok=np.zeros(e, dtype=bool),
        normal=np.zeros((e, d)),
        tangent=np.zeros((e, d)),
        kappa=np.zeros(e),
        gamma=np.zeros(e),
        v_l=np.zeros((e, 2, 2)),
        distance=np.zeros(e),
        criterion=np.zeros(e),
        gate=np.zeros(e),
        converged=np.zeros(e, dtype=bool),
        iterations=np.zeros(e, dtype=np.int64),
    )
    crit, ok = _factorised(k, p, s)
    if crit is None:
        return out
    idx = np.flatnonzero(ok)
    try:
        n0, a, null = crit.rank_one()
    except np.linalg.LinAlgError:
        return out
    sel = np.arange(idx.size)
    ta = a - _dot(a, n0)[:, None] * n0
    own = np.sqrt(_dot(ta, ta)) > 1e-12 * np.sqrt(_dot(a, a))
    alt = null[:, 0] - _dot(null[:, 0], n0)[:, None] * n0
    u = _unit(np.where(own[:, None], ta, alt))
    if d == 2:
        t1 = u
    else:
        t1 = _best_on_arc(crit, sel, u, np.cross(n0, u), grid, fixed_n=n0)[0][:, 1]
    frame, curvature = _best_on_arc(crit, sel, n0, t1, grid)
    polish = _Polish(crit, frame, curvature)
    polish.run(iterations)
    r = {key: v.copy() for key, v in polish.here.items()}
    need = np.flatnonzero(~polish.has_here)
    if need.size:
        ev = crit.evaluate(need, polish.frame[need, :1], polish.frame[need, 1:])
        for key in _KEYS:
            r[key][need] = ev[key][:, 0]
    good = (r["log_phi"] > _NEG) & ~polish.failed
    out.ok[idx] = good
    out.normal[idx] = polish.frame[:, 0]
    out.tangent[idx] = polish.frame[:, 1]
    out.kappa[idx] = r["kappa"]
    out.gamma[idx] = r["gamma"]
    out.v_l[idx] = np.stack(
        (np.stack((r["v11"], r["v12"]), axis=1), np.stack((r["v12"], r["v22"]), axis=1)), axis=1
    )
    out.distance[idx] = r["distance"]
    out.criterion[idx] = np.exp(r["log_phi"])
    out.gate[idx] = crit.gate
    out.converged[idx] = polish.converged
    out.iterations[idx] = polish.used
    return out
