"""Online closed-loop identification of the hand's impedance with a known excitation force.

Setting (SI units). An admittance-controlled handle ``M_r ẍ + D_r ẋ = u + u_robot`` is held by a
human whose force on the handle is ``u = M (ẍ_d − ẍ) + D (ẋ_d − ẋ) + K (x_d − x) + n`` (``x_d``
latent and slow, ``n`` the human's motor noise). The robot force contains a known zero-mean
excitation ``e`` (e.g. a multisine in a band above the intention's time scale). Because ``n``
moves the handle through the closed loop, ``x, ẋ, ẍ`` are correlated with ``n`` and a plain
regression of ``u`` on them returns the robot's admittance (``−M_r, −D_r``), not the hand. ``e``
is independent of ``n`` and of ``x_d``; it is the instrument.

Method: instrumental variables (two-stage least squares / GMM) on band-passed signals.

1. Every signal (``ẍ, ẋ, x, u, e``) passes the same causal band-pass ``F`` (4th-order
   Butterworth high-pass at ``0.75 band[0]`` and, when it fits below Nyquist, 2nd-order
   Butterworth low-pass at ``2 band[1]``). ``F`` is linear and time-invariant, so
   ``F u = −M F ẍ − D F ẋ − K F x + ε`` still holds, while the slow intention terms
   (``M ẍ_d + D ẋ_d + K x_d``, unknown) are suppressed in ``ε``.
2. Instruments ``z``: the band-passed excitation and ``n_instruments − 1`` successive
   first-order low-passes of it at ``band[0]`` (in the band these act as integrators, so
   ``z`` spans the shapes of the closed-loop responses ẍ ∝ e, ẋ ∝ ∫e, x ∝ ∬e), for every axis:
   ``n_instruments · dim`` instruments, crossing axes so that off-diagonals are identified.
3. Moments ``E[z ⊗ ε(θ)] = 0`` with ``θ = [vech M, vech D, vech K]`` (symmetric matrices),
   solved by two-stage least squares (weight ``(Σ z zᵀ)⁻¹ ⊗ I``). Only sums of outer products
   are kept: O(1) work and memory per sample, independent of the stream length.
4. Standard errors: the sandwich ``H⁻¹ Aᵀ W S W A H⁻¹`` with the long-run covariance ``S`` of
   the moments from non-overlapping batch means of ``block_time`` seconds (the residuals are
   coloured: low-pass motor noise, filtered), scaled by ``b / (b − 1)`` for ``b`` effective
   blocks. The per-block moment is linear in the block's sums ``Y_b = Σ y zᵀ``, so ``S`` is
   evaluated for any ``θ`` from ``Σ vec(Y_b) vec(Y_b)ᵀ``: it needs no stored history.

Periodic task (``period``): a desired path repeated with a known period P makes the intention
force periodic, with harmonics inside the band that no finite record averages out. Every
signal is then differenced over P, ``s(t) − s(t − P)`` (step 0, before ``F``): linear and
time-invariant, so the hand equation still holds (also with a P-periodic impedance), the
periodic force cancels, and an excitation whose lines lie midway between the harmonics
(``excitation["period"]`` of the env) doubles. The differenced noise is correlated at lag P,
so the batch means use blocks that tile P and add the cross products of blocks one period
apart to ``S``.

Misspecification (``misfit_scale``): with more moments than parameters, the 2SLS residual of
the whitened moments has, under the model, the expected squared norm ``tr(M S_w)`` (``M`` the
projector off the fitted directions, ``S_w`` the whitened ``S``). Its ratio ``R`` to that value
measures how much the moments disagree; the covariance is multiplied by ``max(1, R)``, so that
a model that does not explain the data (e.g. a frequency-dependent apparent impedance) reports
wider errors rather than confident ones.

Forgetting (``forgetting_time``): the block sums decay by ``exp(−block_time /
forgetting_time)`` per closed block (their squares for ``S``), giving a slowly forgetting
average of a time-varying impedance; ``None`` gives the time average of the whole stream.

Sample screening: a sample with a non-finite entry or an entry beyond ``limits`` (defaults:
``|x| ≤ 10 m``, ``|ẋ| ≤ 10 m/s``, ``|ẍ| ≤ 1e3 m/s²``, ``|u| ≤ 1e3 N``, ``|e| ≤ 1e3 N``) is
rejected and counted; the filters are fed the last accepted sample instead. A run of rejected
samples longer than ``bridge_time`` is a gap: the ``settle_time`` seconds after it (filter
transients) are filtered but not accumulated. The first accepted sample initialises the filters
at their steady state and starts the same settling.

Validity: ``valid`` is True only when the moments are identified (excitation present, ``Σ z zᵀ``
and ``H`` well conditioned), at least ``min_blocks`` effective blocks were seen and the relative
standard error of every diagonal entry of M, D and K is at most ``max_relative_se``. Otherwise
the estimate is the documented vague ``prior`` with its wide standard errors, never the
(possibly weak-instrument) data value.

Signs: ``u`` is the force the human applies TO the handle (positive accelerates the handle in
+x); ``excitation`` is the known robot force on the handle (N). The returned M, D, K are the
hand's, as in ``u = M (ẍ_d − ẍ) + D (ẋ_d − ẋ) + K (x_d − x)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.signal import butter, sosfilt, sosfilt_zi

from impenv.estimators._validation import (
    as_batch,
    as_vector,
    check_int,
    check_interval,
    check_limits,
    check_matrix,
    check_nonnegative,
    check_optional_range,
    check_positive,
    check_range,
    within_limits,
)

__all__ = ["DEFAULT_LIMITS", "HandImpedance", "HandImpedanceIdentifier", "vech_indices"]

#: Screening thresholds (absolute value per entry): x m, ẋ m/s, ẍ m/s², u N, excitation N.
DEFAULT_LIMITS = (10.0, 10.0, 1.0e3, 1.0e3, 1.0e3)
_SETTLE_TOLERANCE = 1e-2  # default settle time: slowest filter mode decays to this fraction
_MAX_CONDITION = 1e12  # scaled condition number above which the moments count as unidentified
_CHUNK = 256  # single-sample updates buffered before they are processed together
_LOOP_ROWS = 48  # fewer rows are filtered by a state-space loop, more by scipy's sosfilt
_HP_ORDER = 4  # high-pass order: suppresses the slow intention terms (K x_d, ...) in the band
_HP_RATIO = 0.75  # high-pass corner / band[0]
MAX_PERIOD = 120.0  # s, longest task period (bounds the ring buffer of the comb)


def _divisor_near(n: int, target: int, least: int) -> int:
    """The divisor of ``n`` (samples per period) nearest to ``target`` in ratio, at least
    ``least`` (so that whole blocks tile a period)."""
    divs = [k for k in range(max(1, least), n + 1) if n % k == 0]
    return min(divs, key=lambda k: abs(math.log(k / target)))


def vech_indices(dim: int) -> list[tuple[int, int]]:
    """Matrix entries ``(i, j)``, ``i <= j``, in the order of one block of the parameter vector
    (upper triangle, row by row)."""
    return [(i, j) for i in range(dim) for j in range(i, dim)]


@dataclass(frozen=True)
class HandImpedance:
    """Identified hand impedance (SI units) with its uncertainty.

    ``covariance`` is the joint covariance of ``θ = [vech M, vech D, vech K]``, each block the
    upper triangle row by row (:func:`vech_indices`: for dim 2, (0,0), (0,1), (1,1)); ``*_se``
    are the square roots of its diagonal laid out as (dim, dim) symmetric matrices.
    ``n_samples``: samples accumulated; ``n_rejected``: samples skipped by the screening;
    ``n_blocks``: effective number of ``block_time`` batches behind the standard errors.
    ``valid`` False: not (enough) excitation, the values are the identifier's vague prior.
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

    @property
    def vector(self) -> np.ndarray:
        """``θ = [vech M, vech D, vech K]`` in the order of ``covariance``."""
        idx = vech_indices(self.mass.shape[0])
        mats = (self.mass, self.damping, self.stiffness)
        return np.array([m[i, j] for m in mats for i, j in idx])


class HandImpedanceIdentifier:
    """Recursive instrumental-variable identifier of the hand's M, D, K (see the module doc).

    Parameters (SI units):
        dim: Cartesian axes, 1..6.
        dt: sample period (s), finite > 0.
        band: excitation band (Hz), ``0 < band[0] < band[1] < 0.5 / dt``.
        forgetting_time: time constant (s) of the exponential forgetting, ``None`` for none;
            at least ``4 block_time``.
        block_time: batch-means block (s) for the standard errors, ``>= 0.5 / band[0]`` and
            ``>= 4 dt``.
        n_instruments: instrument signals per axis, 3..8.
        min_blocks: effective blocks needed before ``valid`` can be True, >= 2.
        max_relative_se: largest relative standard error of a diagonal entry of M, D, K for
            ``valid``, finite > 0.
        settle_time: seconds not accumulated after start and after a long gap (s >= 0);
            ``None``: until the slowest filter mode has decayed to 1 %.
        bridge_time: longest run of rejected samples (s) bridged by holding the last accepted
            sample without a new settling period, finite >= 0.
        prior: (mass, damping, stiffness) returned while not valid: scalars (× identity),
            (dim,) diagonals or (dim, dim) symmetric matrices; default a typical human arm.
        prior_relative_se: standard error of the prior relative to its diagonal entries
            (off-diagonal (i, j): relative to ``sqrt(p_ii p_jj)``), finite > 0.
        limits: screening thresholds (x, ẋ, ẍ, u, e), see :data:`DEFAULT_LIMITS`.
        period: period (s) of a repeated task (the human's desired path), ``None``: not
            periodic. Every signal is then differenced over one period (rounded to whole
            samples, ``4 block_time <= period <= MAX_PERIOD``) before the band-pass, which
            cancels the periodic intention force; the settling periods grow by one period,
            ``block_time`` becomes the nearest block that tiles the period, and the batch
            means include the covariance of blocks one period apart.
        misfit_scale: multiply the covariance by ``max(1, R)``, ``R`` the over-identification
            misfit ratio (module doc): errors that grow when the moments disagree, i.e. when
            the constant M, D, K model does not explain the data.
    """

    def __init__(
        self,
        dim: int = 2,
        dt: float = 1e-3,
        *,
        band: tuple[float, float] = (2.0, 15.0),
        forgetting_time: float | None = None,
        block_time: float = 0.5,
        n_instruments: int = 4,
        min_blocks: int = 8,
        max_relative_se: float = 0.5,
        settle_time: float | None = None,
        bridge_time: float = 0.005,
        prior: tuple[Any, Any, Any] = (1.5, 30.0, 400.0),
        prior_relative_se: float = 1.0,
        limits: Sequence[float] = DEFAULT_LIMITS,
        period: float | None = None,
        misfit_scale: bool = True,
    ) -> None:
        self.dim = check_int("dim", dim, 1, 6)
        self.dt = check_positive("dt", dt, unit="s")
        nyquist = 0.5 / self.dt
        lo, hi = self.band = check_interval(
            "band", band, 0.0, nyquist, unit="Hz", note="the Nyquist frequency 0.5 / dt"
        )
        least = max(0.5 / lo, 4.0 * self.dt)
        self.block_time = check_range(
            "block_time", block_time, least, unit="s", note="max(0.5 / band[0], 4 dt)"
        )
        self.forgetting_time = check_optional_range(
            "forgetting_time", forgetting_time, 4.0 * self.block_time, unit="s", note="4 block_time"
        )
        self.n_instruments = check_int("n_instruments", n_instruments, 3, 8)
        self.min_blocks = check_int("min_blocks", min_blocks, 2)
        self.max_relative_se = check_positive("max_relative_se", max_relative_se)
        self.prior_relative_se = check_positive("prior_relative_se", prior_relative_se)
        if len(prior) != 3:
            raise ValueError("prior must be (mass, damping, stiffness)")
        self.prior = tuple(
            check_matrix(f"prior {n}", v, self.dim)
            for n, v in zip(("mass", "damping", "stiffness"), prior, strict=True)
        )
        lim = check_limits("limits", limits, ("x", "ẋ", "ẍ", "u", "e"))
        self.limits = tuple(float(v) for v in lim)
        self.misfit_scale = bool(misfit_scale)
        per = check_optional_range(
            "period", period, 4.0 * self.block_time, MAX_PERIOD, unit="s", note="4 block_time"
        )
        self._n_period = 0 if per is None else round(per / self.dt)
        self.period = None if per is None else self._n_period * self.dt
        d = self.dim
        # input row order: ẍ, ẋ, x, u, e (so that the filtered y = [ẍ, ẋ, x, u] is a prefix)
        self._lim_row = np.repeat(lim[[2, 1, 0, 3, 4]], d)

        fs = 1.0 / self.dt
        hp = butter(_HP_ORDER, _HP_RATIO * lo, "highpass", fs=fs, output="sos")
        sections = [hp]
        if 2.0 * hi < 0.9 * nyquist:
            sections.append(butter(2, 2.0 * hi, "lowpass", fs=fs, output="sos"))
        self._bp = np.vstack(sections)
        self._bp_zi = sosfilt_zi(self._bp)  # (sections, 2) unit-step steady state
        self._lp = butter(1, lo, "lowpass", fs=fs, output="sos")
        settle = check_optional_range("settle_time", settle_time, 0.0, unit="s")
        if settle is None:
            radius = max(
                float(np.max(np.abs(np.roots(s[3:])))) for s in np.vstack([self._bp, self._lp])
            )
            n_settle = math.ceil(math.log(_SETTLE_TOLERANCE) / math.log(radius))
        else:
            n_settle = round(settle / self.dt)
        self._n_bridge = round(check_nonnegative("bridge_time", bridge_time, unit="s") / self.dt)
        self.bridge_time = self._n_bridge * self.dt
        self._n_settle = int(n_settle) + self._n_period
        self.settle_time = self._n_settle * self.dt
        self._block = max(1, round(self.block_time / self.dt))
        self._lag = 0  # blocks per period: differenced moments are correlated at this lag
        if self._n_period:
            self._block = _divisor_near(self._n_period, self._block, round(least / self.dt))
            self.block_time = self._block * self.dt
            self._lag = self._n_period // self._block
        self._decay = (
            1.0
            if self.forgetting_time is None
            else math.exp(-self._block * self.dt / self.forgetting_time)
        )
        nz = self.n_instruments * d
        ny = 4 * d
        self._nz, self._ny = nz, ny
        # θ -> vec([M, D, K, I]) (column-major), affine: P θ + c
        idx = vech_indices(d)
        self._p = 3 * len(idx)
        P = np.zeros((ny * d, self._p))
        for m in range(3):
            for q, (i, j) in enumerate(idx):
                P[(m * d + j) * d + i, m * len(idx) + q] = 1.0
                P[(m * d + i) * d + j, m * len(idx) + q] = 1.0
        c = np.zeros(ny * d)
        for i in range(d):
            c[(3 * d + i) * d + i] = 1.0
        self._P, self._c = P, c
        self._gq = np.stack([P[:, q].reshape(ny, d).T for q in range(self._p)])  # (p, d, ny)
        self.reset()
        self._build_state_space()
        self.reset()

    # --- state ------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget every sample: filters, sums, counters."""
        d, nz, ny = self.dim, self._nz, self._ny
        self.n_samples = 0
        self.n_rejected = 0
        self._started = False  # classification: a sample has been accepted
        self._since = 0  # classification: samples since the last start / long-gap event
        self._gap = 0  # classification: consecutive rejected samples just seen
        self._pending: list[np.ndarray] = []
        self._pending_flags: list[tuple[bool, bool]] = []
        self._filter_on = False
        self._zi = np.zeros((len(self._bp), 2, 5 * d))
        self._zi_lp = np.zeros((self.n_instruments - 1, 1, 2, d))
        self._hist = np.zeros((self._n_period, 5 * d))  # ring buffer of the last period
        self._hist_pos = 0
        self._last_valid = np.zeros(5 * d)
        self._k = 0  # samples fed to the filters
        self._cur_y = np.zeros((ny, nz))
        self._cur_z = np.zeros((nz, nz))
        self._cur_n = 0
        self._tot_y = np.zeros((ny, nz))
        self._tot_z = np.zeros((nz, nz))
        self._q = np.zeros((ny * nz, ny * nz))
        self._q_lag = np.zeros((ny * nz, ny * nz))  # Σ vec(Y_b) vec(Y_{b−lag})ᵀ
        self._recent = np.zeros((self._lag, ny * nz))  # ring of the last `lag` block vecs
        self._n_closed = 0
        self._w1 = 0.0  # Σ decayed block weights (used fraction of a block)
        self._w2 = 0.0  # Σ squared
        self._cache: tuple[tuple[int, int, int], HandImpedance] | None = None

    # --- input --------------------------------------------------------------------------------
    _SIGNALS = ("xddot", "xdot", "x", "u", "excitation")  # the input row order

    def update(self, x: Any, xdot: Any, xddot: Any, u: Any, excitation: Any) -> bool:
        """Add one sample ((dim,) each: m, m/s, m/s², N, N); True if it is accumulated (False:
        rejected by the screening, or within a settling period)."""
        values = (xddot, xdot, x, u, excitation)
        try:
            row = np.array(values)
        except (TypeError, ValueError):
            row = None
        if row is None or row.shape != (5, self.dim) or row.dtype.kind not in "iuf":
            # the precise error (a well-formed set of samples would have passed above)
            row = np.concatenate(
                [as_vector(k, v, self.dim) for k, v in zip(self._SIGNALS, values, strict=True)]
            )
        row = row.astype(np.float64, copy=False).ravel()
        ok = bool(within_limits(row, self._lim_row).all())
        used = False
        if not ok:
            self.n_rejected += 1
            if self._started:
                self._gap = min(self._gap + 1, self._n_bridge + 1)
                self._since = min(self._since + 1, self._n_settle + 1)
        elif not self._started:
            self._started, self._since, self._gap = True, 0, 0
        elif self._gap > self._n_bridge:
            self._since, self._gap = 0, 0
        else:
            self._since = min(self._since + 1, self._n_settle + 1)
            self._gap = 0
            used = self._since > self._n_settle
            self.n_samples += used
        self._pending.append(row)
        self._pending_flags.append((ok, used))
        if len(self._pending) >= _CHUNK:
            self._flush()
        return used

    def update_batch(self, x: Any, xdot: Any, xddot: Any, u: Any, excitation: Any) -> int:
        """Add ``n`` samples ((n, dim) each, same units as :meth:`update`); returns how many were
        accumulated. Equivalent to ``n`` calls of :meth:`update` (to rounding)."""
        n = as_batch("x", x, self.dim).shape[0]
        values = (xddot, xdot, x, u, excitation)
        cols = [as_batch(k, v, self.dim, n) for k, v in zip(self._SIGNALS, values, strict=True)]
        if n == 0:
            return 0
        self._flush()
        v = np.hstack(cols)
        ok = within_limits(v, self._lim_row)
        used = self._classify(ok)
        self._process(v, ok, used)
        return int(used.sum())

    def _classify(self, ok: np.ndarray) -> np.ndarray:
        """Vectorised twin of the screening/settling logic of :meth:`update`."""
        m = ok.shape[0]
        if self._started and self._gap == 0 and self._since > self._n_settle and ok.all():
            self.n_samples += m  # steady state: every sample is used
            return np.ones(m, dtype=bool)
        pos = np.arange(m)
        self.n_rejected += int(m - ok.sum())
        if self._started:
            start, init_ok, init_ev = -1, -1 - self._gap, -1 - self._since
        else:
            good = np.flatnonzero(ok)
            if good.size == 0:
                return np.zeros(m, dtype=bool)
            start, init_ok, init_ev = int(good[0]), -1, -1
            self._started = True
        last_ok = np.maximum.accumulate(np.where(ok, pos, init_ok))
        prev_ok = np.concatenate([[init_ok], last_ok[:-1]])
        ev = ok & ((pos - prev_ok - 1 > self._n_bridge) | (pos == start))
        since = pos - np.maximum.accumulate(np.where(ev, pos, init_ev))
        used = ok & ~ev & (since > self._n_settle) & (pos >= start)
        self._since = int(min(since[-1], self._n_settle + 1))
        self._gap = int(min(m - 1 - last_ok[-1], self._n_bridge + 1))
        self.n_samples += int(used.sum())
        return used

    # --- processing ---------------------------------------------------------------------------
    def _flush(self) -> None:
        if not self._pending:
            return
        v = np.array(self._pending)
        flags = np.array(self._pending_flags, dtype=bool)
        self._pending, self._pending_flags = [], []
        self._process(v, flags[:, 0], flags[:, 1])

    def _process(self, v: np.ndarray, ok: np.ndarray, used: np.ndarray) -> None:
        if not self._filter_on:
            good = np.flatnonzero(ok)
            if good.size == 0:
                return
            s = int(good[0])
            v, ok, used = v[s:], ok[s:], used[s:]
            if self._n_period:
                self._hist[:] = v[0]  # steady state: the comb output starts at 0
                self._zi = np.zeros_like(self._zi)
            else:
                self._zi = self._bp_zi[:, :, None] * v[0][None, None, :]
            self._last_valid = v[0].copy()
            self._filter_on = True
        m = v.shape[0]
        if not ok.all():
            src = np.maximum.accumulate(np.where(ok, np.arange(m), -1))
            v = np.where((src >= 0)[:, None], v[np.maximum(src, 0)], self._last_valid)
        self._last_valid = v[-1].copy()
        if self._n_period:
            v = self._comb(v)
        if m < _LOOP_ROWS:
            y, z = self._filter_loop(v)
        else:
            y, z = self._filter_sos(v)
        w = used.astype(np.float64)
        start = 0
        B = self._block
        while start < m:
            end = min(m, start + B - (self._k + start) % B)
            zw = z[start:end] * w[start:end, None]
            self._cur_y += y[start:end].T @ zw
            self._cur_z += z[start:end].T @ zw
            self._cur_n += int(used[start:end].sum())
            if (self._k + end) % B == 0:
                self._close_block()
            start = end
        self._k += m

    def _comb(self, v: np.ndarray) -> np.ndarray:
        """``v(k) − v(k − period)`` through the ring buffer of the last period's rows."""
        P, out = self._n_period, np.empty_like(v)
        for s in range(0, v.shape[0], P):  # chunks of at most one period
            rows = v[s : s + P]
            idx = (self._hist_pos + np.arange(rows.shape[0])) % P
            out[s : s + P] = rows - self._hist[idx]
            self._hist[idx] = rows
            self._hist_pos = int((self._hist_pos + rows.shape[0]) % P)
        return out

    def _filter_sos(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Band-pass all channels and build the instruments (scipy's sosfilt, state kept)."""
        d = self.dim
        out, self._zi = sosfilt(self._bp, v, axis=0, zi=self._zi)
        zs = [out[:, 4 * d :]]
        for k in range(self.n_instruments - 1):
            nxt, self._zi_lp[k] = sosfilt(self._lp, zs[-1], axis=0, zi=self._zi_lp[k])
            zs.append(nxt)
        return out[:, : 4 * d], np.hstack(zs)

    def _filter_loop(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The same linear filter as :meth:`_filter_sos` as one state-space step per row (the
        states are the sosfilt states): cheaper for a few rows."""
        n_out, n_bp = self._n_out, self._zi.size
        state = np.concatenate([self._zi.ravel(), self._zi_lp.ravel()])
        drive = v @ self._ss_in.T  # input contributions, (m, n_out + n_state)
        ss = self._ss_state
        out = np.empty((v.shape[0], n_out))
        for i in range(v.shape[0]):
            w = ss @ state + drive[i]
            out[i] = w[:n_out]
            state = w[n_out:]
        self._zi = state[:n_bp].reshape(self._zi.shape)
        self._zi_lp = state[n_bp:].reshape(self._zi_lp.shape)
        d = self.dim
        return out[:, : 4 * d], out[:, 4 * d :]

    def _build_state_space(self) -> None:
        """Matrices of one filter step, probed from :meth:`_filter_sos` (exactly linear)."""
        d = self.dim
        n_bp, n_lp, n_in = self._zi.size, self._zi_lp.size, 5 * d
        self._n_out = 4 * d + self._nz
        cols = []
        for j in range(n_bp + n_lp + n_in):
            basis = np.zeros(n_bp + n_lp + n_in)
            basis[j] = 1.0
            self._zi = basis[:n_bp].reshape(self._zi.shape).copy()
            self._zi_lp = basis[n_bp : n_bp + n_lp].reshape(self._zi_lp.shape).copy()
            y, z = self._filter_sos(basis[None, n_bp + n_lp :])
            cols.append(np.concatenate([y[0], z[0], self._zi.ravel(), self._zi_lp.ravel()]))
        full = np.array(cols).T
        self._ss_state = full[:, : n_bp + n_lp].copy()
        self._ss_in = full[:, n_bp + n_lp :].copy()

    def _close_block(self) -> None:
        lam = self._decay
        vec = self._cur_y.ravel(order="F")
        frac = self._cur_n / self._block
        self._tot_y = lam * self._tot_y + self._cur_y
        self._tot_z = lam * self._tot_z + self._cur_z
        self._q = (lam * lam) * self._q + np.outer(vec, vec)
        if self._lag:
            slot = self._n_closed % self._lag
            self._q_lag = (lam * lam) * self._q_lag + np.outer(vec, self._recent[slot])
            self._recent[slot] = vec
        self._n_closed += 1
        self._w1 = lam * self._w1 + frac
        self._w2 = lam * lam * self._w2 + frac * frac
        self._cur_y = np.zeros_like(self._cur_y)
        self._cur_z = np.zeros_like(self._cur_z)
        self._cur_n = 0

    # --- estimate -----------------------------------------------------------------------------
    def estimate(self) -> HandImpedance:
        """The current estimate (the prior with wide errors while not ``valid``)."""
        self._flush()
        key = (self._k, self.n_samples, self.n_rejected)
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1]
        est = self._estimate()
        self._cache = (key, est)
        return est

    def _estimate(self) -> HandImpedance:
        Y = self._tot_y + self._cur_y
        Z = self._tot_z + self._cur_z
        vec = self._cur_y.ravel(order="F")
        Q = self._q + np.outer(vec, vec)
        if self._lag:  # differencing over a period correlates blocks one period apart
            lagged = self._q_lag + np.outer(vec, self._recent[self._n_closed % self._lag])
            Q = Q + lagged + lagged.T
        frac = self._cur_n / self._block
        w1, w2 = self._w1 + frac, self._w2 + frac * frac
        n_blocks = w1 * w1 / w2 if w2 > 0 else 0.0
        fit = self._solve(Y, Z, Q, n_blocks) if n_blocks >= 2 else None
        if fit is not None:
            theta, cov = fit
            mats, ses = self._unpack(theta), self._unpack(np.sqrt(np.diag(cov)))
            rel = max(
                float(np.max(np.diag(se) / np.abs(np.diag(mat))))
                for mat, se in zip(mats, ses, strict=True)
            )
            if n_blocks >= self.min_blocks and rel <= self.max_relative_se:
                return HandImpedance(
                    *mats, *ses, cov, self.n_samples, self.n_rejected, True, float(n_blocks)
                )
        se_prior = []
        for mat in self.prior:
            dg = np.sqrt(np.abs(np.diag(mat)))
            se_prior.append(self.prior_relative_se * np.outer(dg, dg))
        cov = np.diag(self._pack(se_prior) ** 2)
        return HandImpedance(
            *(p.copy() for p in self.prior),
            *se_prior,
            cov,
            self.n_samples,
            self.n_rejected,
            False,
            float(n_blocks),
        )

    def _solve(
        self, Y: np.ndarray, Z: np.ndarray, Q: np.ndarray, n_blocks: float
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """2SLS estimate and sandwich covariance, or None when not identified."""
        d = self.dim
        scale = np.sqrt(np.diag(Z))
        if not np.all(scale > 0) or not np.all(np.isfinite(Y)):
            return None
        zn = Z / np.outer(scale, scale)
        try:
            L = np.linalg.cholesky(zn)
        except np.linalg.LinAlgError:
            return None
        if np.min(np.diag(L)) ** 2 < len(zn) / _MAX_CONDITION:  # λ_min(zn) bound, trace = nz
            return None
        nz = self._nz
        # moments g(θ) = vec(Γ_θ Y) = A θ + b (column-major vec: index j d + a)
        A = np.einsum("qai,ij->jaq", self._gq, Y).reshape(nz * d, self._p)
        bvec = Y[3 * d :].T.ravel()
        # whiten with W = Z⁻¹ ⊗ I: Lw = (L⁻¹ diag(1/scale)) ⊗ I
        Linv = np.linalg.solve(L, np.diag(1.0 / scale))
        Aw = np.tensordot(Linv, A.reshape(nz, d, self._p), 1).reshape(nz * d, self._p)
        bw = (Linv @ bvec.reshape(nz, d)).ravel()
        col = np.linalg.norm(Aw, axis=0)
        if not np.all(col > 0):
            return None
        u_, s_, vt = np.linalg.svd(Aw / col, full_matrices=False)
        if s_[-1] <= 0 or s_[0] / s_[-1] > math.sqrt(_MAX_CONDITION):
            return None
        pinv = (vt.T / s_) @ u_.T / col[:, None]  # (p, nz d)
        theta = -pinv @ bw
        # θ̂ − θ ≈ −J g with J = pinv Lw
        J = np.einsum("pjb,jl->plb", pinv.reshape(self._p, nz, d), Linv).reshape(self._p, nz * d)
        gamma = (self._P @ theta + self._c).reshape(4 * d, d).T  # Γ = [M, D, K, I] (d × 4d)
        q4 = Q.reshape(nz, 4 * d, nz, 4 * d)  # vec(Y_b) index j ny + i -> [j, i]
        S = np.einsum("ai,jilb->jalb", gamma, np.tensordot(q4, gamma, ([3], [1])))
        S = S.reshape(nz * d, nz * d) * (n_blocks / (n_blocks - 1.0))
        cov = J @ S @ J.T
        if self.misfit_scale:
            cov = cov * self._misfit(Aw @ theta + bw, u_, S, Linv)
        cov = 0.5 * (cov + cov.T)
        if not (np.all(np.isfinite(theta)) and np.all(np.isfinite(cov))):
            return None
        if not np.all(np.diag(cov) > 0):  # the lagged terms can break positivity on few blocks
            return None
        return theta, cov

    def _misfit(
        self, resid: np.ndarray, basis: np.ndarray, S: np.ndarray, Linv: np.ndarray
    ) -> float:
        """Scale factor ``max(1, R)`` of the covariance, ``R`` the over-identification misfit:
        the whitened moment residual's squared norm over its expectation under the model,
        ``tr(M Sw)``, with ``M`` the projector off the fitted directions (``basis``)."""
        d, nz = self.dim, self._nz
        sw = np.einsum("jl,lamb,km->jakb", Linv, S.reshape(nz, d, nz, d), Linv)
        sw = sw.reshape(nz * d, nz * d)
        expected = float(np.trace(sw) - np.einsum("ip,ij,jp->", basis, sw, basis))
        if not expected > 0.0:
            return 1.0
        return max(1.0, float(resid @ resid) / expected)

    def _unpack(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        idx = vech_indices(self.dim)
        mats = []
        for m in range(3):
            mat = np.zeros((self.dim, self.dim))
            for q, (i, j) in enumerate(idx):
                mat[i, j] = mat[j, i] = theta[m * len(idx) + q]
            mats.append(mat)
        return mats[0], mats[1], mats[2]

    def _pack(self, mats: Sequence[np.ndarray]) -> np.ndarray:
        idx = vech_indices(self.dim)
        return np.array([mat[i, j] for mat in mats for i, j in idx])
