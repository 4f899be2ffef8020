"""The identifier's causal filter bank: period differencing, band-pass and instruments.

Input rows ``[ẍ, ẋ, x, u, e]`` (5 dim columns: m/s², m/s, m, N, N), output the band-passed
``y = F [ẍ, ẋ, x, u]`` (4 dim columns) and the instruments ``z`` (``n_instruments · dim``).

0. Periodic task (``n_period`` samples, 0: off): every signal is differenced over the period,
   ``s(t) − s(t − P)``, through a ring buffer of the last period's rows. Linear and
   time-invariant, so the hand equation still holds (also with a P-periodic impedance) while a
   periodic intention force cancels; an excitation whose lines lie midway between the task's
   harmonics doubles.
1. Every signal passes the same causal band-pass ``F`` (4th-order Butterworth high-pass at
   ``0.75 band[0]`` and, when it fits below Nyquist, 2nd-order Butterworth low-pass at
   ``2 band[1]``). ``F`` is linear and time-invariant, so ``F u = −M F ẍ − D F ẋ − K F x + ε``
   still holds, while the slow intention terms (``M ẍ_d + D ẋ_d + K x_d``, unknown) are
   suppressed in ``ε``.
2. Instruments: the band-passed excitation and ``n_instruments − 1`` successive first-order
   low-passes of it at ``band[0]`` (in the band these act as integrators, so ``z`` spans the
   shapes of the closed-loop responses ẍ ∝ e, ẋ ∝ ∫e, x ∝ ∬e), for every axis, crossing axes
   so that off-diagonals are identified.

The filters start at their steady state on the first accepted row; rejected rows are replaced
by the last accepted one. Few rows are filtered by a state-space loop (the same linear map,
probed from scipy's ``sosfilt``), many by ``sosfilt``.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import butter, sosfilt, sosfilt_zi

__all__ = ["InstrumentFilters"]

_SETTLE_TOLERANCE = 1e-2  # default settle time: slowest filter mode decays to this fraction
_LOOP_ROWS = 48  # fewer rows are filtered by a state-space loop, more by scipy's sosfilt
_HP_ORDER = 4  # high-pass order: suppresses the slow intention terms (K x_d, ...) in the band
_HP_RATIO = 0.75  # high-pass corner / band[0]


class InstrumentFilters:
    """Stateful filter bank of the module doc for ``dim`` axes at sample period ``dt`` (s).

    ``band``: excitation band (Hz), already validated (``0 < band[0] < band[1] < 0.5 / dt``);
    ``n_period``: samples of the task period for the differencing, 0 for none.
    """

    def __init__(
        self, dim: int, dt: float, band: tuple[float, float], n_instruments: int, n_period: int
    ) -> None:
        self.dim, self.n_instruments, self.n_period = dim, n_instruments, n_period
        lo, hi = band
        fs = 1.0 / dt
        hp = butter(_HP_ORDER, _HP_RATIO * lo, "highpass", fs=fs, output="sos")
        sections = [hp]
        if 2.0 * hi < 0.9 * (0.5 / dt):
            sections.append(butter(2, 2.0 * hi, "lowpass", fs=fs, output="sos"))
        self._bp = np.vstack(sections)
        self._bp_zi = sosfilt_zi(self._bp)  # (sections, 2) unit-step steady state
        self._lp = butter(1, lo, "lowpass", fs=fs, output="sos")
        self.n_instrument_columns = n_instruments * dim
        self.reset()
        self._build_state_space()
        self.reset()

    def settle_samples(self) -> int:
        """Samples for the slowest filter mode to decay to 1 % (the default settling)."""
        radius = max(
            float(np.max(np.abs(np.roots(s[3:])))) for s in np.vstack([self._bp, self._lp])
        )
        return math.ceil(math.log(_SETTLE_TOLERANCE) / math.log(radius))

    def reset(self) -> None:
        """Forget the filter states (the next accepted row starts them again)."""
        d = self.dim
        self.started = False
        self._zi = np.zeros((len(self._bp), 2, 5 * d))
        self._zi_lp = np.zeros((self.n_instruments - 1, 1, 2, d))
        self._hist = np.zeros((self.n_period, 5 * d))  # ring buffer of the last period
        self._hist_pos = 0
        self._last_valid = np.zeros(5 * d)

    def run(
        self, v: np.ndarray, ok: np.ndarray
    ) -> tuple[int, np.ndarray, np.ndarray, np.ndarray] | None:
        """Filter input rows ``v`` (m, 5 dim) with screening flags ``ok`` (m,).

        Returns ``(s, y, z, x)``: ``s`` leading rows that precede the first accepted row ever
        were dropped, ``y`` (m − s, 4 dim) and ``z`` (m − s, n_instruments dim) are the outputs
        of the others and ``x`` (m − s, dim) their unfiltered positions (m; a rejected row's is
        the last accepted one); None when no row has been accepted yet.
        """
        s = 0
        if not self.started:
            good = np.flatnonzero(ok)
            if good.size == 0:
                return None
            s = int(good[0])
            v, ok = v[s:], ok[s:]
            if self.n_period:
                self._hist[:] = v[0]  # steady state: the comb output starts at 0
                self._zi = np.zeros_like(self._zi)
            else:
                self._zi = self._bp_zi[:, :, None] * v[0][None, None, :]
            self._last_valid = v[0].copy()
            self.started = True
        m = v.shape[0]
        if not ok.all():
            src = np.maximum.accumulate(np.where(ok, np.arange(m), -1))
            v = np.where((src >= 0)[:, None], v[np.maximum(src, 0)], self._last_valid)
        self._last_valid = v[-1].copy()
        d = self.dim
        x = v[:, 2 * d : 3 * d].copy()
        if self.n_period:
            v = self._comb(v)
        if m < _LOOP_ROWS:
            y, z = self._filter_loop(v)
        else:
            y, z = self._filter_sos(v)
        return s, y, z, x

    def _comb(self, v: np.ndarray) -> np.ndarray:
        """``v(k) − v(k − period)`` through the ring buffer of the last period's rows."""
        P, out = self.n_period, np.empty_like(v)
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
        self._n_out = 4 * d + self.n_instrument_columns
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
