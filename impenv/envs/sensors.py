"""Sensor and actuator imperfections for the SlidingProbe envs.

- :func:`quantise`: an encoder's position quantisation (m).
- :class:`ButterworthLowPass`: a causal Butterworth low-pass (scipy ``sosfilt``) whose state is
  kept across calls, so a signal fed in chunks is filtered exactly as if fed at once.
- :class:`ActuatorRipple`: actuator force ripple, white noise low-passed at ``cutoff_hz`` and
  scaled to a given stationary standard deviation (N).
- :class:`ProbeSensors`: encoder + force sensor, both through the *same* Butterworth filter
  (filtering only the force would bias the perceived stiffness).

All randomness is drawn from a ``numpy.random.Generator`` passed in by the caller.
"""

from __future__ import annotations

import numpy as np
from scipy import signal

from impenv._checks import check_int, check_nonnegative, check_positive, check_range


def quantise(x: np.ndarray, resolution: float) -> np.ndarray:
    """Round ``x`` to multiples of ``resolution`` (same unit); ``resolution=0`` is a no-op."""
    if resolution <= 0.0:
        return np.asarray(x, dtype=np.float64)
    return np.round(np.asarray(x, dtype=np.float64) / resolution) * resolution


class ButterworthLowPass:
    """Causal digital Butterworth low-pass on ``channels`` parallel signals, stateful.

    Designed with ``scipy.signal.butter(order, cutoff_hz, fs=sample_rate_hz, output="sos")``
    (bilinear transform with pre-warping: the gain at ``cutoff_hz`` is exactly -3.01 dB).
    """

    def __init__(
        self, order: int, cutoff_hz: float, sample_rate_hz: float, channels: int = 1
    ) -> None:
        order = check_int("filter_order", order, 1)
        fs = check_positive("sample_rate_hz", sample_rate_hz, unit="Hz")
        check_range(
            "cutoff_hz",
            cutoff_hz,
            0.0,
            0.5 * fs,
            unit="Hz",
            low_open=True,
            high_open=True,
            note="below the Nyquist frequency",
        )
        self.sos = signal.butter(order, cutoff_hz, fs=sample_rate_hz, output="sos")
        self.channels = int(channels)
        self._zi_unit = signal.sosfilt_zi(self.sos)  # (sections, 2) steady state for input 1
        self.zi = np.zeros((self.sos.shape[0], 2, self.channels))

    def reset(self, x0: np.ndarray | float = 0.0) -> None:
        """Set the state to the steady state for a constant input ``x0`` (per channel)."""
        x0 = np.broadcast_to(np.asarray(x0, dtype=np.float64), (self.channels,))
        self.zi = self._zi_unit[:, :, None] * x0[None, None, :]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Filter ``x`` of shape (n, channels) (time along axis 0), continuing the state."""
        y, self.zi = signal.sosfilt(self.sos, x, axis=0, zi=self.zi)
        return y


CHUNK = 1 << 16  # samples processed at once by the long filter loops (bounds their memory)


def impulse_energy(sos: np.ndarray, length: int) -> float:
    """Sum of the squared first ``length`` samples of the impulse response of ``sos``,
    computed in chunks of :data:`CHUNK` samples (bounded memory for slow filters)."""
    impulse = np.zeros((min(length, CHUNK), 1))
    impulse[0] = 1.0
    h, zi = signal.sosfilt(sos, impulse, axis=0, zi=np.zeros((sos.shape[0], 2, 1)))
    total = float(np.sum(h**2))
    left = length - CHUNK
    while left > 0:
        h, zi = signal.sosfilt(sos, np.zeros((min(left, CHUNK), 1)), axis=0, zi=zi)
        total += float(np.sum(h**2))
        left -= CHUNK
    return total


class ActuatorRipple:
    """Band-limited actuator force ripple: white noise through a 2nd-order Butterworth.

    The output is scaled so that its stationary standard deviation per axis is ``std`` (N).
    """

    def __init__(self, std: float, cutoff_hz: float, sample_rate_hz: float, axes: int = 2) -> None:
        check_nonnegative("ripple_std", std, unit="N")
        check_positive("ripple_cutoff", cutoff_hz, unit="Hz")
        self.std = float(std)
        self.axes = int(axes)
        self.filter = ButterworthLowPass(2, cutoff_hz, sample_rate_hz, channels=axes)
        # stationary output std for unit white input = sqrt(sum of squared impulse response)
        energy = impulse_energy(self.filter.sos, int(20 * sample_rate_hz / cutoff_hz) + 64)
        self._gain = self.std / float(np.sqrt(energy))
        self._burn_in = int(5 * sample_rate_hz / cutoff_hz)

    def reset(self, rng: np.random.Generator) -> None:
        """Restart in the stationary regime (burn-in of five cutoff periods, in chunks)."""
        self.filter.reset(0.0)
        if self.std > 0.0:
            left = self._burn_in
            while left > 0:
                self.sample(min(left, CHUNK), rng)
                left -= CHUNK

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Next ``n`` ripple samples (n, axes) in N."""
        if self.std == 0.0:
            return np.zeros((n, self.axes))
        return self.shape(rng.standard_normal((n, self.axes)))

    def shape(self, white: np.ndarray) -> np.ndarray:
        """The ripple (n, axes) N of given standard normal draws ``white`` (n, axes), continuing
        the filter state (what :meth:`sample` does with its own draws)."""
        return self.filter(white) * self._gain


class ProbeSensors:
    """Quantised encoder and noisy force sensor, both through the same Butterworth low-pass.

    ``measure`` takes the true positions (n, d) m and forces (n, d) N of ``n`` consecutive
    samples and returns a dict with ``position_raw``, ``force_raw`` (before the filter) and
    ``position``, ``force`` (after it).
    """

    def __init__(
        self,
        encoder_resolution: float,
        force_noise_std: float,
        cutoff_hz: float,
        sample_rate_hz: float,
        order: int = 4,
        dim: int = 2,
    ) -> None:
        check_nonnegative("encoder_resolution", encoder_resolution, unit="m")
        check_nonnegative("force_noise_std", force_noise_std, unit="N")
        self.encoder_resolution = float(encoder_resolution)
        self.force_noise_std = float(force_noise_std)
        self.dim = int(dim)
        self.filter = ButterworthLowPass(order, cutoff_hz, sample_rate_hz, channels=2 * dim)

    def _raw(
        self, position: np.ndarray, force: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        p = quantise(position, self.encoder_resolution)
        f = np.asarray(force, dtype=np.float64)
        if self.force_noise_std > 0.0:
            f = f + self.force_noise_std * rng.standard_normal(f.shape)
        return p, f

    def reset(
        self, position: np.ndarray, force: np.ndarray, rng: np.random.Generator
    ) -> dict[str, np.ndarray]:
        """Start at rest: one sample (1, d); the filter starts in steady state at it."""
        p, f = self._raw(np.atleast_2d(position), np.atleast_2d(force), rng)
        raw = np.concatenate([p, f], axis=1)
        self.filter.reset(raw[0])
        out = self.filter(raw)
        d = self.dim
        return {"position_raw": p, "force_raw": f, "position": out[:, :d], "force": out[:, d:]}

    def measure(
        self, position: np.ndarray, force: np.ndarray, rng: np.random.Generator
    ) -> dict[str, np.ndarray]:
        """Raw and filtered measurements of ``n`` consecutive samples."""
        p, f = self._raw(position, force, rng)
        out = self.filter(np.concatenate([p, f], axis=1))
        d = self.dim
        return {"position_raw": p, "force_raw": f, "position": out[:, :d], "force": out[:, d:]}
