"""LocalStiffnessBand (impenv.estimators.gp.posture): the x_d band under an identified posture fit
of the stiffness with a general covariance, against independent truth: Gaussian moments for the
rule, the exact error of a known local stiffness, a Monte Carlo over the fit's Gaussian and a
one-dimensional Gauss-Hermite reference; the first-order band
(first_order_band.py) is the broken variant."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from first_order_band import first_order_variance

from impenv.estimators.gp import posture
from impenv.estimators.gp.posture import LocalStiffnessBand, gaussian_rule
from impenv.estimators.identification import PostureImpedance

K_BAR = np.array([[300.0, -120.0], [-120.0, 360.0]])
KV = np.array([K_BAR[0, 0], K_BAR[0, 1], K_BAR[1, 1]])
SOFT = -0.4 * KV  # K̂(x) = K̄ (1 − 0.4 x_0 / 0.1): more compliant toward +x_0


def _posture(k_cov: np.ndarray | None = None, slope: np.ndarray = SOFT) -> PostureImpedance:
    """Affine fit around 0, scale 0.1 m, K slope ``slope`` along x_0; ``k_cov`` (3·3, 3·3) the
    covariance of the K blocks (feature-major), the M and D blocks exact."""
    theta = np.zeros((3, 9))
    theta[0] = [1.5, -0.5, 1.3, 25.0, -11.0, 30.0, *KV]
    theta[1, 6:] = slope
    cov = np.zeros((3, 9, 3, 9))
    if k_cov is not None:
        cov[:, 6:, :, 6:] = k_cov.reshape(3, 3, 3, 3)
    return PostureImpedance(np.zeros(2), 0.1, theta, cov.reshape(27, 27))


def _k_cov(rng, sd: float) -> np.ndarray:
    """A full-rank covariance of the K blocks, entries of K_0 with standard deviation ~``sd``
    N/m, the slope blocks half of it, all correlated."""
    B = rng.normal(size=(9, 9))
    C = B @ B.T
    scale = np.repeat([sd, 0.5 * sd, 0.5 * sd], 3) / np.sqrt(np.diag(C))
    return C * np.outer(scale, scale)


def _exact(k: np.ndarray, dev: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """((A − I) δ)² + diag(A cov Aᵀ), A = k⁻¹ K̄, for one stiffness ``k`` (2, 2)."""
    A = np.linalg.solve(k, K_BAR)
    return (A @ dev - dev) ** 2 + np.diag(A @ cov @ A.T)


def _gauss_moment(powers: tuple[int, ...]) -> float:
    """E[Π ξ_i^p_i] for ξ ~ N(0, I): Π (p − 1)!! for even p, 0 if any p is odd."""
    out = 1.0
    for p in powers:
        out *= 0.0 if p % 2 else float(math.prod(range(p - 1, 0, -2)))
    return out


@pytest.mark.parametrize(("q", "degree"), [(3, 5), (6, 3)])
def test_rule_integrates_gaussian_moments(q, degree):
    """Every monomial up to the rule's degree has its N(0, I) moment; weights positive, sum 1.
    The degree-3 rule of q = 3 (broken variant for dim 2) misses E[ξ_0² ξ_1²] = 1."""
    points, weights = gaussian_rule(q)
    assert np.all(weights > 0)
    np.testing.assert_allclose(weights.sum(), 1.0, rtol=1e-14)
    for powers in itertools.product(range(degree + 1), repeat=q):
        if sum(powers) <= degree:
            got = weights @ np.prod(points ** np.array(powers), axis=1)
            assert got == pytest.approx(_gauss_moment(powers), abs=1e-12), powers
    cubature = np.sqrt(3.0) * np.vstack([np.eye(3), -np.eye(3)])
    assert np.mean(cubature[:, 0] ** 2 * cubature[:, 1] ** 2) == 0.0  # != 1
    with pytest.raises(ValueError, match="q must be an integer >= 1"):
        gaussian_rule(0)


def test_exact_fit_gives_the_exact_error_of_the_local_stiffness():
    """No covariance: the band is the exact error ((A − I) δ)² + diag(A cov Aᵀ) of a GP run
    with K̄ on a hand of stiffness K̂(x); the first-order band understates it where the arm is
    more compliant than K̄ and both are the GP's variance where K̂(x) = K̄."""
    post = _posture()
    x = np.array([[0.05, 0.01], [-0.05, 0.0], [0.0, 0.03]])  # soft, stiff, K̂ = K̄
    dev = np.array([[2e-3, -1e-3], [1e-3, 2e-3], [-1e-3, 1e-3]])
    cov = np.broadcast_to(np.diag([4e-8, 9e-8]), (3, 2, 2)).copy()
    got = LocalStiffnessBand(K_BAR, post).variance(x, dev, cov)
    k = post.at(x)[2]
    for r in range(3):
        np.testing.assert_allclose(got[r], _exact(k[r], dev[r], cov[r]), rtol=1e-10)
    np.testing.assert_allclose(got[2], [4e-8, 9e-8], rtol=1e-10)
    first = first_order_variance(K_BAR, post, x, dev, cov)
    assert np.all(first[0] < 0.8 * got[0])


def test_band_matches_a_monte_carlo_over_the_fit_gaussian():
    """vech K(x) ~ N(vech K̂(x), Σ_K(x)) (entries ~10 % of K̄) and the GP's posterior ν ~ N(0,
    cov): the second moment of K(x)⁻¹ K̄ (δ + ν) − δ equals the band on a compliant and a stiff
    row; the first-order band and the band without the fit's spread understate it."""
    rng = np.random.default_rng(7)
    post = _posture(_k_cov(rng, 30.0))
    x = np.array([[0.05, 0.02], [-0.04, -0.01]])
    dev = np.array([[2e-3, -1.5e-3], [1e-3, 2e-3]])
    cov = np.broadcast_to(np.diag([4e-8, 9e-8]), (2, 2, 2)).copy()
    got = LocalStiffnessBand(K_BAR, post).variance(x, dev, cov)
    no_spread = LocalStiffnessBand(K_BAR, _posture()).variance(x, dev, cov)
    first = first_order_variance(K_BAR, post, x, dev, cov)
    kv, sigma = post.vector_at(x)[:, 6:], post.stiffness_covariance_at(x)
    n = 400_000
    for r in range(2):
        draws = rng.multivariate_normal(kv[r], sigma[r], n)
        k = np.stack([draws[:, [0, 1]], draws[:, [1, 2]]], axis=1)
        assert np.all(np.linalg.eigvalsh(k) > 0)  # the Gaussian stays positive definite
        nu = rng.multivariate_normal(np.zeros(2), cov[r], n)
        err = np.linalg.solve(k, ((dev[r] + nu) @ K_BAR)[:, :, None])[:, :, 0] - dev[r]
        truth = np.mean(err**2, axis=0)
        np.testing.assert_allclose(got[r], truth, rtol=0.02)
        assert np.all(no_spread[r] < 0.9 * truth)
    assert np.all(first[0] < 0.85 * got[0])


def test_rank_one_spread_is_the_one_dimensional_gauss_hermite_rule():
    """A declared-scale covariance, Σ_K(x) = s² vech K̂(x) vech K̂(x)ᵀ (rank one): the band is
    the 3-point Gauss-Hermite rule over K = (1 + s ξ) K̂(x) (the factor's zero pivots drop the
    other directions) and within 0.5 % of a 60-point rule."""
    rng = np.random.default_rng(2)
    x = rng.uniform(-0.06, 0.06, size=(200, 2))
    soft = 1.0 - 4.0 * x[:, 0]
    mats = (np.broadcast_to(np.eye(2), (200, 2, 2)), np.broadcast_to(0.05 * K_BAR, (200, 2, 2)))
    fit = PostureImpedance.fit(x, *mats, soft[:, None, None] * K_BAR, rel_std=0.1)
    post = PostureImpedance(fit.center, fit.scale, fit.theta, fit.covariance, fit.quadratic)
    q = np.array([[0.05, 0.0], [-0.03, 0.02]])
    dev = np.array([[2e-3, -1e-3], [1e-3, 2e-3]])
    cov = np.broadcast_to(np.diag([4e-8, 9e-8]), (2, 2, 2)).copy()
    got = LocalStiffnessBand(K_BAR, post).variance(q, dev, cov)
    k = post.at(q)[2]
    for nodes, rtol in ((3, 1e-10), (60, 5e-3)):
        z, w = np.polynomial.hermite_e.hermegauss(nodes)
        w = w / w.sum()
        for r in range(2):
            want = sum(
                wi * _exact((1 + 0.1 * zi) * k[r], dev[r], cov[r])
                for zi, wi in zip(z, w, strict=True)
            )
            np.testing.assert_allclose(got[r], want, rtol=rtol)


def test_points_outside_the_positive_definite_cone():
    """A spread that reaches the cone's boundary (the Gaussian compliance, below): finite, at
    least the no-spread band; a local stiffness K̂(x) outside the cone: infinite."""
    rng = np.random.default_rng(4)
    post = _posture(_k_cov(rng, 200.0))
    x = np.array([[0.05, 0.02]])
    dev, cov = np.array([[2e-3, -1e-3]]), np.diag([4e-8, 9e-8])[None]
    band = LocalStiffnessBand(K_BAR, post)
    h = post.features(x)[0]
    kv = h @ post.theta[:, 6:]
    S = post.stiffness_covariance_at(x)[0]
    pts = kv + np.einsum("ab,sb->sa", np.linalg.cholesky(S), gaussian_rule(3)[0])
    assert np.any(pts[:, 0] * pts[:, 2] - pts[:, 1] ** 2 <= 0)  # some points leave the cone
    got = band.variance(x, dev, cov)
    assert np.all(np.isfinite(got))
    one = band.variance_one(x[0].tolist(), dev[0].tolist(), cov[0].tolist())
    np.testing.assert_allclose(one, got[0], rtol=1e-9)  # the one-row path's per-point check
    assert np.all(got > LocalStiffnessBand(K_BAR, _posture()).variance(x, dev, cov))
    inverted = _posture(1e-6 * np.eye(9), slope=-3.0 * KV)  # K̂(0.05) = −0.5 K̄
    assert np.all(np.isinf(LocalStiffnessBand(K_BAR, inverted).variance(x, dev, cov)))
    one = LocalStiffnessBand(K_BAR, inverted).variance_one([0.05, 0.02], [2e-3, -1e-3], cov[0])
    assert np.all(np.isinf(one))


def _random_band(rng, dim: int, quadratic: bool, spread: float) -> LocalStiffnessBand:
    q = dim * (dim + 1) // 2
    groups = 1 + dim + (q if quadratic else 0)
    K = np.diag(rng.uniform(250.0, 400.0, dim))
    K[0, -1] = K[-1, 0] = 30.0
    theta = np.zeros((groups, 3 * q))
    iu = np.triu_indices(dim)
    theta[0, 2 * q :] = K[iu]
    theta[1:, 2 * q :] = rng.normal(0.0, 20.0, (groups - 1, q))
    theta[:, : 2 * q] = rng.normal(size=(groups, 2 * q))
    A = rng.normal(size=(groups * 3 * q, groups * 3 * q))
    cov = A @ A.T
    cov *= spread**2 / np.max(np.diag(cov))
    post = PostureImpedance(rng.normal(0, 0.01, dim), 0.1, theta, cov, quadratic)
    return LocalStiffnessBand(0.9 * K, post)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("quadratic", [False, True])
@pytest.mark.parametrize("spread", [0.0, 10.0, 120.0])
def test_one_row_band_equals_the_batch_formula(dim, quadratic, spread, monkeypatch):
    """variance_one equals variance at rtol 1e-9 (no spread, a moderate and a wide one); the
    one-row path with the degree-3 rule (broken) does not."""
    rng = np.random.default_rng(dim + 10 * quadratic + int(spread))
    band = _random_band(rng, dim, quadratic, spread)
    n = 6
    x = rng.uniform(-0.08, 0.08, (n, dim))
    dev = rng.normal(0, 2e-3, (n, dim))
    L = rng.normal(0, 1e-4, (n, dim, dim))
    cov = L @ L.transpose(0, 2, 1)
    batch = band.variance(x, dev, cov)
    assert np.all(np.isfinite(batch))
    for i in range(n):
        one = band.variance_one(x[i].tolist(), dev[i].tolist(), cov[i].tolist())
        np.testing.assert_allclose(one, batch[i], rtol=1e-9)
    if dim == 2 and 0 < spread < 100:  # the one-row cubature with the degree-3 rule (broken)
        eye = np.eye(3)
        degree3 = (np.sqrt(3.0) * np.vstack([eye, -eye]), np.full(6, 1 / 6))
        monkeypatch.setattr(posture, "gaussian_rule", lambda q: degree3)
        broken = LocalStiffnessBand(band.stiffness, band.posture)
        rows = [broken.variance_one(x[i].tolist(), dev[i].tolist(), cov[i].tolist())
                for i in range(n)]  # fmt: skip
        assert not np.allclose(rows, batch, rtol=1e-6, atol=0.0)


def test_wide_spread_is_the_gaussian_compliance_not_a_singular_cubature(monkeypatch):
    """A fit whose spread of K(x) is as large as K̂(x)'s smallest eigenvalue (a short probing
    phase, far from the probed positions): the rule's points come near singular stiffness,
    where a Gaussian K has no finite compliance moments. The band is then the second moment
    under the fit's Gaussian carried to the compliance (C ~ N(K̂⁻¹, J Σ_K Jᵀ), J_q = −K̂⁻¹ E_q
    K̂⁻¹): it matches a Monte Carlo over that Gaussian, one row equals the batch, and forcing the
    cubature there (broken) inflates the band more than tenfold."""
    rng = np.random.default_rng(11)
    post = _posture(_k_cov(rng, 150.0))
    x = np.array([[0.06, 0.01], [-0.05, 0.03]])
    dev = np.array([[2e-3, -1e-3], [1e-3, 2e-3]])
    cov = np.broadcast_to(np.diag([4e-8, 9e-8]), (2, 2, 2)).copy()
    band = LocalStiffnessBand(K_BAR, post)
    got = band.variance(x, dev, cov)
    khat, S = post.at(x)[2], post.stiffness_covariance_at(x)
    n = 400_000
    for r in range(2):
        C = np.linalg.inv(khat[r])
        J = np.stack([(-C @ E @ C)[[0, 0, 1], [0, 1, 1]] for E in _basis()], axis=1)
        draws = rng.multivariate_normal(C[[0, 0, 1], [0, 1, 1]], J @ S[r] @ J.T, n)
        Cs = np.stack([draws[:, [0, 1]], draws[:, [1, 2]]], axis=1)
        nu = rng.multivariate_normal(np.zeros(2), cov[r], n)
        err = np.einsum("nij,nj->ni", Cs, (dev[r] + nu) @ K_BAR) - dev[r]
        np.testing.assert_allclose(got[r], np.mean(err**2, axis=0), rtol=0.02)
        one = band.variance_one(x[r].tolist(), dev[r].tolist(), cov[r].tolist())
        np.testing.assert_allclose(one, got[r], rtol=1e-9)
    monkeypatch.setattr(posture, "CUBATURE_FLOOR", -np.inf)
    forced = LocalStiffnessBand(K_BAR, post).variance(x, dev, cov)
    assert np.all(forced.max(axis=1) > 10.0 * got.max(axis=1))


def _basis() -> list[np.ndarray]:
    """The symmetric unit matrices E_q of vech order (k00, k01, k11)."""
    return [np.array([[1.0, 0.0], [0.0, 0.0]]), np.array([[0.0, 1.0], [1.0, 0.0]]),
            np.array([[0.0, 0.0], [0.0, 1.0]])]  # fmt: skip
