"""Which samples of the identifier's stream are accumulated: screening flags -> used flags.

A sample with a non-finite entry or an entry beyond the identifier's ``limits`` is rejected and
counted (the filters are fed the last accepted sample instead). A run of more than ``n_bridge``
rejected samples is a gap: the ``n_settle`` samples after it (filter transients) are filtered
but not accumulated. The first accepted sample starts the same settling. The per-sample
:meth:`SettlingGate.step` and the vectorised :meth:`SettlingGate.classify` give the same flags.
"""

from __future__ import annotations

import numpy as np

__all__ = ["SettlingGate"]


class SettlingGate:
    """Settling and gap bookkeeping over screening flags (``True``: the sample passed).

    ``n_settle``: samples not accumulated after a start or a gap; ``n_bridge``: the longest
    run of rejected samples bridged without a new settling. ``n_samples``: accumulated samples;
    ``n_rejected``: rejected ones.
    """

    def __init__(self, n_settle: int, n_bridge: int) -> None:
        self.n_settle = int(n_settle)
        self.n_bridge = int(n_bridge)
        self.reset()

    def reset(self) -> None:
        """No sample seen."""
        self.n_samples = 0
        self.n_rejected = 0
        self._started = False  # a sample has been accepted
        self._since = 0  # samples since the last start / long-gap event (saturates)
        self._gap = 0  # consecutive rejected samples just seen (saturates)

    def step(self, ok: bool) -> bool:
        """One sample's screening flag -> whether it is accumulated."""
        used = False
        if not ok:
            self.n_rejected += 1
            if self._started:
                self._gap = min(self._gap + 1, self.n_bridge + 1)
                self._since = min(self._since + 1, self.n_settle + 1)
        elif not self._started:
            self._started, self._since, self._gap = True, 0, 0
        elif self._gap > self.n_bridge:
            self._since, self._gap = 0, 0
        else:
            self._since = min(self._since + 1, self.n_settle + 1)
            self._gap = 0
            used = self._since > self.n_settle
            self.n_samples += used
        return used

    def classify(self, ok: np.ndarray) -> np.ndarray:
        """Screening flags (m,) -> used flags (m,): :meth:`step` over the rows, vectorised."""
        m = ok.shape[0]
        if self._started and self._gap == 0 and self._since > self.n_settle and ok.all():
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
        ev = ok & ((pos - prev_ok - 1 > self.n_bridge) | (pos == start))
        since = pos - np.maximum.accumulate(np.where(ev, pos, init_ev))
        used = ok & ~ev & (since > self.n_settle) & (pos >= start)
        self._since = int(min(since[-1], self.n_settle + 1))
        self._gap = int(min(m - 1 - last_ok[-1], self.n_bridge + 1))
        self.n_samples += int(used.sum())
        return used
