"""Discontinuity detector: contact/separation found from the data, none in free space."""

from __future__ import annotations

import numpy as np
from scipy import signal

from impenv.estimators.perception import DetectorConfig, DiscontinuityDetector, ImpedancePerception


def _free_then_contact(seed: int, k_s: float = 5e4, dt: float = 2e-3):
    """A probe sliding at 3 cm/s whose PD target (200 N/m) descends at 10 cm/s through a wall at
    y = 0, then rises back: quasi-static load on the wall plus a 0.5 N step at contact and at
    separation (the impact and snap-off of the env), friction 0.3, sensor noise and
    quantisation, then the 50 Hz Butterworth on position and force (sensor contract)."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(1.2 / dt)) * dt
    target_y = 0.03 - 0.1 * np.minimum(t, 0.5) + 0.1 * np.maximum(t - 0.5, 0.0)
    load = np.where(target_y < 0.0, 0.5 - 200.0 * target_y, 0.0)  # N, zero out of contact
    y = np.where(load > 0.0, -load / k_s, target_y)
    pos = np.stack([0.03 * t, y], axis=1)
    force = np.stack([0.3 * load, -load], axis=1) + 0.015 * rng.standard_normal((len(t), 2))
    sos = signal.butter(4, 50.0, fs=1.0 / dt, output="sos")
    raw = np.concatenate([np.round(pos / 1e-5) * 1e-5, force], axis=1)
    zi = signal.sosfilt_zi(sos)[:, :, None] * raw[0][None, None, :]
    out, _ = signal.sosfilt(sos, raw, axis=0, zi=zi)
    return out[:, :2], out[:, 2:], 0.3, 0.7  # contact at 0.3 s, separation at 0.7 s


def test_detects_contact_and_separation_within_30_ms() -> None:
    for seed in range(3):
        pos, frc, t_c, t_s = _free_then_contact(seed)
        est = ImpedancePerception(2, 2e-3)
        for p, f in zip(pos, frc, strict=False):
            est.update(p, f)
        kinds = [e.kind for e in est.events]
        times = [e.time for e in est.events]
        assert kinds == ["contact", "separation"], est.events
        assert 0.0 <= times[0] - t_c <= 0.03
        assert 0.0 <= times[1] - t_s <= 0.03


def test_no_detection_in_free_space() -> None:
    rng = np.random.default_rng(5)
    dt = 2e-3
    t = np.arange(5000) * dt
    pos = np.stack([0.05 * np.cos(0.7 * t), 0.02 * np.sin(1.3 * t)], axis=1)
    noise = rng.normal(0.0, 0.015, size=(len(t), 2))
    sos = signal.butter(4, 50.0, fs=1.0 / dt, output="sos")
    frc = signal.sosfilt(sos, noise, axis=0)
    pos = signal.sosfilt(
        sos,
        np.round(pos / 1e-5) * 1e-5,
        axis=0,
        zi=signal.sosfilt_zi(sos)[:, :, None] * pos[0][None, None, :],
    )[0]
    est = ImpedancePerception(2, dt)
    for p, f in zip(pos, frc, strict=False):
        est.update(p, f)
        s = est.surface() if len(est.events) == 0 and est.n_samples % 50 == 0 else None
        assert s is None or not s.valid
    assert est.events == []


def test_detector_cusum_fires_on_a_model_change_only() -> None:
    rng = np.random.default_rng(0)
    det = DiscontinuityDetector(3, 1, 1e-8, DetectorConfig())
    x = np.stack([np.ones(800), rng.normal(size=800), rng.normal(size=800)], axis=1)
    y = x @ np.array([0.5, 2.0, -1.0]) + 0.01 * rng.normal(size=800)
    y[600:] += 3.0 * x[600:, 1]  # the slope changes at sample 600
    fired = [i for i in range(800) if det.step(x[i], y[i : i + 1], 0.99) != 0]
    assert fired and 600 <= fired[0] <= 610
