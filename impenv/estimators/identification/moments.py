"""The identifier's moment sums: weighted outer products in batch-mean blocks, O(1) memory.

Per sample ``k`` with weight ``w_k`` (1 if accumulated, else 0), the sums ``Y = Σ w y zᵀ``
(band-passed signals × instruments) and ``Z = Σ w z zᵀ`` are kept per block of ``block``
samples and in total. The long-run covariance of the moments comes from non-overlapping batch
means: the per-block moment is linear in the block's ``Y_b``, so ``Q = Σ vec(Y_b) vec(Y_b)ᵀ``
(column-major vec) gives it for any parameter value without stored history. The effective
number of blocks is ``(Σ f_b)² / Σ f_b²``, ``f_b`` the accumulated fraction of block ``b``.

Forgetting: the block sums decay by ``decay`` per closed block (their squares for ``Q``), a
slowly forgetting average of a time-varying impedance; ``decay = 1`` keeps the whole stream.

Periodic task: differencing over the period correlates blocks one period (``lag`` blocks)
apart; their cross products ``Σ vec(Y_b) vec(Y_{b−lag})ᵀ`` are kept for the covariance.

The outer products of closed blocks are buffered and added ``_BUFFER_BLOCKS`` at a time as one
matrix product (the same sums, in fewer passes over the large ``Q``).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["MomentSums", "divisor_near"]

_BUFFER_BLOCKS = 16  # closed blocks whose outer products are added to Q together


def divisor_near(n: int, target: int, least: int) -> int:
    """The divisor of ``n`` (samples per period) nearest to ``target`` in ratio, at least
    ``least`` (so that whole blocks tile a period)."""
    divs = [k for k in range(max(1, least), n + 1) if n % k == 0]
    return min(divs, key=lambda k: abs(math.log(k / target)))


class MomentSums:
    """Block sums of ``y zᵀ`` and ``z zᵀ`` (``ny`` and ``nz`` columns) for the batch means.

    ``block``: samples per block; ``lag``: blocks per task period (0: not periodic); ``decay``:
    forgetting factor per closed block, in (0, 1].
    """

    def __init__(self, ny: int, nz: int, block: int, lag: int, decay: float) -> None:
        self.ny, self.nz, self.block, self.lag, self.decay = ny, nz, block, lag, decay
        self.reset()

    def reset(self) -> None:
        """Empty sums."""
        ny, nz = self.ny, self.nz
        self.k = 0  # samples seen (the position within the current block)
        self._cur_y = np.zeros((ny, nz))
        self._cur_z = np.zeros((nz, nz))
        self._cur_n = 0
        self._tot_y = np.zeros((ny, nz))
        self._tot_z = np.zeros((nz, nz))
        self._q = np.zeros((ny * nz, ny * nz))
        self._q_lag = np.zeros((ny * nz, ny * nz))  # Σ vec(Y_b) vec(Y_{b−lag})ᵀ
        self._recent = np.zeros((self.lag, ny * nz))  # ring of the last `lag` block vecs
        self._buffer: list[tuple[np.ndarray, np.ndarray | None]] = []  # (vec, lagged vec)
        self._n_closed = 0
        self._w1 = 0.0  # Σ decayed block weights (used fraction of a block)
        self._w2 = 0.0  # Σ squared

    def add(self, y: np.ndarray, z: np.ndarray, used: np.ndarray) -> None:
        """Add consecutive samples: ``y`` (m, ny), ``z`` (m, nz), ``used`` (m,) bool weights."""
        m = y.shape[0]
        w = used.astype(np.float64)
        start = 0
        B = self.block
        while start < m:
            end = min(m, start + B - (self.k + start) % B)
            zw = z[start:end] * w[start:end, None]
            self._cur_y += y[start:end].T @ zw
            self._cur_z += z[start:end].T @ zw
            self._cur_n += int(used[start:end].sum())
            if (self.k + end) % B == 0:
                self._close_block()
            start = end
        self.k += m

    def _close_block(self) -> None:
        lam = self.decay
        vec = self._cur_y.ravel(order="F")
        frac = self._cur_n / self.block
        self._tot_y = lam * self._tot_y + self._cur_y
        self._tot_z = lam * self._tot_z + self._cur_z
        partner = None
        if self.lag:
            slot = self._n_closed % self.lag
            partner = self._recent[slot].copy()
            self._recent[slot] = vec
        self._buffer.append((vec.copy(), partner))
        if len(self._buffer) >= _BUFFER_BLOCKS:
            self._flush_buffer()
        self._n_closed += 1
        self._w1 = lam * self._w1 + frac
        self._w2 = lam * lam * self._w2 + frac * frac
        self._cur_y = np.zeros_like(self._cur_y)
        self._cur_z = np.zeros_like(self._cur_z)
        self._cur_n = 0

    def _flush_buffer(self) -> None:
        """Add the buffered blocks' outer products to ``Q`` (and the lagged ones), with the
        forgetting each would have had: ``Q ← λ^{2k} Q + Σ_i λ^{2(k−1−i)} v_i v_iᵀ``."""
        k = len(self._buffer)
        if k == 0:
            return
        V = np.array([v for v, _ in self._buffer])
        lam = self.decay
        if lam < 1.0:
            scale = lam ** np.arange(k - 1, -1, -1, dtype=np.float64)
            V *= scale[:, None]
            self._q *= lam ** (2 * k)
            self._q_lag *= lam ** (2 * k)
        self._q += V.T @ V
        if self.lag:
            R = np.array([r for _, r in self._buffer])
            if lam < 1.0:
                R *= scale[:, None]
            self._q_lag += V.T @ R
        self._buffer = []

    def totals(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """``(Y, Z, Q, n_blocks)`` including the open block; ``Q`` with the lagged cross
        products (both orders) when periodic; ``n_blocks`` the effective number of blocks."""
        self._flush_buffer()
        Y = self._tot_y + self._cur_y
        Z = self._tot_z + self._cur_z
        vec = self._cur_y.ravel(order="F")
        Q = self._q + np.outer(vec, vec)
        if self.lag:  # differencing over a period correlates blocks one period apart
            lagged = self._q_lag + np.outer(vec, self._recent[self._n_closed % self.lag])
            Q = Q + lagged + lagged.T
        frac = self._cur_n / self.block
        w1, w2 = self._w1 + frac, self._w2 + frac * frac
        n_blocks = w1 * w1 / w2 if w2 > 0 else 0.0
        return Y, Z, Q, n_blocks
