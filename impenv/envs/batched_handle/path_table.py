"""The desired path of N sub-envs, tabulated in chunks of physics samples."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from impenv.envs.paths import PeriodicPath

PATH_CHUNK = 20000  # physics samples of the desired path tabulated at once


class PathTable:
    """x_d (m), ẋ_d (m/s), ẍ_d (m/s²) of ``path`` at physics samples ``t_k = k dt``, followed
    by the columns ``extra(x_d, ẋ_d, ẍ_d)`` adds (a human's references), tabulated
    :data:`PATH_CHUNK` samples at a time."""

    def __init__(
        self,
        path: PeriodicPath,
        dt: float,
        extra: Callable[..., tuple[np.ndarray, ...]],
    ) -> None:
        self.path, self.dt, self.extra = path, dt, extra
        self._c0 = 0
        self._tab: tuple[np.ndarray, ...] = ()

    def rows(self, k: np.ndarray, m: int) -> tuple[np.ndarray, ...]:
        """The columns at samples ``k_i .. k_i + m - 1`` of every sub-env i, time-major
        (m, N, 2), or (m, 1, 2) views when every sub-env is at the same sample."""
        lo, hi = int(k.min()), int(k.max())
        c0 = self._c0
        if not self._tab or lo < c0 or hi + m > c0 + len(self._tab[0]):
            c0 = lo
            size = max(hi + m - lo, PATH_CHUNK)
            times = (c0 + np.arange(size, dtype=np.float64)) * self.dt
            tab = self.path.evaluate(times)[:3]
            self._c0, self._tab = c0, (*tab, *self.extra(*tab))
        if lo == hi:
            return tuple(t[lo - c0 : lo - c0 + m, None, :] for t in self._tab)
        idx = np.arange(m)[:, None] + (k - c0)[None, :]
        return tuple(t[idx] for t in self._tab)


def rows_of(table: np.ndarray, n_envs: int) -> np.ndarray:
    """Time-major (m, N, 2) contiguous rows of a :meth:`PathTable.rows` column ((m, 1, 2) in
    lockstep: repeated for every sub-env)."""
    if table.shape[1] == n_envs:
        return np.ascontiguousarray(table)
    return np.repeat(table, n_envs, axis=1)
