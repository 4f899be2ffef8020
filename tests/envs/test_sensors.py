"""Sensor models: Butterworth gains measured with sinusoids, state kept, noise and ripple."""

import numpy as np
import pytest
from scipy import signal

from impenv.envs.sensors import ActuatorRipple, ButterworthLowPass, ProbeSensors, quantise

FS = 500.0  # Hz, 2 ms sensor period


def _measured_gain_db(freq: float, chunk: int = 5) -> float:
    """Run a unit sinusoid through the filter in chunks; steady-state amplitude in dB."""
    filt = ButterworthLowPass(4, 50.0, FS, channels=1)
    filt.reset(0.0)
    t = np.arange(int(4 * FS)) / FS
    x = np.sin(2 * np.pi * freq * t)[:, None]
    y = np.concatenate([filt(x[i : i + chunk]) for i in range(0, len(x), chunk)])
    tail = y[len(y) // 2 :, 0]
    # least-squares amplitude of the sinusoid at freq in the steady-state half
    tt = t[len(t) // 2 :]
    basis = np.stack([np.sin(2 * np.pi * freq * tt), np.cos(2 * np.pi * freq * tt)], axis=1)
    coef, *_ = np.linalg.lstsq(basis, tail, rcond=None)
    return 20 * np.log10(np.hypot(*coef))


def test_butterworth_gain_at_cutoff_is_minus_3db() -> None:
    assert _measured_gain_db(50.0) == pytest.approx(-3.0, abs=0.5)


def test_butterworth_gain_at_200hz_below_minus_40db() -> None:
    assert _measured_gain_db(200.0) < -40.0


def test_butterworth_passband_near_unity() -> None:
    assert _measured_gain_db(5.0) == pytest.approx(0.0, abs=0.1)


def test_filter_state_kept_across_chunks_and_causal() -> None:
    rng = np.random.default_rng(0)
    x = rng.standard_normal((200, 3))
    whole = ButterworthLowPass(4, 50.0, FS, channels=3)
    chunked = ButterworthLowPass(4, 50.0, FS, channels=3)
    y_whole = whole(x)
    y_chunks = np.concatenate([chunked(x[i : i + 7]) for i in range(0, 200, 7)])
    np.testing.assert_allclose(y_chunks, y_whole, atol=1e-12)
    # independent reference: scipy lfilter on the transfer function
    b, a = signal.butter(4, 50.0, fs=FS)
    np.testing.assert_allclose(y_whole, signal.lfilter(b, a, x, axis=0), atol=1e-9)
    # causality: an impulse at sample 50 leaves earlier outputs untouched
    imp = np.zeros((100, 1))
    imp[50] = 1.0
    y = ButterworthLowPass(4, 50.0, FS)(imp)
    assert np.all(y[:50] == 0.0) and abs(y[51, 0]) > 0.0


def test_filter_reset_starts_in_steady_state() -> None:
    filt = ButterworthLowPass(4, 50.0, FS, channels=2)
    x0 = np.array([0.123, -4.0])
    filt.reset(x0)
    y = filt(np.tile(x0, (20, 1)))
    np.testing.assert_allclose(y, np.tile(x0, (20, 1)), atol=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"order": 4, "cutoff_hz": 0.0, "sample_rate_hz": FS}, "cutoff_hz"),
        ({"order": 4, "cutoff_hz": 250.0, "sample_rate_hz": FS}, "cutoff_hz"),
        ({"order": 4, "cutoff_hz": 50.0, "sample_rate_hz": -1.0}, "sample_rate_hz"),
        ({"order": 0, "cutoff_hz": 50.0, "sample_rate_hz": FS}, "filter_order"),
    ],
)
def test_filter_validation(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        ButterworthLowPass(**kwargs)


def test_quantise() -> None:
    x = np.linspace(-0.01, 0.01, 1001) + 1.234e-7
    q = quantise(x, 1e-5)
    assert np.max(np.abs(q - x)) <= 0.5e-5 + 1e-15
    np.testing.assert_allclose(q / 1e-5, np.round(q / 1e-5), atol=1e-6)
    np.testing.assert_array_equal(quantise(x, 0.0), x)


def test_ripple_std_and_bandwidth() -> None:
    rng = np.random.default_rng(1)
    ripple = ActuatorRipple(0.02, 20.0, 1000.0)
    ripple.reset(rng)
    x = np.concatenate([ripple.sample(10, rng) for _ in range(4000)])  # 40 s at 1 kHz
    assert np.std(x, axis=0) == pytest.approx([0.02, 0.02], rel=0.1)
    f, pxx = signal.welch(x[:, 0], fs=1000.0, nperseg=1024)
    low = pxx[(f > 1) & (f < 10)].mean()
    high = pxx[(f > 100) & (f < 400)].mean()
    assert high < 1e-3 * low  # 2nd-order roll-off: >30 dB down a decade past 20 Hz
    # the two axes are independent
    assert abs(np.corrcoef(x[:, 0], x[:, 1])[0, 1]) < 0.1


def test_ripple_determinism_and_zero() -> None:
    a = ActuatorRipple(0.02, 20.0, 1000.0)
    b = ActuatorRipple(0.02, 20.0, 1000.0)
    ra, rb = np.random.default_rng(5), np.random.default_rng(5)
    a.reset(ra)
    b.reset(rb)
    np.testing.assert_array_equal(a.sample(30, ra), b.sample(30, rb))
    z = ActuatorRipple(0.0, 20.0, 1000.0)
    z.reset(ra)
    assert np.all(z.sample(10, ra) == 0.0)
    with pytest.raises(ValueError, match="ripple_std"):
        ActuatorRipple(-0.1, 20.0, 1000.0)
    with pytest.raises(ValueError, match="ripple_cutoff"):
        ActuatorRipple(0.02, 0.0, 1000.0)


def test_probe_sensors_noise_and_shared_filter() -> None:
    rng = np.random.default_rng(2)
    sens = ProbeSensors(1e-5, 0.015, 50.0, FS)
    p0, f0 = np.array([0.01, 0.02]), np.array([0.5, -1.0])
    out0 = sens.reset(p0, f0, rng)
    assert out0["position"].shape == (1, 2)
    n = 20000
    out = sens.measure(np.tile(p0, (n, 1)), np.tile(f0, (n, 1)), rng)
    assert np.std(out["force_raw"] - f0, axis=0) == pytest.approx([0.015, 0.015], rel=0.05)
    assert np.all(out["position_raw"] == quantise(p0, 1e-5))
    # filtered noise is attenuated (50 Hz of a 250 Hz band)
    assert np.all(np.std(out["force"], axis=0) < 0.6 * 0.015)
    # same filter on position and force: identical inputs give identical outputs
    clean = ProbeSensors(0.0, 0.0, 50.0, FS)
    clean.reset(np.zeros(2), np.zeros(2), rng)
    sig = np.sin(np.arange(100) / 5.0)[:, None] * np.ones((1, 2))
    o = clean.measure(sig, sig, rng)
    np.testing.assert_allclose(o["position"], o["force"], atol=1e-15)
    with pytest.raises(ValueError, match="force_noise_std"):
        ProbeSensors(1e-5, -1.0, 50.0, FS)
    with pytest.raises(ValueError, match="encoder_resolution"):
        ProbeSensors(-1e-5, 0.01, 50.0, FS)
