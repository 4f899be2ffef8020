"""The sensor's low-pass filter as the perception sees it: noise correlation, delay and ringing.

The force/position data reach the estimator through a digital Butterworth low-pass (the
paper's 50 Hz). Filtered noise is correlated, which the reported bounds and the contact gate
must account for; the filter also delays a force change and rings back after an impact. All
three follow from the filter's impulse response ``h``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

from impenv.estimators._validation import check_int, check_range

__all__ = ["SensorFilter"]

# Bounds of the allocation-driving parameters: the impulse response has 40 / (cutoff · dt)
# samples.
_MIN_CUTOFF_DT = 1e-4  # cutoff · dt >= this (impulse response <= 4e5 samples)
_MAX_FILTER_ORDER = 16


@dataclass(frozen=True)
class SensorFilter:
    """Statistics of the sensor filter (``cutoff`` None: unfiltered data).

    Attributes:
        cutoff: Hz, or None.
        correlation: integrated autocorrelation time of white noise through the filter,
            (Σh)² / Σh² samples (>= 1; 1 when unfiltered).
        delay: DC group delay Σ k h_k / Σ h_k, in seconds.
        ring: ring ratio, the largest |h_k| after the first negative lobe of h over max h (how
            far a filtered impact pulse or force step rings back; 0 when unfiltered).
    """

    cutoff: float | None = None
    correlation: float = 1.0
    delay: float = 0.0
    ring: float = 0.0

    @classmethod
    def design(cls, cutoff: float | None, order: int, dt: float) -> SensorFilter:
        """The statistics of the ``order`` Butterworth low-pass at ``cutoff`` Hz sampled every
        ``dt`` s (validated: ``cutoff · dt`` in [1e-4, 0.5), ``order`` in [1, 16]); ``cutoff``
        None: unfiltered (``order`` unused)."""
        if cutoff is None:
            return cls()
        fc = check_range(
            "filter_cutoff",
            cutoff,
            _MIN_CUTOFF_DT / dt,
            0.5 / dt,
            unit="Hz",
            high_open=True,
            note="1e-4 / dt to the Nyquist frequency 1 / (2 dt)",
        )
        order = check_int("filter_order", order, 1, _MAX_FILTER_ORDER)
        sos = signal.butter(order, fc, fs=1.0 / dt, output="sos")
        impulse = np.zeros(max(int(40.0 / (fc * dt)), 256))
        impulse[0] = 1.0
        h = signal.sosfilt(sos, impulse)
        neg = np.flatnonzero(h < 0.0)
        ring = 0.0
        if neg.size:  # end of the first negative lobe: the next non-negative sample after it
            after = np.flatnonzero(h[neg[0] :] >= 0.0)
            if after.size:
                ring = float(np.max(np.abs(h[neg[0] + after[0] :])) / np.max(h))
        corr = max(1.0, float(np.sum(h) ** 2 / np.sum(h * h)))
        delay = float(np.arange(h.size) @ h / h.sum())
        return cls(fc, corr, delay * dt, ring)
