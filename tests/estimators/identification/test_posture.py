"""HandImpedanceIdentifier(posture=True): a hand whose impedance changes with the position.

Data from the closed-loop simulator with K(x) and D(x) affine in the handle position. The
constant fit is pulled toward the compliant positions (the excitation moves the handle most
there), below the time average; the posture model returns the time average.
"""

from __future__ import annotations

import numpy as np
import pytest
from closed_loop import HAND_D, HAND_K, HAND_M, simulate

from impenv.estimators.identification import HandImpedanceIdentifier

BAND = (2.0, 8.0)
SLOPE = 5.0  # 1/m: K(x) = K (1 + SLOPE (x_0 + x_1)), D likewise


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


@pytest.fixture(scope="module")
def varying():
    return simulate(
        seeds=3,
        seconds=20.0,
        seed=3,
        noise_std=0.1,
        band=BAND,
        stiffness_slope=np.stack([SLOPE * HAND_K] * 2),
        damping_slope=np.stack([SLOPE * HAND_D] * 2),
    )


def test_posture_model_returns_the_time_average_where_the_constant_fit_is_biased(varying):
    const_kxx = []
    for i in range(3):
        k_avg, d_avg = varying.stiffness_mean[i], varying.damping_mean[i]
        const = HandImpedanceIdentifier(band=BAND)
        post = HandImpedanceIdentifier(band=BAND, posture=True)
        for idf in (const, post):
            idf.update_batch(*varying.seed(i))
        c, p = const.estimate(), post.estimate()
        assert c.valid and p.valid
        const_kxx.append(c.stiffness[0, 0] / k_avg[0, 0])
        assert _rel(p.stiffness, k_avg) < 0.08
        assert _rel(p.damping, d_avg) < 0.05
        assert _rel(p.mass, HAND_M) < 0.05
        assert _rel(p.stiffness, k_avg) < _rel(c.stiffness, k_avg)
    # the pitfall: the constant fit sits below the time average
    assert np.mean(const_kxx) < 0.9, const_kxx


def test_posture_model_at_a_fixed_posture_agrees_with_the_constant_fit():
    rec = simulate(seeds=1, seconds=12.0, seed=5, noise_std=0.1, band=BAND, path_amplitude=0.0)
    const = HandImpedanceIdentifier(band=BAND)
    post = HandImpedanceIdentifier(band=BAND, posture=True)
    for idf in (const, post):
        idf.update_batch(*rec.seed(0))
    c, p = const.estimate(), post.estimate()
    assert p.valid
    assert _rel(p.stiffness, HAND_K) < 0.05
    assert _rel(p.stiffness, c.stiffness) < 0.02
    assert _rel(p.mass, c.mass) < 0.02


def test_posture_flag_is_checked():
    with pytest.raises(ValueError, match="posture"):
        HandImpedanceIdentifier(posture=1)


def test_coupling_is_checked():
    for bad in ((0.0, 300.0), (1e5, -1.0), (1e5,)):
        with pytest.raises(ValueError, match="coupling"):
            HandImpedanceIdentifier(coupling=bad)


def test_single_updates_equal_one_batch_with_posture_and_coupling(varying):
    kw = {"band": BAND, "posture": True, "coupling": (1e5, 300.0)}
    one, batch = HandImpedanceIdentifier(**kw), HandImpedanceIdentifier(**kw)
    rows = [r[:6000] for r in varying.seed(0)]
    for i in range(6000):
        one.update(*(r[i] for r in rows))
    batch.update_batch(*rows)
    a, b = one.estimate(), batch.estimate()
    assert b.valid and a.n_samples == b.n_samples
    np.testing.assert_allclose(a.vector, b.vector, rtol=1e-8)
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-6)
