"""The x_d band under the identified posture-local stiffness (impenv.estimators.gp.posture)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from impenv.estimators.gp import IntentionEstimator
from impenv.estimators.gp.posture import PostureBand
from impenv.estimators.identification import PostureImpedance

sys.path.insert(0, str(Path(__file__).parents[1] / "identification"))
from closed_loop import simulate_posture_hand

K_BAR = np.array([[300.0, -120.0], [-120.0, 360.0]])


def _posture(slope_k: np.ndarray, cov: np.ndarray | None = None) -> PostureImpedance:
    """An affine fit around 0 with scale 0.1 m: K(x) = K̄ + Σ_i (x_i / 0.1) slope_k[i]."""
    theta = np.zeros((3, 9))
    theta[0] = [1.5, -0.5, 1.3, 25.0, -11.0, 30.0, K_BAR[0, 0], K_BAR[0, 1], K_BAR[1, 1]]
    for i in range(2):
        theta[1 + i, 6:] = [slope_k[i][0, 0], slope_k[i][0, 1], slope_k[i][1, 1]]
    return PostureImpedance(np.zeros(2), 0.1, theta, np.zeros((27, 27)) if cov is None else cov)


def test_band_is_the_first_order_error_of_a_known_local_stiffness():
    """Exact fit (no covariance): the added variance is (K̄⁻¹ ΔK(x) δ)², the first-order x_d
    error of a GP run with K̄ on a hand of stiffness K(x); it agrees with the exact error
    K(x)⁻¹ K̄ δ − δ to first order (their ratio → 1 as ΔK → 0) and is 0 where K(x) = K̄."""
    slope = np.array([[[40.0, 10.0], [10.0, -30.0]], [[-20.0, 15.0], [15.0, 50.0]]])
    x = np.array([[0.0, 0.0], [0.03, -0.02], [-0.05, 0.04]])
    dev = np.array([[2e-3, -1e-3], [1e-3, 3e-3], [-2e-3, 1e-3]])
    cov = np.broadcast_to(np.diag([1e-8, 2e-8]), (3, 2, 2)).copy()
    got = PostureBand(K_BAR, _posture(slope)).variance(x, dev, cov)
    np.testing.assert_allclose(got[0], [1e-8, 2e-8], rtol=1e-12)  # K(0) = K̄
    for i in (1, 2):
        dk = (x[i, 0] * slope[0] + x[i, 1] * slope[1]) / 0.1
        lin = np.linalg.solve(K_BAR, dk @ dev[i])
        np.testing.assert_allclose(got[i] - np.diag(cov[i]), lin**2, rtol=1e-10)
        for eps in (1e-2, 1e-3):  # the exact error of a small ΔK: first order
            exact = np.linalg.solve(K_BAR + eps * dk, K_BAR @ dev[i]) - dev[i]
            np.testing.assert_allclose(exact / eps, -lin, rtol=5 * eps * 10)


def test_band_adds_the_covariance_of_the_local_stiffness():
    """Uncertain fit, ΔK̂ = 0: the added variance equals a Monte Carlo of the linear error over
    vech K(x) ~ N(K̂(x), Σ_K(x)), with Σ_K(x) = h(x)ᵀ Σ h(x) of the fit's joint covariance."""
    rng = np.random.default_rng(3)
    A = rng.normal(size=(27, 27))
    cov = 1e-2 * A @ A.T
    cov[np.ix_(range(6, 9), range(6, 9))] += np.diag([200.0, 80.0, 300.0])  # K_0 block
    post = _posture(np.zeros((2, 2, 2)), cov)
    x = np.array([[0.02, -0.01]])
    dev = np.array([[2e-3, -1.5e-3]])
    got = PostureBand(K_BAR, post).variance(x, dev, np.zeros((1, 2, 2)))[0]
    sigma = post.stiffness_covariance_at(x)[0]
    draws = rng.multivariate_normal(np.zeros(3), sigma, 200_000)
    dk = np.stack([draws[:, [0, 1]], draws[:, [1, 2]]], axis=1)  # (n, 2, 2) symmetric
    err = -np.linalg.solve(K_BAR, (dk @ dev[0]).T).T
    np.testing.assert_allclose(got, np.mean(err**2, axis=0), rtol=0.02)


@pytest.fixture(scope="module")
def posture_hand():
    """Closed-loop runs of a hand whose K and D change ±25 % over the path (posture)."""
    return simulate_posture_hand()


def _coverage(rec, i: int, local: bool) -> tuple[float, np.ndarray]:
    """2σ coverage of x_d from 2 s after the first valid identification, and the x̂_d trace."""
    est = IntentionEstimator(
        impedance="identify", gp_every=10, robot_mass=2.0, robot_damping=6.0,
        identifier_kwargs={"posture": True, "band": (2.0, 8.0)}, local_stiffness=local,
    )  # fmt: skip
    x, v, a, u, e = rec.seed(i)
    hits, means, t_valid = [], [], None
    for s in range(0, x.shape[0], 10):
        sl = slice(s, s + 10)
        est.update_batch(x[sl], v[sl], a[sl], u[sl], excitation=e[sl])
        h = est.impedance_estimate
        if t_valid is None and h is not None and h.valid:
            t_valid = s
        if t_valid is None or s - t_valid < 2000:
            continue
        xs, vs, _, _ = est.last_state
        m, var = est.predict_desired(xs, vs)
        hits.append(np.abs(m[0] - rec.x_d[i, s + 9]) <= 2.0 * np.sqrt(var[0]))
        means.append(m[0])
    assert len(hits) > 500
    return float(np.mean(hits)), np.array(means)


def test_posture_band_widens_where_the_average_stiffness_is_wrong(posture_hand):
    """The GP runs with the identifier's average K̄ while the hand's K(x) varies with the
    position: the local-stiffness band keeps the mean and widens the band, bringing the
    coverage to the nominal range on both runs."""
    for i in range(2):
        without, m0 = _coverage(posture_hand, i, False)
        with_band, m1 = _coverage(posture_hand, i, True)
        np.testing.assert_array_equal(m0, m1)
        assert with_band >= without + 0.02
        assert 0.85 <= with_band <= 0.99
