"""N independent :class:`~.perception.ImpedancePerception` estimators updated together.

:class:`BatchedImpedancePerception` holds the state of N estimators with one configuration as
stacked arrays and runs each step of the single estimator's per-sample update (input checks,
soft finger, regressor, forgetting, force-level contact test, RLS-residual CUSUM, the
weighted sums, recentring) as array operations over the N copies. The per-sample recursion is
sequential in time, so one :meth:`~BatchedImpedancePerception.update` call absorbs one sample
of every (active) copy. The rare branches (an accepted or rejected alarm, a contact/separation
event, a recentring) run per copy. :meth:`~BatchedImpedancePerception.surface` solves all
copies' sums at once (stacked LAPACK calls) and runs the section III search for all of them
together (:func:`.batched_surface.search_surfaces`).

Each copy's outputs equal a single ``ImpedancePerception`` fed the same samples to float
rounding: the stacked products round differently from the single estimator's BLAS calls, and
the search's polish, which stops within its convergence tolerance, can widen that rounding to
the size of the tolerance in the reported numbers (tests/estimators/test_perception_batched.py
states the tolerances); events and contact/validity flags are the same unless a statistic lies
within rounding of its threshold. The rare per-copy branches (accepting or rejecting an alarm,
recording an event) run :class:`~.detector.ContactStateMachine`'s own methods on a per-copy
view of the stacked state; :meth:`BatchedImpedancePerception._fit` restates
:func:`.rls.solve_sums` for stacks.

Pure numpy/scipy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from impenv.estimators._validation import check_int
from impenv.estimators.perception.batched_surface import search_surfaces
from impenv.estimators.perception.detector import (
    _MAX_DETECTOR_DECAY,
    CONTACT,
    NO_EVENT,
    SEPARATION,
    ContactStateMachine,
    DetectedEvent,
    change_basis,
)
from impenv.estimators.perception.perception import _RECENTRE_LIMIT, ImpedancePerception
from impenv.estimators.perception.rls import (
    LENGTH_SCALE,
    VELOCITY_SCALE,
    recentre,
    recentre_map,
)

__all__ = ["BatchedImpedancePerception", "BatchedSurfaceEstimate"]


@dataclass(frozen=True)
class BatchedSurfaceEstimate:
    """The :class:`~.surface.SurfaceEstimate` fields of N copies, stacked (SI units).

    ``normal``/``tangent`` (N, d); ``stiffness``, ``stiffness_bound`` (N/m), ``friction``,
    ``friction_bound``, ``criterion``, ``distance``, ``gate`` (N,) float; ``in_contact``,
    ``valid`` (N,) bool. A copy that is not informative has the invalid estimate's zeros.
    """

    normal: np.ndarray
    tangent: np.ndarray
    stiffness: np.ndarray
    stiffness_bound: np.ndarray
    friction: np.ndarray
    friction_bound: np.ndarray
    in_contact: np.ndarray
    valid: np.ndarray
    criterion: np.ndarray
    distance: np.ndarray
    gate: np.ndarray

    @classmethod
    def invalid(cls, n: int, dim: int) -> BatchedSurfaceEstimate:
        """N uninformative estimates (zeros, ``valid`` False)."""
        z = np.zeros(n)
        f = np.zeros(n, dtype=bool)
        return cls(
            np.zeros((n, dim)), np.zeros((n, dim)), z, z.copy(), z.copy(), z.copy(), f,
            f.copy(), z.copy(), z.copy(), z.copy(),
        )  # fmt: skip


def _dot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.einsum("...i,...i->...", x, y)


def _tr(a: np.ndarray) -> np.ndarray:
    return np.swapaxes(a, -1, -2)


class BatchedImpedancePerception:
    """N copies of ``ImpedancePerception(dim, dt, **kwargs)``, updated and solved together.

    Args:
        n: number of copies (1 to 100,000).
        dim, dt, **kwargs: as :class:`~.perception.ImpedancePerception` (validated by it; the
            single estimator built from them is ``template``).
    """

    def __init__(self, n: int, dim: int, dt: float, **kwargs: Any) -> None:
        self.n = check_int("n", n, 1, 100_000)
        t = ImpedancePerception(dim, dt, **kwargs)
        self.template = t
        self.dim, self.dt, self.m = t.dim, t.dt, t.m
        self.detect = t.detect
        self.correlation = t.correlation
        self.detector_config = t.detector_config
        self._cfg = t.detector_config
        self._det_noise_floor = t.detector.noise_floor
        self._contact_force = t.contacts.contact_force
        self._holdoff_samples = t.contacts.holdoff_samples
        self._ring = t.contacts.ring
        self._bounce_samples = t.contacts._bounce_samples
        self._map_t = t._map.T.copy()
        f = t._finger
        self._finger = (f.alpha, f.beta0, f.beta1)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self, envs: np.ndarray | None = None) -> None:
        """Return copies ``envs`` (default all) to the initial state."""
        N, d, m = self.n, self.dim, self.m
        mz = m + d
        if envs is None or not hasattr(self, "_g"):
            self._k = np.full(N, -1, dtype=np.int64)
            self.n_samples = np.zeros(N, dtype=np.int64)
            self.n_skipped = np.zeros(N, dtype=np.int64)
            self._nhist = np.zeros(N, dtype=np.int64)
            self._last = np.zeros((N, d))
            self._hist = np.zeros((N, 3, 3 * d))
            self._offset = np.zeros((N, mz))
            self._offset[:, 0] = 1.0
            self._p_ref = np.zeros((N, d))
            self._g = np.zeros((N, mz, mz))
            self._z = np.zeros((N, mz))
            self._seg = np.zeros(N, dtype=np.int64)
            self._fresh = np.ones(N, dtype=bool)
            # contact state machine
            self.events: list[list[DetectedEvent]] = [[] for _ in range(N)]
            self._state = np.zeros(N, dtype=np.int64)
            self._u = np.zeros((N, d))
            self._peak = np.zeros(N)
            self._below = np.zeros(N, dtype=np.int64)
            self._bounce_until = np.full(N, -1, dtype=np.int64)
            self._released = np.zeros(N, dtype=bool)
            self._pending_until = np.full(N, -1, dtype=np.int64)
            self._recontact = np.full(N, math.inf)
            self._holdoff_until = np.full(N, -1, dtype=np.int64)
            # residual (CUSUM) test
            self._block = np.zeros((N, m, m + d))
            self._var = np.zeros((N, d))
            self._cusum = np.zeros(N)
            self._samples = np.zeros(N, dtype=np.int64)
            self.detector_skipped = np.zeros(N, dtype=np.int64)
            self._capped = np.zeros(N, dtype=bool)
            self._reset_detector(np.arange(N))
            return
        envs = np.asarray(envs, dtype=np.intp)
        self._k[envs] = -1
        for a in (self.n_samples, self.n_skipped, self._nhist, self._seg):
            a[envs] = 0
        for a in (self._last, self._hist, self._p_ref, self._g, self._z):
            a[envs] = 0.0
        self._offset[envs] = 0.0
        self._offset[envs, 0] = 1.0
        self._fresh[envs] = True
        for i in envs:
            self.events[i] = []
        self._state[envs] = NO_EVENT
        self._u[envs] = 0.0
        self._peak[envs] = 0.0
        self._below[envs] = 0
        self._bounce_until[envs] = -1
        self._released[envs] = False
        self._pending_until[envs] = -1
        self._recontact[envs] = math.inf
        self._holdoff_until[envs] = -1
        self._reset_detector(envs)

    def _reset_detector(self, envs: np.ndarray) -> None:
        m = self.m
        self._block[envs] = 0.0
        self._block[envs, :, :m] = np.eye(m) * self._cfg.p_initial
        self._var[envs] = max(self._det_noise_floor, 1e-300)
        self._cusum[envs] = 0.0
        self._samples[envs] = 0
        self.detector_skipped[envs] = 0
        self._capped[envs] = False

    @property
    def time(self) -> np.ndarray:
        """Time (s) of each copy's latest sample, sample 0 at t = 0."""
        return self._k * self.dt

    @property
    def p_ref(self) -> np.ndarray:
        """Each copy's reference position (N, d) m (a copy)."""
        return self._p_ref.copy()

    @property
    def weight_sum(self) -> np.ndarray:
        """Σ w of each copy's sums (N,)."""
        return self._g[:, 0, 0].copy()

    # ----------------------------------------------------------------- update
    def update(
        self, position: np.ndarray, force: np.ndarray, active: np.ndarray | None = None
    ) -> np.ndarray:
        """One sample per copy: positions (N, d) m and forces (N, d) N on the environment;
        ``active`` (N,) bool: only these copies take a sample (default all; the others' rows
        are ignored). Returns (N,) int: 1 contact, -1 separation detected at this sample, else
        0. Wrong shapes raise ValueError before any state changes; bad samples are skipped and
        counted as by the single estimator."""
        N, d, m = self.n, self.dim, self.m
        mz = m + d
        pos = np.asarray(position, dtype=np.float64)
        frc = np.asarray(force, dtype=np.float64)
        if pos.shape != (N, d) or frc.shape != (N, d):
            raise ValueError(
                f"position and force must have shape ({N}, {d}), got {pos.shape}, {frc.shape}"
            )
        act = np.ones(N, dtype=bool) if active is None else np.asarray(active, dtype=bool)
        if act.shape != (N,):
            raise ValueError(f"active must have shape ({N},), got {act.shape}")
        out = np.zeros(N, dtype=np.int64)
        t = self.template
        self._k[act] += 1
        nhist = self._nhist.copy()
        with np.errstate(invalid="ignore", over="ignore"):
            ok = act & np.all(np.abs(pos) <= t.max_position, axis=1)
            ok &= np.all(np.abs(frc) <= t.max_force, axis=1)
            step = pos - self._last
            ok &= (nhist == 0) | (np.sum(step * step, axis=1) <= t._max_step2)
        skip = act & ~ok
        self.n_skipped[skip] += 1
        self._nhist[skip] = 0
        a = np.flatnonzero(ok)
        if a.size == 0:
            return out
        self._last[a] = pos[a]
        h = self._hist
        h[a, 1:] = h[a, :-1]
        h[a, 0, :d] = pos[a]
        h[a, 0, d : 2 * d] = frc[a]
        self.n_samples[a] += 1
        before = nhist[a]
        start = a[before == 0]
        h[start, 0, 2 * d :] = frc[start] * (1.0 / t.soft_finger_stiffness)
        self._nhist[start] = 1
        cont = a[before >= 1]
        al, b0, b1 = self._finger
        hc = h[cont]
        h[cont, 0, 2 * d :] = (b0 * hc[:, 0, d : 2 * d] + b1 * hc[:, 1, d : 2 * d]) + al * hc[
            :, 1, 2 * d :
        ]
        self._nhist[cont] = 2
        full = cont[before[before >= 1] == 2]
        if full.size == 0:
            return out
        zx = h[full].reshape(full.size, -1) @ self._map_t
        if self.detect:
            ev = self._force_test(full, zx[:, m:mz])
            hit = ev != NO_EVENT
            self._clear_sums(full[hit])
            out[full[hit]] = ev[hit]
            full, zx = full[~hit], zx[~hit]
        keep = ~(self._k[full] < self._holdoff_until[full])
        full, zx = full[keep], zx[keep]
        if full.size == 0:
            return out
        fresh = self._fresh[full]
        if fresh.any():
            fr = full[fresh]
            self._fresh[fr] = False
            pv = h[fr, :, :d] + h[fr, :, 2 * d :]
            self._set_reference(fr, 0.25 * pv[:, 0] + 0.5 * pv[:, 1] + 0.25 * pv[:, 2])
        zx[:, :mz] += self._offset[full]
        z = zx[:, :mz]
        self._z[full] = z
        dpr = zx[:, mz:]
        dist = np.sqrt(_dot(dpr, dpr))
        decay = np.maximum(
            np.minimum(dist / t.halving_distance, t._max_distance_decay), t._time_decay
        )
        lam = 2.0**-decay
        if self.detect:
            ddecay = np.maximum(dist / t._det_halving_distance, t._det_time_decay)
            alarm = self._detector_step(full, z[:, :m], z[:, m:], 2.0**-ddecay)
            hit = np.zeros(full.size, dtype=bool)
            for j in np.flatnonzero(alarm != NO_EVENT):
                i = int(full[j])
                g = self._g[i]
                mean = g[0, m:] / g[0, 0] if g[0, 0] > 0.0 else None
                event = self._contacts(i).alarm(int(self._k[i]), int(alarm[j]), z[j, m:], mean)
                if event != NO_EVENT:
                    self._clear_sums(np.array([i]))
                    out[i] = event
                    hit[j] = True
            full, z, lam = full[~hit], z[~hit], lam[~hit]
        g = self._g[full]
        g *= lam[:, None, None]
        g += z[:, :, None] * z[:, None, :]
        self._g[full] = g
        self._seg[full] += 1
        due = (self._seg[full] & 15) == 0
        if due.any():
            sel, zs = full[due], z[due]
            self._follow(sel, self._g[sel, 0, m:])
            for j in np.flatnonzero(np.max(np.abs(zs[:, 1 : 1 + d]), axis=1) > _RECENTRE_LIMIT):
                self._recentre(int(sel[j]), zs[j, 1 : 1 + d] * LENGTH_SCALE)
        return out

    def _clear_sums(self, envs: np.ndarray) -> None:
        self._g[envs] = 0.0
        self._seg[envs] = 0
        self._fresh[envs] = True

    def _set_reference(self, envs: np.ndarray, p_ref: np.ndarray) -> None:
        self._p_ref[envs] = p_ref
        self._offset[envs, 1 : 1 + self.dim] = -p_ref / LENGTH_SCALE

    def _recentre(self, i: int, shift: np.ndarray) -> None:
        """Copy ``i``: move p_ref by ``shift`` (m), the sums and the RLS model with it."""
        m, d = self.m, self.dim
        recentre(self._g[i], d, shift)
        change_basis(self._block[i], m, recentre_map(m, d, -shift))
        self._set_reference(np.array([i]), (self._p_ref[i] + shift)[None])

    # ------------------------------------------------------- residual (CUSUM) test
    def _detector_step(
        self, sel: np.ndarray, x: np.ndarray, y: np.ndarray, lam: np.ndarray
    ) -> np.ndarray:
        """:meth:`.detector.DiscontinuityDetector.step` for copies ``sel``; alarms (E,)."""
        cfg, m, d = self._cfg, self.m, self.dim
        block = self._block[sel]
        out = np.einsum("ei,eij->ej", x, block)
        px, yhat = out[:, :m], out[:, m:]
        e = y - yhat
        r = _dot(x, px)
        alarm = np.zeros(sel.size, dtype=np.int64)
        with np.errstate(invalid="ignore", over="ignore"):
            good = np.isfinite(r + _dot(e, e))
        self.detector_skipped[sel[~good]] += 1
        if not good.all():
            sel, x, y, lam, block, px, yhat, e, r = (
                v[good] for v in (sel, x, y, lam, block, px, yhat, e, r)
            )
            alarm_idx = np.flatnonzero(good)
        else:
            alarm_idx = None
        neg = ~(r >= 0.0)
        if neg.any():
            block[neg, :, :m] = np.eye(m) * cfg.p_initial
            px[neg] = cfg.p_initial * x[neg]
            r[neg] = _dot(x[neg], px[neg])
        rr = 1.0 + r
        self._samples[sel] += 1
        n = self._samples[sel]
        var = self._var[sel]
        e2 = e * e
        armed = n > cfg.arm_samples
        ev = np.zeros(sel.size, dtype=np.int64)
        if armed.any():
            zst = np.sum(e2[armed] / var[armed], axis=1) / (rr[armed] * d)
            g = self._cusum[sel[armed]] + zst - cfg.drift
            cus = np.where(g > 0.0, g, 0.0)
            self._cusum[sel[armed]] = cus
            loud = cus > cfg.threshold
            big = _dot(y[armed], y[armed]) > _dot(yhat[armed], yhat[armed])
            ev[armed] = np.where(loud, np.where(big, CONTACT, SEPARATION), NO_EVENT)
            cv = cfg.variance_forgetting
            cap = (cfg.clip * rr[armed])[:, None]
            va = var[armed]
            var[armed] = np.maximum(
                cv * va + (1.0 - cv) * np.minimum(e2[armed], cap * va) / rr[armed, None],
                self._det_noise_floor,
            )
        arming = ~armed
        if arming.any():
            cv = (1.0 - 1.0 / n[arming])[:, None]
            var[arming] = np.maximum(
                cv * var[arming] + (1.0 - cv) * e2[arming] / rr[arming, None],
                self._det_noise_floor,
            )
        self._var[sel] = var
        due = (n & 15) == 0
        if due.any():
            pm = block[due, :, :m]
            pm = (pm + _tr(pm)) * 0.5
            block[due, :, :m] = pm
            self._capped[sel[due]] = np.trace(pm, axis1=1, axis2=2) > cfg.p_cap
        lam = np.where(
            self._capped[sel] | ~(lam <= 1.0), 1.0, np.maximum(lam, 0.5**_MAX_DETECTOR_DECAY)
        )
        inv = 1.0 / (lam + r)
        w = np.concatenate((-px, e), axis=1) * inv[:, None]
        block += px[:, :, None] * w[:, None, :]
        scaled = lam != 1.0
        block[scaled, :, :m] *= (1.0 / lam[scaled])[:, None, None]
        self._block[sel] = block
        if alarm_idx is None:
            return ev
        alarm[alarm_idx] = ev
        return alarm

    # ------------------------------------------------------ contact state machine
    def _force_test(self, sel: np.ndarray, y: np.ndarray) -> np.ndarray:
        """:meth:`.detector.ContactStateMachine.force_test` for copies ``sel``: events (E,)."""
        cfg = self._cfg
        k = self._k[sel]
        out = np.zeros(sel.size, dtype=np.int64)
        pend = (k < self._pending_until[sel]) & (_dot(y, y) > self._contact_force**2)
        state = self._state[sel]
        fn = _dot(self._u[sel], y)
        inc = ~pend & (state == CONTACT)
        up = inc & (fn > self._peak[sel])
        self._peak[sel[up]] = fn[up]
        low = inc & (fn < cfg.release_force)
        self._below[sel[low]] += 1
        self._below[sel[inc & ~low]] = 0
        sep = low & (self._below[sel] >= cfg.release_samples)
        bounce = ~pend & (state == SEPARATION) & (k < self._bounce_until[sel])
        rel = bounce & (fn < cfg.release_force)
        recon = bounce & ~rel & self._released[sel] & (fn > self._recontact[sel])
        self._released[sel[rel]] = True
        for j in np.flatnonzero(pend | sep | recon):
            kind = SEPARATION if sep[j] else CONTACT
            i = int(sel[j])
            out[j] = self._contacts(i)._accept(int(self._k[i]), kind, y[j])
        return out

    def _follow(self, sel: np.ndarray, mean_force: np.ndarray) -> None:
        nf = np.sqrt(_dot(mean_force, mean_force))
        go = (self._state[sel] == CONTACT) & (nf > 0.0)
        self._u[sel[go]] = mean_force[go] * (1.0 / nf[go])[:, None]

    def _contacts(self, i: int) -> _CopyContacts:
        return _CopyContacts(self, i)

    # ---------------------------------------------------------------- outputs
    def _fit(self, sel: np.ndarray) -> dict[str, np.ndarray]:
        """:func:`.rls.solve_sums` for copies ``sel``: ``valid`` (E,) and the fit's arrays."""
        d, m = self.dim, self.m
        t = self.template
        e = sel.size
        g = self._g[sel]
        w = g[:, 0, 0]
        fit = {
            "valid": np.zeros(e, dtype=bool),
            "stiffness": np.zeros((e, d, d)),
            "residual": np.zeros((e, d, d)),
            "p_matrix": np.zeros((e, d, d)),
            "weight_sum": w,
            "mean_force": np.zeros((e, d)),
            "mean_velocity": np.zeros((e, d)),
        }
        good = np.all(np.isfinite(g.reshape(e, -1)), axis=1) & (w > 0.0)
        fit["mean_force"][w > 0.0] = g[w > 0.0, 0, m:] / w[w > 0.0, None]
        r = g[:, :m, :m]
        diag = np.diagonal(r, axis1=1, axis2=2)
        good &= np.all(diag > 0.0, axis=1)
        idx = np.flatnonzero(good)
        if idx.size == 0:
            return fit
        r, diag, gg, ww = r[idx], diag[idx], g[idx], w[idx]
        s = 1.0 / np.sqrt(diag)
        rs = r * s[:, :, None] * s[:, None, :]
        ev = np.linalg.eigvalsh(rs)
        with np.errstate(divide="ignore", invalid="ignore"):
            rcond = np.where(ev[:, -1] > 0.0, ev[:, 0] / ev[:, -1], 0.0)
        ok = rcond > 1e-13
        if t.dof_correction:
            ok &= ww > m + 1.0
        idx, r, s, rs, gg, ww = (v[ok] for v in (idx, r, s, rs, gg, ww))
        if idx.size == 0:
            return fit
        q = gg[:, :m, m:]
        rhs = np.concatenate([q * s[:, :, None], np.zeros((idx.size, m, d))], axis=2)
        rhs[:, 1 : 1 + d, d:] = np.eye(d) * (s[:, 1 : 1 + d, None] / LENGTH_SCALE)
        sol = np.linalg.solve(rs, rhs) * s[:, :, None]
        theta = sol[:, :, :d]
        p_mat = sol[:, 1 : 1 + d, d:] / LENGTH_SCALE
        p_mat = 0.5 * (p_mat + _tr(p_mat))
        resid = gg[:, m:, m:] - _tr(q) @ theta
        dof = ww / (ww - m) if t.dof_correction else np.ones_like(ww)
        resid = (0.5 * dof)[:, None, None] * (resid + _tr(resid)) + (ww * t.noise_floor)[
            :, None, None
        ] * np.eye(d)
        k = _tr(theta[:, 1 : 1 + d]) / LENGTH_SCALE
        fine = np.all(np.isfinite(sol.reshape(idx.size, -1)), axis=1)
        fine &= np.all(np.isfinite(resid.reshape(idx.size, -1)), axis=1)
        both = np.zeros((idx.size, d), dtype=bool)
        both[fine] = (np.linalg.eigvalsh(p_mat[fine]) > 0.0) & (
            np.linalg.eigvalsh(resid[fine]) > 0.0
        )
        fine &= np.all(both, axis=1)
        idx = idx[fine]
        fit["valid"][idx] = True
        fit["stiffness"][idx] = k[fine]
        fit["residual"][idx] = resid[fine]
        fit["p_matrix"][idx] = p_mat[fine]
        fit["mean_velocity"][idx] = gg[fine, 0, 1 + d : 1 + 2 * d] / ww[fine, None] * VELOCITY_SCALE
        return fit

    def surface(self, envs: np.ndarray | None = None) -> BatchedSurfaceEstimate:
        """:meth:`.perception.ImpedancePerception.surface` of every copy (or of copies
        ``envs``; the others get the invalid estimate); never raises."""
        N, d, m = self.n, self.dim, self.m
        t = self.template
        out = BatchedSurfaceEstimate.invalid(N, d)
        sel = np.arange(N) if envs is None else np.asarray(envs, dtype=np.intp)
        sel = sel[self._seg[sel] >= 1]
        if sel.size == 0:
            return out
        fit = self._fit(sel)
        y_now = self._z[sel, m:]
        cf2 = t.contact_force**2
        go = fit["valid"] & (_dot(fit["mean_force"], fit["mean_force"]) > cf2)
        go &= _dot(y_now, y_now) > cf2
        if not go.any():
            return out
        sel, y_now = sel[go], y_now[go]
        fit = {key: v[go] for key, v in fit.items()}
        res = search_surfaces(
            fit["stiffness"], fit["p_matrix"], fit["residual"], t.grid, t.iterations
        )
        # orientation (SearchResult.oriented; the flip of t leaves V_L's diagonal unchanged)
        # and the correlation of the residuals (SearchResult.calibrated)
        n, tan, gam, v = res.normal, res.tangent, res.gamma, res.v_l
        mf, mv = fit["mean_force"], fit["mean_velocity"]
        flip_n = _dot(n, mf) > 0.0
        n = np.where(flip_n[:, None], -n, n)
        tan = np.where(flip_n[:, None], -tan, tan)
        vt = _dot(tan, mv)
        usable = (np.abs(vt) > 1e-3 * np.sqrt(_dot(mv, mv))) & (vt != 0.0)
        flip = np.where(usable, vt > 0.0, gam < 0.0)
        tan = np.where(flip[:, None], -tan, tan)
        gam = np.where(flip, -gam, gam)
        c = self.correlation
        kappa = res.kappa
        with np.errstate(divide="ignore", invalid="ignore"):
            kb = np.sqrt((c + res.distance) * v[:, 0, 0])
            nz = kappa != 0.0
            mu = np.where(nz, gam / np.where(nz, kappa, 1.0), 0.0)
            mub = np.where(nz, np.sqrt((c + res.distance) * v[:, 1, 1]) / np.abs(kappa), np.inf)
            s_n = np.einsum("ei,eij,ej->e", n, fit["residual"], n)
            sigma_n = np.sqrt(np.maximum(s_n / fit["weight_sum"], 0.0))
        fn_mean = -_dot(n, mf)
        h = self._hist[sel]
        rate = (h[:, 0, d : 2 * d] - h[:, 2, d : 2 * d]) * (0.5 / self.dt)
        fn_now = -_dot(n, y_now) - np.maximum(_dot(n, rate), 0.0) * t._lag
        numbers = np.concatenate(
            [np.stack([kappa, kb, mu, mub, res.distance], axis=1), n, tan], axis=1
        )
        finite = res.ok & np.all(np.isfinite(numbers), axis=1)
        in_contact = (
            finite
            & (res.gate / c > 1.0)
            & (fn_mean > np.maximum(t.contact_force, t.force_significance * sigma_n))
            & (fn_now > t.contact_force)
        )
        valid = in_contact & (kappa > kb) & (self._seg[sel] >= t._min_segment_samples)
        idx, j = sel[finite], finite
        out.normal[idx] = n[j]
        out.tangent[idx] = tan[j]
        out.stiffness[idx] = kappa[j]
        out.stiffness_bound[idx] = kb[j]
        out.friction[idx] = mu[j]
        out.friction_bound[idx] = mub[j]
        out.in_contact[idx] = in_contact[j]
        out.valid[idx] = valid[j]
        out.criterion[idx] = res.criterion[j]
        out.distance[idx] = res.distance[j]
        out.gate[idx] = res.gate[j]
        return out


def _row(name: str) -> property:
    """Attribute of a per-copy view: row ``i`` of the owner's array ``name`` (read/write)."""

    def get(view: _CopyContacts) -> Any:
        return getattr(view._owner, name)[view._i]

    def put(view: _CopyContacts, value: Any) -> None:
        getattr(view._owner, name)[view._i] = value

    return property(get, put)


class _CopyDetector:
    """The residual test of copy ``i`` as the state machine sees it (``reset`` only)."""

    def __init__(self, owner: BatchedImpedancePerception, i: int) -> None:
        self._owner, self._i = owner, i
        self.d = owner.dim

    def reset(self) -> None:
        self._owner._reset_detector(np.array([self._i]))


class _CopyContacts(ContactStateMachine):
    """Copy ``i`` of a batched estimator's contact state machine: the single class's methods
    (``alarm``, ``_accept``) running on rows of the stacked arrays. Its state lives in the
    owner, so the base initialiser (which allocates state) is not run."""

    state = _row("_state")
    _u = _row("_u")
    _peak = _row("_peak")
    _below = _row("_below")
    _bounce_until = _row("_bounce_until")
    _released = _row("_released")
    _pending_until = _row("_pending_until")
    _recontact_force = _row("_recontact")
    _holdoff_until = _row("_holdoff_until")

    def __init__(self, owner: BatchedImpedancePerception, i: int) -> None:
        self._owner, self._i = owner, i
        self.config = owner._cfg
        self.dt = owner.dt
        self.contact_force = owner._contact_force
        self.holdoff_samples = owner._holdoff_samples
        self.ring = owner._ring
        self._bounce_samples = owner._bounce_samples
        self.events = owner.events[i]
        self.cusum = _CopyDetector(owner, i)
