"""HandImpedanceIdentifier against data simulated from known (2, 2) hand matrices."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from closed_loop import HAND_D, HAND_K, HAND_M, check_calibrated, simulate
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from impenv.estimators.identification import (
    HandImpedance,
    HandImpedanceIdentifier,
    vech_indices,
)

TRUTH = np.concatenate([[m[i, j] for i, j in vech_indices(2)] for m in (HAND_M, HAND_D, HAND_K)])


def _identify(rec, i=0, **kw) -> HandImpedance:
    idf = HandImpedanceIdentifier(**kw)
    idf.update_batch(*rec.seed(i))
    return idf.estimate()


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


@pytest.fixture(scope="module")
def quiet():
    """Four 20 s runs, 1 N rms excitation, moderate motor noise."""
    return simulate(seeds=4, seconds=20.0, seed=3, noise_std=0.1)


@pytest.fixture(scope="module")
def noisy():
    """Strong motor noise (1 N): the regime where the closed-loop bias shows."""
    return simulate(seeds=1, seconds=30.0, seed=5, noise_std=1.0, excitation_rms=1.0)


def test_recovers_known_matrices(quiet):
    for i in range(4):
        est = _identify(quiet, i)
        assert est.valid
        assert _rel(est.mass, HAND_M) < 0.05
        assert _rel(est.damping, HAND_D) < 0.06
        assert _rel(est.stiffness, HAND_K) < 0.08
        for mat in (est.mass, est.damping, est.stiffness, est.covariance):
            np.testing.assert_array_equal(mat, mat.T)
        assert np.all(np.abs(est.vector - TRUTH) < 3.5 * np.sqrt(np.diag(est.covariance)))


def test_plain_least_squares_is_biased_by_the_closed_loop_iv_is_not(noisy):
    x, v, a, u, _ = noisy.seed(0)
    # plain regression u = −M ẍ − D ẋ − K x + c on the raw signals (per-axis diagonals)
    phi = np.hstack([-a, -v, -x, np.ones((len(u), 1))])
    coef, *_ = np.linalg.lstsq(phi, u, rcond=None)
    m_ols, d_ols = np.diag(coef[0:2]), np.diag(coef[2:4])
    # it is pulled to minus the robot's admittance (M_r = 2 kg, D_r = 6 Ns/m), not the hand's
    # M ≈ 1.5 kg, D ≈ 28 Ns/m: wrong signs, damping near −D_r
    assert np.all(m_ols < 0) and np.all(m_ols > -2.5)
    assert np.all(np.abs(d_ols + 6.0) < 2.5)
    est = _identify(noisy)
    assert est.valid
    se = np.sqrt(np.diag(est.covariance))
    assert np.all(np.abs(est.vector - TRUTH) < 3.5 * se)
    assert _rel(est.mass, HAND_M) < 0.15 and _rel(est.damping, HAND_D) < 0.3


def test_band_passing_alone_does_not_remove_the_bias(noisy):
    from scipy.signal import butter, sosfiltfilt

    sos = butter(4, (1.5, 30.0), "bandpass", fs=1000.0, output="sos")
    x, v, a, u, _ = (sosfiltfilt(sos, s, axis=0) for s in noisy.seed(0))
    coef, *_ = np.linalg.lstsq(np.hstack([-a, -v, -x]), u, rcond=None)
    assert _rel(coef[0:2].T, HAND_M) > 0.5  # the in-band noise still drives the loop


def test_standard_errors_cover_the_truth_at_the_nominal_rate():
    rec = simulate(seeds=120, seconds=12.0, seed=11, noise_std=0.3)
    # coverage of every estimate, no gate
    ests = [_identify(rec, i, max_relative_se=100.0) for i in range(120)]
    check_calibrated(
        ests, TRUTH, cover=(0.91, 0.985), min_cover=0.85, max_bias=0.35, std=(0.8, 1.25)
    )


@pytest.mark.parametrize("rms", [0.0, 1e-3, 1e-2])
def test_no_or_weak_excitation_is_invalid_and_wide(rms):
    rec = simulate(seeds=3, seconds=10.0, seed=7, excitation_rms=rms, noise_std=0.3)
    for i in range(3):
        est = _identify(rec, i)
        assert not est.valid
        se = np.sqrt(np.diag(est.covariance))
        assert np.all(np.isfinite(est.vector)) and np.all(np.isfinite(se))
        assert np.all(np.abs(est.vector - TRUTH) < 2.0 * se)  # never a confident wrong value
        idf = HandImpedanceIdentifier()
        np.testing.assert_allclose(est.stiffness, idf.prior[2])


def test_update_and_update_batch_agree_with_rejections_and_chunks():
    rec = simulate(seeds=1, seconds=4.0, seed=2, noise_std=0.2)
    cols = [c.copy() for c in rec.seed(0)]
    n = len(cols[0])
    rng = np.random.default_rng(0)
    cols[3][rng.choice(n, 5, replace=False)] = np.nan  # single samples: bridged
    cols[0][rng.choice(n, 3, replace=False), 1] = 50.0  # beyond the 10 m position limit
    cols[4][7] = np.inf
    cols[1][2500:2520] = np.nan  # a 20-sample gap: the filters settle again
    kw = {"block_time": 0.25, "min_blocks": 2, "max_relative_se": 10.0, "settle_time": 0.3}
    one = HandImpedanceIdentifier(**kw)
    flags = np.array([one.update(*(c[i] for c in cols)) for i in range(n)])
    batch = HandImpedanceIdentifier(**kw)
    cuts = np.sort(rng.choice(np.arange(1, n), 25, replace=False))
    used = 0
    for s, e in zip(np.r_[0, cuts], np.r_[cuts, n], strict=True):
        used += batch.update_batch(*(c[s:e] for c in cols))
    a, b = one.estimate(), batch.estimate()
    assert used == flags.sum() == a.n_samples == b.n_samples
    assert a.n_rejected == b.n_rejected == 29
    assert a.valid and b.valid
    np.testing.assert_allclose(a.vector, b.vector, rtol=1e-9, atol=0)
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-7, atol=0)
    # the settling periods: nothing accumulated during the first settle_time, nor after the gap
    settle = round(one.settle_time / one.dt)
    assert not flags[: settle + 1].any() and flags[settle + 1]
    assert not flags[2500 : 2521 + settle].any() and flags[2521 + settle]


def test_reset_forgets_everything(quiet):
    idf = HandImpedanceIdentifier()
    idf.update_batch(*quiet.seed(0))
    idf.update(*(c[0] for c in quiet.seed(1)))
    idf.reset()
    idf.update_batch(*quiet.seed(1))
    fresh = _identify(quiet, 1)
    got = idf.estimate()
    np.testing.assert_array_equal(got.vector, fresh.vector)
    assert (got.n_samples, got.n_rejected) == (fresh.n_samples, fresh.n_rejected)


def test_forgetting_follows_a_change_of_impedance():
    soft = simulate(HAND_M, HAND_D, 0.5 * HAND_K, seconds=20.0, seed=1, noise_std=0.1)
    stiff = simulate(seconds=20.0, seed=2, noise_std=0.1)
    gap = [np.full((10, 2), np.nan)] * 5  # a 10-sample gap between the runs: filters settle
    pairs = zip(soft.seed(0), gap, stiff.seed(0), strict=True)
    streams = [np.vstack([a, g, b]) for a, g, b in pairs]
    forget = HandImpedanceIdentifier(forgetting_time=3.0)
    average = HandImpedanceIdentifier()
    for idf in (forget, average):
        idf.update_batch(*streams)
    f, a = forget.estimate(), average.estimate()
    assert f.valid and a.valid and f.n_rejected == 10
    assert _rel(f.stiffness, HAND_K) < 0.12
    # the unforgetting average lies between the two halves
    assert np.all(np.diag(a.stiffness) < 0.95 * np.diag(HAND_K))
    assert np.all(np.diag(a.stiffness) > 0.55 * np.diag(HAND_K))
    assert f.n_blocks < 0.5 * a.n_blocks


def test_one_dimensional_and_three_dimensional_hands():
    m1, d1, k1 = np.array([[1.2]]), np.array([[20.0]]), np.array([[250.0]])
    rec = simulate(m1, d1, k1, seconds=15.0, seed=4, noise_std=0.1)
    est = _identify(rec, dim=1)
    assert est.valid and est.covariance.shape == (3, 3)
    assert abs(est.stiffness[0, 0] / 250.0 - 1) < 0.08 and abs(est.mass[0, 0] / 1.2 - 1) < 0.05
    m3 = np.diag([1.5, 1.3, 1.1])
    d3, k3 = 15.0 * m3 + 5.0, 200.0 * m3 + 60.0 * np.eye(3)
    rec = simulate(m3, d3, k3, seconds=20.0, seed=4, noise_std=0.05)
    est = _identify(rec, dim=3)
    assert est.valid and est.covariance.shape == (18, 18)
    assert _rel(est.stiffness, k3) < 0.1 and _rel(est.mass, m3) < 0.05


def test_standard_error_layout_matches_the_covariance(quiet):
    est = _identify(quiet)
    se = np.sqrt(np.diag(est.covariance))
    for block, mat in enumerate((est.mass_se, est.damping_se, est.stiffness_se)):
        for q, (i, j) in enumerate(vech_indices(2)):
            assert mat[i, j] == mat[j, i] == se[3 * block + q]


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"dim": 0}, "dim"),
        ({"dim": 2.5}, "dim"),
        ({"dim": 7}, "dim"),
        ({"dt": 0.0}, "dt"),
        ({"dt": float("nan")}, "dt"),
        ({"band": (0.0, 10.0)}, "band"),
        ({"band": (10.0, 5.0)}, "band"),
        ({"band": (2.0, 500.0)}, "Nyquist"),
        ({"band": "wide"}, "band"),
        ({"forgetting_time": -1.0}, "forgetting_time"),
        ({"forgetting_time": 0.5}, "forgetting_time"),
        ({"block_time": 0.1}, "block_time"),
        ({"n_instruments": 2}, "n_instruments"),
        ({"min_blocks": 1}, "min_blocks"),
        ({"max_relative_se": 0.0}, "max_relative_se"),
        ({"settle_time": -1.0}, "settle_time"),
        ({"prior": (1.0, 10.0)}, "prior"),
        ({"prior": (-1.0, 10.0, 100.0)}, "prior mass"),
        ({"prior_relative_se": float("inf")}, "prior_relative_se"),
        ({"limits": (1.0, 1.0)}, "limits"),
    ],
)
def test_bad_configuration_raises_naming_the_parameter(kwargs, name):
    with pytest.raises(ValueError, match=name):
        HandImpedanceIdentifier(**kwargs)


def test_bad_shapes_raise_before_touching_state(quiet):
    idf = HandImpedanceIdentifier()
    idf.update_batch(*(c[:3000] for c in quiet.seed(0)))
    before = idf.estimate()
    row = [c[3000] for c in quiet.seed(0)]
    bad_rows = [np.zeros(3), np.zeros((1, 2)), "a", None]
    for pos in range(5):
        for bad in bad_rows:
            args = list(row)
            args[pos] = bad
            with pytest.raises(ValueError):
                idf.update(*args)
    cols = [c[3000:3100] for c in quiet.seed(0)]
    for pos in range(5):
        for bad in (cols[pos][:50], cols[pos][:, :1], cols[pos][0]):
            args = list(cols)
            args[pos] = bad
            with pytest.raises(ValueError):
                idf.update_batch(*args)
    after = idf.estimate()
    np.testing.assert_array_equal(before.vector, after.vector)
    assert (before.n_samples, before.n_rejected) == (after.n_samples, after.n_rejected)


def test_outliers_are_skipped_or_absorbed_never_poison(quiet):
    cols = [c.copy() for c in quiet.seed(0)]
    cols[3][5000] = 1e9  # absurd force: rejected
    cols[2][6000] = np.nan  # single samples: bridged
    cols[3][7000] = 100.0  # finite, within limits: absorbed
    idf = HandImpedanceIdentifier()
    idf.update_batch(*cols)
    est = idf.estimate()
    assert est.n_rejected == 2 and est.valid
    assert np.all(np.abs(est.vector - TRUTH) < 3.5 * np.sqrt(np.diag(est.covariance)))
    cols[3][7000] = 900.0  # a large finite outlier corrupts the estimate, and its errors say so
    idf = HandImpedanceIdentifier(max_relative_se=100.0)
    idf.update_batch(*cols)
    est = idf.estimate()
    assert np.all(np.isfinite(est.covariance))
    assert np.all(np.abs(est.vector - TRUTH) < 2.0 * np.sqrt(np.diag(est.covariance)))


_finite = st.floats(-1e3, 1e3, allow_nan=False)
_any = st.one_of(_finite, st.just(float("nan")), st.just(float("inf")), st.just(1e300))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    rows=st.lists(st.lists(_any, min_size=10, max_size=10), min_size=1, max_size=60),
    split=st.integers(0, 60),
    seed=st.integers(0, 2**16),
)
def test_fuzz_streams_never_raise_or_return_nan(rows, split, seed):
    rng = np.random.default_rng(seed)
    base = rng.normal(size=(3000, 10)) * np.array([1e-3] * 6 + [1.0] * 4)
    data = np.vstack([base, np.array(rows)])
    idf = HandImpedanceIdentifier(settle_time=0.0, block_time=0.25, min_blocks=2)
    split = min(split, len(rows))
    idf.update_batch(*(data[: -split or None, 2 * k : 2 * k + 2] for k in range(5)))
    for r in data[len(data) - split :] if split else []:
        idf.update(*(r[2 * k : 2 * k + 2] for k in range(5)))
    est = idf.estimate()
    for arr in (est.mass, est.damping, est.stiffness, est.covariance):
        assert np.all(np.isfinite(arr))
    assert est.n_samples + est.n_rejected <= len(data)


def _modules(module: str) -> set[str]:
    code = f"import sys, {module}; print(' '.join(sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return set(out.stdout.split())


def test_module_adds_neither_gymnasium_nor_pymunk():
    # ``import impenv`` registers the envs with gymnasium; the identifier adds nothing of the
    # simulators (nor heavy optional dependencies).
    added = _modules("impenv.estimators.identification") - _modules("impenv")
    bad = {"gymnasium", "pymunk", "pygame", "torch", "matplotlib"}
    assert not {m.split(".")[0] for m in added} & bad
