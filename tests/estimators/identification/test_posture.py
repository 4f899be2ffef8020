"""HandImpedanceIdentifier(posture=True): a hand whose impedance changes with the position.

Data from the closed-loop simulator with K(x) and D(x) affine in the handle position. The
constant fit is pulled toward the compliant positions (the excitation moves the handle most
there), below the time average; the posture model returns the time average, and its affine fit
(``HandImpedance.posture``) the matrices at each position with covering errors.
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from closed_loop import HAND_D, HAND_K, HAND_M, simulate

from impenv.estimators.identification import (
    HandImpedanceIdentifier,
    PostureImpedance,
    vech_indices,
)

BAND = (2.0, 8.0)
SLOPE = 5.0  # 1/m: K(x) = K (1 + SLOPE (x_0 + x_1)), D likewise


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def _sloped(seeds: int, **extra):
    """Closed-loop runs (20 s) of the hand whose K changes by ``SLOPE`` over the path; ``extra``
    further :func:`simulate` arguments."""
    return simulate(
        seeds=seeds, seconds=20.0, seed=3, noise_std=0.1, band=BAND,
        stiffness_slope=np.stack([SLOPE * HAND_K] * 2), **extra,
    )  # fmt: skip


@pytest.fixture(scope="module")
def varying():
    return _sloped(3, damping_slope=np.stack([SLOPE * HAND_D] * 2))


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
    for bad in (1, "cubic", None):
        with pytest.raises(ValueError, match="posture"):
            HandImpedanceIdentifier(posture=bad)
    with pytest.raises(ValueError, match="posture='quadratic' needs dim <= 2"):
        HandImpedanceIdentifier(dim=3, posture="quadratic")
    HandImpedanceIdentifier(dim=1, posture="quadratic")


def test_coupling_is_checked():
    for bad in ((0.0, 300.0), (1e5, -1.0), (1e5,)):
        with pytest.raises(ValueError, match="coupling"):
            HandImpedanceIdentifier(coupling=bad)


@pytest.mark.parametrize("posture", [True, "quadratic"])
def test_single_updates_equal_one_batch_with_posture_and_coupling(varying, posture):
    kw = {"band": BAND, "posture": posture, "coupling": (1e5, 300.0)}
    one, batch = HandImpedanceIdentifier(**kw), HandImpedanceIdentifier(**kw)
    rows = [r[:6000] for r in varying.seed(0)]
    for i in range(6000):
        one.update(*(r[i] for r in rows))
    batch.update_batch(*rows)
    a, b = one.estimate(), batch.estimate()
    assert b.valid and a.n_samples == b.n_samples
    np.testing.assert_allclose(a.vector, b.vector, rtol=1e-8)
    np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-6)


def _truth_at(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The simulator's D(x), K(x) (n, 2, 2) at positions ``pts`` (n, 2)."""
    gain = (1.0 + SLOPE * pts.sum(axis=1))[:, None, None]
    return HAND_D[None] * gain, HAND_K[None] * gain


def _quartile_points(x: np.ndarray) -> np.ndarray:
    """The four corners of the inter-quartile box of the visited positions, and their mean."""
    lo, hi = np.percentile(x, 25, axis=0), np.percentile(x, 75, axis=0)
    return np.array([lo, hi, [lo[0], hi[1]], [hi[0], lo[1]], x.mean(axis=0)])


@pytest.mark.parametrize(("posture", "groups"), [(True, 3), ("quadratic", 6)])
def test_posture_fit_averaged_over_the_visited_positions_is_the_reported_average(
    varying, posture, groups
):
    cols = [c.copy() for c in varying.seed(0)]
    cols[3][[4000, 9000]] = np.nan  # rejected: their positions are not visited ones
    idf = HandImpedanceIdentifier(band=BAND, posture=posture)
    idf.update_batch(*cols)
    est = idf.estimate()
    assert est.valid and est.posture is not None and est.n_rejected == 2
    visited = np.delete(cols[0], [4000, 9000], axis=0)
    mats = est.posture.at(visited)
    for local, avg in zip(mats, (est.mass, est.damping, est.stiffness), strict=True):
        np.testing.assert_array_equal(local, np.swapaxes(local, 1, 2))
        np.testing.assert_allclose(local.mean(axis=0), avg, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(est.posture.center, cols[0][0])
    post = est.posture
    assert post.theta.shape == (groups, 9) and post.covariance.shape == (9 * groups,) * 2
    if posture == "quadratic":  # the quadratic features carry K only: M, D rows exactly 0
        md = (np.arange(3, 6)[:, None] * 9 + np.arange(6)).ravel()
        assert not post.theta[3:, :6].any() and not post.covariance[md].any()
        assert np.all(
            np.diag(post.covariance)[(np.arange(3, 6)[:, None] * 9 + np.arange(6, 9))] > 0
        )


def test_affine_fit_recovers_the_position_dependent_matrices(varying):
    for i in range(3):
        idf = HandImpedanceIdentifier(band=BAND, posture=True)
        idf.update_batch(*varying.seed(i))
        est = idf.estimate()
        pts = _quartile_points(varying.x[i])
        m_at, d_at, k_at = est.posture.at(pts)
        d_true, k_true = _truth_at(pts)
        for j in range(len(pts)):
            assert _rel(k_at[j], k_true[j]) < 0.15
            assert _rel(d_at[j], d_true[j]) < 0.08
            assert _rel(m_at[j], HAND_M) < 0.08
        # the slope is real: at the stiff and the compliant corner the local K beats the average
        for j in (0, 1):
            assert _rel(k_at[j], k_true[j]) < 0.5 * _rel(est.stiffness, k_true[j])


@pytest.mark.parametrize("posture", [True, "quadratic"])
def test_stiffness_covariance_at_a_position_covers_at_the_nominal_rate(posture):
    n = 60
    rec = simulate(
        seeds=n,
        seconds=30.0,
        seed=21,
        noise_std=0.3,
        band=BAND,
        stiffness_slope=np.stack([SLOPE * HAND_K] * 2),
        damping_slope=np.stack([SLOPE * HAND_D] * 2),
    )
    rows, cols = np.array(vech_indices(2)).T
    z = []
    for i in range(n):
        idf = HandImpedanceIdentifier(band=BAND, posture=posture, max_relative_se=100.0)
        idf.update_batch(*rec.seed(i))
        post = idf.estimate().posture
        pts = _quartile_points(rec.x[i])
        err = (post.at(pts)[2] - _truth_at(pts)[1])[:, rows, cols]
        cov = post.stiffness_covariance_at(pts)
        z.append(err / np.sqrt(np.diagonal(cov, axis1=1, axis2=2)))
    z = np.array(z).reshape(n, -1)  # 5 points x 3 entries
    rate = np.mean(np.abs(z) < 2.0, axis=0)
    assert 0.88 <= rate.mean() <= 0.99, rate
    assert np.all(rate >= 0.8), rate
    assert np.all(np.abs(z.mean(axis=0)) < 0.55), z.mean(axis=0)
    assert np.all((z.std(axis=0) > 0.75) & (z.std(axis=0) < 1.35)), z.std(axis=0)


def test_posture_fit_is_none_for_the_constant_model_and_when_not_valid():
    rec = simulate(seeds=1, seconds=12.0, seed=5, noise_std=0.1, band=BAND)
    const = HandImpedanceIdentifier(band=BAND)
    const.update_batch(*rec.seed(0))
    assert const.estimate().valid and const.estimate().posture is None
    silent = simulate(seeds=1, seconds=12.0, seed=5, noise_std=0.1, band=BAND, excitation_rms=0.0)
    idf = HandImpedanceIdentifier(band=BAND, posture=True)
    idf.update_batch(*silent.seed(0))
    assert not idf.estimate().valid and idf.estimate().posture is None


def test_posture_fit_pickles_and_checks_its_positions(varying):
    idf = HandImpedanceIdentifier(band=BAND, posture=True)
    idf.update_batch(*(r[:10000] for r in varying.seed(0)))
    copy = pickle.loads(pickle.dumps(idf))
    rest = [r[10000:] for r in varying.seed(0)]
    idf.update_batch(*rest)
    copy.update_batch(*rest)
    a, b = idf.estimate(), pickle.loads(pickle.dumps(copy.estimate()))
    np.testing.assert_array_equal(a.posture.theta, b.posture.theta)
    np.testing.assert_array_equal(a.posture.covariance, b.posture.covariance)
    pts = varying.x[0][:5]
    assert a.posture.stiffness_covariance_at(pts).shape == (5, 3, 3)
    for bad in (np.zeros(2), np.zeros((4, 3)), [["a", "b"]]):
        with pytest.raises(ValueError, match="x"):
            a.posture.at(bad)


def test_quadratic_stiffness_recovers_a_curved_stiffness_that_the_affine_fit_misses():
    curvature = np.zeros((2, 2, 2, 2))
    curvature[0, 0] = curvature[1, 1] = 60.0 * HAND_K  # K(x) += 60 |x|² K (per m²)
    rec = _sloped(4, stiffness_curvature=curvature)
    errors = {True: [], "quadratic": []}
    for i in range(4):
        mean = rec.x[i].mean(axis=0, keepdims=True)
        k_true = HAND_K * (1.0 + SLOPE * mean.sum() + 60.0 * (mean**2).sum())
        for posture, errs in errors.items():
            idf = HandImpedanceIdentifier(band=BAND, posture=posture)
            idf.update_batch(*rec.seed(i))
            est = idf.estimate()
            assert est.valid
            errs.append(_rel(est.posture.at(mean)[2][0], k_true))
            if posture == "quadratic":
                assert _rel(est.stiffness, rec.stiffness_mean[i]) < 0.07
    assert max(errors["quadratic"]) < 0.1, errors
    assert np.mean(errors["quadratic"]) < 0.7 * np.mean(errors[True]), errors


# ---------------------------------------------------------------- PostureImpedance.fit
def _known_model(x: np.ndarray) -> PostureImpedance:
    """K quadratic, M and D affine around the mean of ``x`` (scale 0.1 m), no covariance."""
    rng = np.random.default_rng(8)
    theta = np.zeros((6, 9))
    theta[0] = [1.6, -0.5, 1.3, 25.0, -11.0, 30.0, 300.0, -135.0, 360.0]
    theta[1:3] = rng.normal(scale=0.1, size=(2, 9)) * np.abs(theta[0])
    theta[3:, 6:] = rng.normal(scale=0.05, size=(3, 3)) * np.abs(theta[0, 6:])
    return PostureImpedance(x.mean(axis=0), 0.1, theta, np.zeros((54, 54)), True)


def test_fit_recovers_a_known_posture_model_and_declares_one_scale_per_matrix():
    """Matrices sampled from a known model (K quadratic, M and D affine) at scattered positions:
    the least squares returns its θ; the covariance is the declared relative scale of each
    matrix, so vech X(x) has covariance s_X² vech X(x) vech X(x)ᵀ at every position, which a
    Monte Carlo over X(x) (1 + ε_X) reproduces; M, D and K are independent."""
    x = np.random.default_rng(2).uniform(-0.06, 0.06, size=(300, 2)) + np.array([0.02, -0.01])
    truth = _known_model(x)
    fit = PostureImpedance.fit(x, *truth.at(x), rel_std=(0.1, 0.3, 0.2))
    np.testing.assert_allclose(fit.center, x.mean(axis=0))
    np.testing.assert_allclose(fit.theta, truth.theta, atol=1e-9)
    probe = np.array([[0.05, 0.03], [-0.04, 0.0]])
    cov = fit.covariance_at(probe)
    vec = truth.vector_at(probe)
    eps = np.random.default_rng(4).normal(size=(100_000, 3)) * [0.1, 0.3, 0.2]
    for n in range(2):
        mc = np.cov((vec[n] * (1.0 + np.repeat(eps, 3, axis=1))).T)
        scale = np.sqrt(np.outer(np.diag(mc), np.diag(mc)))
        np.testing.assert_array_less(np.abs(cov[n] - mc), 0.02 * scale)
    assert np.all(cov[:, :3, 3:] == 0) and np.all(cov[:, 3:6, 6:] == 0)
    np.testing.assert_allclose(
        fit.stiffness_covariance_at(probe), 0.04 * np.einsum("na,nb->nab", vec[:, 6:], vec[:, 6:])
    )


def test_fit_affine_model_leaves_the_quadratic_curvature_out():
    """``quadratic=False``: the affine fit of a quadratic K is its least-squares plane (3
    features), not the truth; the quadratic fit is exact on the same data."""
    x = np.random.default_rng(5).uniform(-0.05, 0.05, size=(200, 2))
    truth = _known_model(x)
    mats = truth.at(x)
    affine = PostureImpedance.fit(x, *mats, quadratic=False)
    assert affine.theta.shape == (3, 9) and not affine.quadratic
    err = np.abs(affine.at(x)[2] - mats[2]).max()
    assert err > 1.0
    assert np.abs(PostureImpedance.fit(x, *mats).at(x)[2] - mats[2]).max() < 1e-8


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"x": np.zeros((10, 2, 1))}, "x must"),
        ({"x": np.full((50, 2), np.nan)}, "x must"),
        ({"stiffness": np.ones((50, 2, 3))}, "stiffness must"),
        ({"damping": np.tile([[1.0, 2.0], [0.0, 1.0]], (50, 1, 1))}, "damping must"),
        ({"rel_std": -0.1}, "rel_std"),
        ({"rel_std": (0.1, 0.2)}, "rel_std"),
        ({"rel_std": "0.2"}, "rel_std"),
        ({"scale": 0.0}, "scale"),
        ({"x": np.linspace(0, 1, 100).reshape(50, 2)}, "span"),
    ],
)
def test_fit_rejects_bad_input(change, match):
    x = np.random.default_rng(1).uniform(-0.05, 0.05, size=(50, 2))
    args = dict(zip(("mass", "damping", "stiffness"), _known_model(x).at(x), strict=True))
    args = {"x": x, **args, **change}
    with pytest.raises(ValueError, match=match):
        PostureImpedance.fit(**args)
