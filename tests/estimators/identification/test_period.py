"""HandImpedanceIdentifier with a periodic intention: differencing over the task period, and the
over-identification misfit scale of the covariance."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from closed_loop import HAND_D, HAND_K, HAND_M, check_calibrated, simulate
from scipy.signal import butter, sosfilt

from impenv.estimators.identification import HandImpedanceIdentifier, vech_indices

TRUTH = np.concatenate([[m[i, j] for i, j in vech_indices(2)] for m in (HAND_M, HAND_D, HAND_K)])
BAND = (2.0, 8.0)


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


@pytest.fixture(scope="module")
def periodic():
    """A 4 s periodic desired path with corners (harmonics inside the band), lines midway."""
    # 17.3 s: not a whole number of periods, so the plain sums do not cancel the harmonics
    return simulate(seeds=3, seconds=17.3, seed=1, noise_std=0.1, path_period=4.0, band=BAND)


def test_differencing_over_the_period_removes_the_periodic_intention(periodic):
    for i in range(3):
        plain = HandImpedanceIdentifier(band=BAND, max_relative_se=100.0)
        comb = HandImpedanceIdentifier(band=BAND, period=4.0)
        for idf in (plain, comb):
            idf.update_batch(*periodic.seed(i))
        p, c = plain.estimate(), comb.estimate()
        # without the period the in-band intention force dominates the moments: much wider
        # errors (and the gated estimate is the prior, next test)
        assert c.valid
        assert _rel(c.stiffness, HAND_K) < 0.08
        assert _rel(c.damping, HAND_D) < 0.06
        assert _rel(c.mass, HAND_M) < 0.04
        se = np.sqrt(np.diag(c.covariance))
        assert np.all(np.abs(c.vector - TRUTH) < 4.0 * se)
        assert np.all(se < 0.3 * np.sqrt(np.diag(p.covariance)))
        # one period plus the filters' settling is not accumulated
        assert c.n_samples == 17300 - round(comb.settle_time / comb.dt) - 1
        assert comb.settle_time >= 4.0


def test_gated_plain_identifier_says_invalid_on_the_periodic_intention(periodic):
    idf = HandImpedanceIdentifier(band=BAND)
    idf.update_batch(*periodic.seed(0))
    assert not idf.estimate().valid


def test_standard_errors_with_differencing_cover_near_the_nominal_rate():
    # the standard errors rest on few effective blocks (the lagged cross products are noisy):
    # their spread makes the 2-SE coverage fall a little short of 95 % (t-like tails)
    rec = simulate(seeds=80, seconds=20.0, seed=13, noise_std=0.3, path_period=3.0, band=BAND)
    ests = []
    for i in range(80):
        idf = HandImpedanceIdentifier(band=BAND, period=3.0, max_relative_se=100.0)
        idf.update_batch(*rec.seed(i))
        ests.append(idf.estimate())
    check_calibrated(ests, TRUTH, cover=(0.9, 0.99), min_cover=0.85, max_bias=0.4, std=(0.8, 1.4))


def test_update_and_update_batch_agree_with_differencing(periodic):
    cols = [c[:9000].copy() for c in periodic.seed(0)]
    cols[3][4000] = np.nan  # bridged
    kw = {"band": BAND, "period": 4.0, "block_time": 0.25, "min_blocks": 2}
    one = HandImpedanceIdentifier(**kw)
    used = sum(one.update(*(c[i] for c in cols)) for i in range(9000))
    batch = HandImpedanceIdentifier(**kw)
    cuts = np.r_[0, 13, 500, 4003, 4010, 8999, 9000]
    for s, e in itertools.pairwise(cuts):
        batch.update_batch(*(c[s:e] for c in cols))
    a, b = one.estimate(), batch.estimate()
    assert used == a.n_samples == b.n_samples > 0
    np.testing.assert_allclose(a.vector, b.vector, rtol=1e-9)
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-7)


def test_misfit_scale_widens_the_errors_of_a_model_that_does_not_fit():
    rec = simulate(seeds=4, seconds=20.0, seed=21, noise_std=0.1)
    sos = butter(1, 4.0, "lowpass", fs=1000.0, output="sos")
    ratios_ok, ratios_bad = [], []
    for i in range(4):
        x, v, a, u, e = rec.seed(i)
        # a frequency-dependent extra mass (0.6 kg below 4 Hz, none above): no constant M fits
        u_bad = u - 0.6 * sosfilt(sos, a, axis=0)
        for data, out in (((x, v, a, u, e), ratios_ok), ((x, v, a, u_bad, e), ratios_bad)):
            on = HandImpedanceIdentifier(max_relative_se=100.0)
            off = HandImpedanceIdentifier(max_relative_se=100.0, misfit_scale=False)
            for idf in (on, off):
                idf.update_batch(*data)
            out.append(
                float(
                    np.median(
                        np.diag(on.estimate().covariance) / np.diag(off.estimate().covariance)
                    )
                )
            )
    assert max(ratios_ok) < 2.0  # a fitting model is left (nearly) alone
    assert min(ratios_bad) > 3.0 * max(ratios_ok)


@pytest.mark.parametrize("period", [0.0, -1.0, float("nan"), 1.0, 1e4])
def test_bad_period_raises_naming_it(period):
    with pytest.raises(ValueError, match="period"):
        HandImpedanceIdentifier(period=period)
