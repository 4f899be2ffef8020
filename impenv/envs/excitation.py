"""Known robot probing forces for the AdmittanceHandle: multisine and band-limited noise.

An :class:`Excitation` is a zero-mean force (N, per axis, independent between axes) that the
robot adds to the assistive action at the physics rate, so that the hand's impedance can be
identified from the response (the excitation is the only signal independent of the human's own
motor noise). It is configured by the AdmittanceHandle config key ``excitation``:

``{"kind": "multisine" | "noise", "rms": N, "band": (f_lo, f_hi) Hz, "lines": int,
"start": s, "stop": s | None, "period": s | None, "spectrum": "flat" | "falling"}`` (missing
keys take :data:`EXCITATION_DEFAULTS`).

- ``multisine``: ``e_i(t) = Σ_l a_l sin(2π f_il t + φ_il)`` with ``Σ_l a_l² = 2 rms²``, so the
  long-time RMS per axis is ``rms``. The band is cut into ``2·lines`` log-spaced slots; axis x
  takes the even slots and axis y the odd ones (disjoint lines, so the axes are uncorrelated),
  each line's frequency is drawn log-uniformly inside its slot and each phase uniformly in
  [0, 2π), all from the env's ``np_random`` at reset.

  ``spectrum``: ``"flat"`` (default) gives every line the same amplitude ``rms √(2 / lines)``;
  ``"falling"`` gives line ``l`` an amplitude ``∝ 1 / f_l`` (the line's slot centre), which puts
  more of the same RMS at the low lines, where the hand's stiffness shows in the response
  (the handle's displacement per newton falls as ``1 / f²`` above the closed-loop resonance).

  ``period`` (s, ``None``: off): the period of a repeated task (e.g. the human's desired path,
  ``info["path_duration"]``). Every line is then moved to the frequency ``(k + ½) / period``
  nearest to its draw inside its slot: midway between the task's harmonics ``k / period``, so
  that the excitation is anti-periodic, ``e(t + period) = −e(t)``, and a periodic intention
  force never shares a line with it (differencing over one period, as
  ``HandImpedanceIdentifier(period=...)`` does, cancels the periodic force and doubles the
  excitation). Every slot must be wider than ``1 / period`` (checked).
- ``noise``: white Gaussian noise through a 2nd-order Butterworth band-pass (``band``), scaled to
  the stationary RMS ``rms`` and started in its stationary regime; ``lines`` is unused.

The force is applied while ``start <= t < stop`` (episode time of the physics sample, s;
``stop=None``: to the end of the episode) and is exactly 0 outside that window.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import signal

from impenv._checks import (
    check_choice,
    check_int,
    check_interval,
    check_nonnegative,
    check_optional_range,
)
from impenv.envs.sensors import CHUNK, impulse_energy

#: Defaults of the ``excitation`` keys (N, Hz, s).
EXCITATION_DEFAULTS: dict[str, Any] = {
    "kind": "multisine",
    "rms": 1.0,
    "band": (2.0, 15.0),
    "lines": 12,
    "start": 0.0,
    "stop": None,
    "period": None,
    "spectrum": "flat",
}
EXCITATION_KINDS = ("multisine", "noise")
EXCITATION_SPECTRA = ("flat", "falling")
MIN_BAND_HZ = 0.05  # lowest band edge: bounds the noise filter's burn-in and impulse response
MAX_LINES = 500  # multisine lines per axis (the per-step cost is O(lines))


@dataclass(frozen=True)
class ExcitationConfig:
    """Validated excitation settings (see the module docstring for the meaning of each)."""

    kind: str
    rms: float  # N per axis
    band: tuple[float, float]  # Hz
    lines: int
    start: float  # s
    stop: float | None  # s
    period: float | None = None  # s, task period whose harmonics the lines avoid
    spectrum: str = "flat"  # line amplitude law

    @classmethod
    def parse(
        cls, value: Mapping[str, Any] | None, physics_dt: float, max_rms: float
    ) -> ExcitationConfig | None:
        """Validate the ``excitation`` config value; ``None`` (excitation off) passes through.

        ``max_rms`` (N) bounds ``rms``; the band must lie inside [``MIN_BAND_HZ``, Nyquist) of
        the physics rate ``1 / physics_dt``. Raises ``ValueError`` naming the field.
        """
        if value is None:
            return None
        if not isinstance(value, Mapping):
            raise ValueError(f"excitation must be None or a dict, got {value!r}")
        unknown = sorted(set(value) - set(EXCITATION_DEFAULTS))
        if unknown:
            raise ValueError(
                f"unknown excitation key(s) {unknown}; allowed keys are {list(EXCITATION_DEFAULTS)}"
            )
        v = {**EXCITATION_DEFAULTS, **value}
        check_choice("excitation['kind']", v["kind"], EXCITATION_KINDS)
        rms = check_nonnegative("excitation['rms']", v["rms"], unit="N")
        if rms > max_rms:  # wording pinned by tests/agents/test_probing.py
            raise ValueError(
                f"excitation['rms'] must lie in [0, {max_rms}] N (max_assist_force), got {rms!r}"
            )
        lo, hi = check_interval(
            "excitation['band']",
            v["band"],
            MIN_BAND_HZ,
            0.5 / physics_dt,
            unit="Hz",
            note="the physics Nyquist frequency",
            low_closed=True,
        )
        lines = check_int("excitation['lines']", v["lines"], 1, MAX_LINES)
        start = check_nonnegative("excitation['start']", v["start"], unit="s")
        stop = check_optional_range(
            "excitation['stop']", v["stop"], start, unit="s", low_open=True, note="start"
        )
        check_choice("excitation['spectrum']", v["spectrum"], EXCITATION_SPECTRA)
        period = check_optional_range(
            "excitation['period']", v["period"], 0.0, unit="s", low_open=True
        )
        if period is not None:
            # the narrowest (lowest) slot must hold a grid point (k + ½) / period
            narrowest = lo * ((hi / lo) ** (1.0 / (2 * lines)) - 1.0)
            if narrowest * period <= 1.0:
                raise ValueError(
                    f"excitation['period'] must exceed 1 / (narrowest line slot) = "
                    f"{1.0 / narrowest:.4g} s for this band and number of lines, got {period!r}"
                )
        return cls(str(v["kind"]), rms, (lo, hi), lines, start, stop, period, str(v["spectrum"]))


def _midway(freqs: np.ndarray, lo: np.ndarray, hi: np.ndarray, period: float) -> np.ndarray:
    """Each frequency moved to the nearest ``(k + ½) / period`` inside its slot [lo, hi) (Hz)."""
    k = np.round(freqs * period - 0.5)
    first, last = np.ceil(lo * period - 0.5), np.ceil(hi * period - 0.5) - 1.0
    return (np.clip(k, first, last) + 0.5) / period


class Excitation:
    """The excitation signal of one episode, evaluated at physics samples ``k`` (t = k·dt).

    :meth:`reset` draws the episode's random parts from the env's generator and returns the
    force at sample 0; :meth:`advance` returns the forces at the next ``n`` samples (2 per
    axis). Both give (·, 2) float64 arrays in N.
    """

    def __init__(self, cfg: ExcitationConfig, physics_dt: float) -> None:
        self.cfg = cfg
        self.dt = float(physics_dt)
        self._k = 0
        if cfg.kind == "noise":
            fs = 1.0 / self.dt
            self._sos = signal.butter(2, cfg.band, btype="bandpass", fs=fs, output="sos")
            energy = impulse_energy(self._sos, int(20 * fs / cfg.band[0]) + 64)
            self._gain = cfg.rms / float(np.sqrt(energy))
            self._burn_in = int(5 * fs / cfg.band[0])

    def reset(self, rng: np.random.Generator) -> np.ndarray:
        """Draw this episode's phases/lines (or noise state); the force (1, 2) at t = 0."""
        cfg = self.cfg
        self._k = 0
        if cfg.kind == "multisine":
            edges = np.log(np.geomspace(cfg.band[0], cfg.band[1], 2 * cfg.lines + 1))
            lo = edges[:-1].reshape(cfg.lines, 2).T  # (2, lines): axis x even, y odd slots
            hi = edges[1:].reshape(cfg.lines, 2).T
            self.frequencies = np.exp(rng.uniform(lo, hi))  # Hz, (2, lines)
            self.phases = rng.uniform(0.0, 2.0 * math.pi, size=(2, cfg.lines))  # rad
            if cfg.period is not None:
                self.frequencies = _midway(self.frequencies, np.exp(lo), np.exp(hi), cfg.period)
            if cfg.spectrum == "flat":
                self.amplitude = cfg.rms * math.sqrt(2.0 / cfg.lines)  # N, every line
            else:  # ∝ 1 / slot centre (deterministic), normalised per axis to the rms
                shape = np.exp(-0.5 * (lo + hi))
                norm = np.sqrt((shape**2).sum(axis=1, keepdims=True))
                self.amplitude = cfg.rms * math.sqrt(2.0) * shape / norm  # N, (2, lines)
            self._omega = 2.0 * math.pi * self.frequencies
            return self._window(self._multisine(np.zeros(1)), np.zeros(1))
        self.frequencies = np.empty((2, 0))
        self._zi = np.zeros((self._sos.shape[0], 2, 2))
        left = self._burn_in if cfg.rms > 0.0 else 0
        while left > 0:  # in chunks: bounded memory for a low band edge
            self._filter(min(left, CHUNK), rng)
            left -= CHUNK
        self._last = self._filter(1, rng)
        return self._window(self._last.copy(), np.zeros(1))

    def advance(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """Forces (n, 2) N at the next ``n`` physics samples."""
        k0 = self._k
        self._k += n
        t = (k0 + 1 + np.arange(n, dtype=np.float64)) * self.dt
        if self.cfg.kind == "multisine":
            return self._window(self._multisine(t), t)
        return self._window(self._filter(n, rng), t)

    def _multisine(self, t: np.ndarray) -> np.ndarray:
        arg = self._omega[None] * t[:, None, None] + self.phases[None]
        if np.ndim(self.amplitude) == 0:
            return self.amplitude * np.sin(arg).sum(axis=2)
        return (self.amplitude[None] * np.sin(arg)).sum(axis=2)

    def _filter(self, n: int, rng: np.random.Generator) -> np.ndarray:
        if self.cfg.rms == 0.0:
            return np.zeros((n, 2))
        y, self._zi = signal.sosfilt(self._sos, rng.standard_normal((n, 2)), axis=0, zi=self._zi)
        return y * self._gain

    def _window(self, e: np.ndarray, t: np.ndarray) -> np.ndarray:
        cfg = self.cfg
        inside = t >= cfg.start - 1e-12
        if cfg.stop is not None:
            inside &= t < cfg.stop - 1e-12
        e[~inside] = 0.0
        return e
