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


def _sensor(pos: np.ndarray, force: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Quantise the position to 10 µm, then the 50 Hz 4th-order Butterworth on both."""
    sos = signal.butter(4, 50.0, fs=1.0 / dt, output="sos")
    raw = np.concatenate([np.round(pos / 1e-5) * 1e-5, force], axis=1)
    zi = signal.sosfilt_zi(sos)[:, :, None] * raw[0][None, None, :]
    out, _ = signal.sosfilt(sos, raw, axis=0, zi=zi)
    return out[:, :2], out[:, 2:]


def _bounce(seed: int, flight: float = 0.036, dt: float = 2e-3):
    """A rigid touchdown that bounces: an impact impulse (two samples, as in SlidingProbe) at
    t1 ends a 6 ms contact, the probe flies for ``flight`` s, re-contacts at t2 with a second
    impulse and stays on the wall (0.4-0.7 N load, friction 0.3) until it lifts off at 0.7 s."""
    rng = np.random.default_rng(seed)
    n = int(1.0 / dt)
    t = np.arange(n) * dt
    t1 = 0.3 + dt * rng.uniform()
    t2 = t1 + 0.006 + flight
    t_s = 0.7
    i1, i2 = np.searchsorted(t, t1), np.searchsorted(t, t2)
    fn = np.where((t >= t2) & (t < t_s), 0.4 + 0.3 * np.sin(4.0 * (t - t2)), 0.0)
    fn[i1 : i1 + 2] += (1.7, 0.8)
    fn[i2 : i2 + 2] += (1.3, 0.7)
    y = np.where(t < t1, -0.05 * (t - t1), 0.0)
    y = np.where(t >= t2, -fn / 5e4, y)
    y = np.where(t >= t_s, 0.05 * (t - t_s), y)
    pos = np.stack([0.03 * t, y], axis=1)
    force = np.stack([0.3 * fn, -fn], axis=1) + 0.015 * rng.standard_normal((n, 2))
    return *_sensor(pos, force, dt), (t1, t1 + 0.006, t2, t_s)


def _slow_liftoff(seed: int, ramp: float = 0.25, dt: float = 2e-3):
    """A soft Kelvin-Voigt surface (series stiffness 189.6 N/m, damping 1.5 Ns/m): touchdown at
    0.2 s at 5 cm/s, the load builds to 1.2 N, then the probe rises over ``ramp`` s and leaves
    the surface at 0.7 s: the force fades out (the damping zeroes it ≈ 8 ms before the
    geometric separation, as on the SlidingProbe sponge), no snap-off step."""
    rng = np.random.default_rng(seed)
    k_s, b_s = 260.0 * 700.0 / 960.0, 1.5
    n = int(1.0 / dt)
    t = np.arange(n) * dt
    t_c, t_s = 0.2, 0.7
    d_max = 1.2 / k_s
    depth = np.minimum(np.minimum(0.05 * (t - t_c), d_max), d_max * (t_s - t) / ramp)
    rate = np.gradient(depth, dt)
    fn = np.where(depth > 0.0, np.maximum(k_s * depth + b_s * rate, 0.0), 0.0)
    pos = np.stack([0.03 * t, -depth], axis=1)
    force = np.stack([0.4 * fn, -fn], axis=1) + 0.015 * rng.standard_normal((n, 2))
    return *_sensor(pos, force, dt), (t_c, t_s)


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


def test_bounce_separation_and_recontact_are_detected() -> None:
    """A re-contact 42 ms after touchdown falls inside the CUSUM hold-off; the force test must
    report the bounce (separation, re-contact) and each event within 30 ms of the truth."""
    for seed in range(3):
        pos, frc, (t1, t_b, t2, t_s) = _bounce(seed)
        est = ImpedancePerception(2, 2e-3)
        for p, f in zip(pos, frc, strict=False):
            est.update(p, f)
        kinds = [e.kind for e in est.events]
        assert kinds == ["contact", "separation", "contact", "separation"], est.events
        for e, t_true in zip(est.events, (t1, t_b, t2, t_s), strict=True):
            assert 0.0 <= e.time - t_true <= 0.03, (e, t_true)


def test_sustained_rigid_contact_is_not_split() -> None:
    """Without a flight phase (one impulse, then the load) no bounce may be reported."""
    pos, frc, (t1, _, _, t_s) = _bounce(0, flight=0.0)
    est = ImpedancePerception(2, 2e-3)
    for p, f in zip(pos, frc, strict=False):
        est.update(p, f)
    assert [e.kind for e in est.events] == ["contact", "separation"], est.events
    assert 0.0 <= est.events[0].time - t1 <= 0.03
    assert 0.0 <= est.events[1].time - t_s <= 0.03


def test_slow_liftoff_detected_promptly() -> None:
    """The force fades out on a soft surface: the lift-off must be reported after the true
    event and within 15 ms of it (the CUSUM alone needs 12-26 ms here and misses the weak
    touchdown of seed 1 without the force confirmation)."""
    for seed in range(4):
        pos, frc, (t_c, t_s) = _slow_liftoff(seed)
        est = ImpedancePerception(2, 2e-3)
        for p, f in zip(pos, frc, strict=False):
            est.update(p, f)
        assert [e.kind for e in est.events] == ["contact", "separation"], est.events
        assert 0.0 <= est.events[0].time - t_c <= 0.05  # a slow, soft touchdown
        assert 0.0 <= est.events[1].time - t_s <= 0.015, est.events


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
