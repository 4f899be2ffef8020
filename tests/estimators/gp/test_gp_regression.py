"""Exact GP regression and the x_d posterior: calibration, closed forms, jitter, bad samples."""

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from impenv.estimators._linalg import cholesky_jitter
from impenv.estimators.gp.impedance import ImpedanceModel
from impenv.estimators.gp.inputs import GPInputs, theta_path
from impenv.estimators.gp.kernels import SquaredExponential
from impenv.estimators.gp.naive import NaiveModel
from impenv.estimators.gp.regression import ExactGP


def rff(k: SquaredExponential, p: int, n_feat: int, rng: np.random.Generator):
    """One random-Fourier-feature sample of GP(0, k) (near-Gaussian for many features) with the
    analytic first and second time derivatives along a theta path."""
    W = rng.normal(size=(n_feat, p)) * np.sqrt(2.0 * k.weights(p))
    phi = rng.uniform(0, 2 * np.pi, n_feat)
    a = rng.normal(size=n_feat) * np.sqrt(2.0 * k.variance / n_feat)

    def f(th, dth, ddth):
        g = th @ W.T + phi
        wd, wdd = dth @ W.T, ddth @ W.T
        return np.cos(g) @ a, -(np.sin(g) * wd) @ a, -(np.cos(g) * wd**2 + np.sin(g) * wdd) @ a

    return f


def test_xd_posterior_calibrated_on_prior_data():
    """Forces generated exactly by the model (x_d ~ GP prior via RFF, deterministic impedance,
    equilibrium prior, theta = x, noise): the posterior of x_d and of xdot_d at test points has
    2-sigma coverage ~95 % and z-scores ~ N(0, 1), and is much narrower than the prior."""
    rng = np.random.default_rng(0)
    model = ImpedanceModel(
        dim=1,
        mu_m=2.0,
        mu_d=15.0,
        mu_k=300.0,
        k_xd=SquaredExponential(1e-4, 0.02),
        noise_variance=0.05,
    )
    t = np.sort(rng.uniform(0, 4, 40))[:, None]
    x = 0.035 * np.sin(2 * t) + 0.01 * np.sin(5 * t)
    xd = 0.07 * np.cos(2 * t) + 0.05 * np.cos(5 * t)
    xdd = -0.14 * np.sin(2 * t) - 0.25 * np.sin(5 * t)
    A = GPInputs(x, xd, xdd)
    S = GPInputs(
        np.linspace(-0.035, 0.035, 6)[:, None],
        np.linspace(-0.08, 0.08, 6)[::-1, None],
        np.zeros((6, 1)),
    )
    PA, PS = theta_path(A, "position"), theta_path(S, "position")
    z_pos, z_vel, ratio = [], [], []
    for _ in range(250):
        f = rff(model.k_xd, 1, 400, rng)
        e, ed, edd = f(PA.theta, PA.dtheta, PA.ddtheta)
        y = 300.0 * e + 15.0 * ed + 2.0 * edd + rng.normal(0, np.sqrt(0.05), 40)
        fs, dfs, _ = f(PS.theta, PS.dtheta, PS.ddtheta)
        gp = ExactGP(model).fit(A, y)
        mean, std = gp.predict_desired(S)
        z_pos.append((S.x[:, 0] + fs - mean) / std)
        ratio.append(std / np.sqrt(model.prior_var_xd(S)))
        vmean, vstd = gp.predict_desired_velocity(S)
        z_vel.append((S.xdot[:, 0] + dfs - vmean) / vstd)
    for z in (np.concatenate(z_pos), np.concatenate(z_vel)):
        assert 0.925 < np.mean(np.abs(z) < 2.0) < 0.975
        assert abs(np.mean(z)) < 0.12
        assert 0.9 < np.std(z) < 1.1
    assert np.mean(ratio) < 0.6  # the data are informative: posterior well inside the prior


def test_force_posterior_matches_direct_formulas_and_lml():
    rng = np.random.default_rng(1)
    n, m = 25, 7
    A = GPInputs(rng.normal(0, 0.03, (n, 2)), rng.normal(0, 0.1, (n, 2)))
    S = GPInputs(rng.normal(0, 0.03, (m, 2)), rng.normal(0, 0.1, (m, 2)))
    model = NaiveModel(noise_variance=0.2)
    y = rng.normal(0, 1, n)
    gp = ExactGP(model).fit(A, y)
    K = model.cov(A) + 0.2 * np.eye(n)
    Ks = model.cov(A, S)
    mean_ref = Ks.T @ np.linalg.solve(K, y)
    cov_ref = model.cov(S) - Ks.T @ np.linalg.solve(K, Ks)
    mean, std = gp.predict(S, return_std=True)
    np.testing.assert_allclose(mean, mean_ref, rtol=1e-9)
    np.testing.assert_allclose(std**2, np.diag(cov_ref), rtol=1e-8)
    _, cov = gp.predict(S, return_cov=True, include_noise=True)
    np.testing.assert_allclose(cov, cov_ref + 0.2 * np.eye(m), rtol=1e-8, atol=1e-12)
    ref = multivariate_normal(np.zeros(n), K).logpdf(y)
    assert gp.log_marginal_likelihood() == pytest.approx(ref, rel=1e-10)
    assert gp.jitter_ == 0.0


def test_prior_mean_is_subtracted_and_variance_shrinks():
    """Constant x_d prior (non-zero E[u_int]): mean residuals enter; posterior var <= prior var."""
    rng = np.random.default_rng(2)
    n = 30
    A = GPInputs(rng.normal(0, 0.02, (n, 1)), rng.normal(0, 0.1, (n, 1)), rng.normal(0, 1, (n, 1)))
    model = ImpedanceModel(dim=1, xd_prior=0.01, noise_variance=0.1)
    y = model.mean(A)  # data exactly at the prior mean -> posterior mean of x_d = prior mean
    gp = ExactGP(model).fit(A, y)
    mean, std = gp.predict_desired(A)
    np.testing.assert_allclose(mean, 0.01, atol=1e-12)
    assert np.all(std**2 <= model.prior_var_xd(A) + 1e-18)
    assert np.mean(std**2) < 0.5 * model.k_xd.variance
    far = GPInputs(np.full((1, 1), 5.0), np.zeros((1, 1)), np.zeros((1, 1)))
    assert gp.predict_desired(far)[1][0] ** 2 == pytest.approx(model.k_xd.variance, rel=1e-9)


def test_spring_damper_human_intention_beats_trivial_and_sign_matters():
    """u = 300 (x_d - x) + 15 (xdot_d - xdot) + 3 (xddot_d - xddot) from a lagging tracker:
    x_hat_d recovers x_d far better than x_hat_d = x; flipping the force sign puts it on the
    wrong side of x (NOTES pitfall), worse than trivial."""
    t = np.linspace(0, 3, 300)[:, None]
    xd_true, vd, ad = 0.03 * np.sin(2 * t), 0.06 * np.cos(2 * t), -0.12 * np.sin(2 * t)
    x, v, a = 0.025 * np.sin(2 * t - 0.3), 0.05 * np.cos(2 * t - 0.3), -0.1 * np.sin(2 * t - 0.3)
    u = (300 * (xd_true - x) + 15 * (vd - v) + 3 * (ad - a))[:, 0]
    A = GPInputs(x, v, a, t=t[:, 0])
    train = A.subset(slice(0, 300, 5))
    model = ImpedanceModel(
        dim=1, theta="time", k_xd=SquaredExponential(1e-4, 0.3), noise_variance=1e-2
    )
    trivial = np.sqrt(np.mean((xd_true - x) ** 2))
    est = ExactGP(model).fit(train, u[::5]).predict_desired(A, return_std=False)
    assert np.sqrt(np.mean((est - xd_true[:, 0]) ** 2)) < 0.1 * trivial
    flipped = ExactGP(model).fit(train, -u[::5]).predict_desired(A, return_std=False)
    assert np.sqrt(np.mean((flipped - xd_true[:, 0]) ** 2)) > trivial


def test_cholesky_jitter_rank_deficient_and_indefinite():
    rng = np.random.default_rng(3)
    Z = rng.normal(size=(30, 3))
    K = Z @ Z.T  # rank 3
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.cholesky(K)
    L, jitter = cholesky_jitter(K)
    assert jitter > 0
    np.testing.assert_allclose(L @ L.T, K + jitter * np.eye(30), atol=1e-9 * np.abs(K).max())
    K2 = K - 1e-3 * np.trace(K) / 30 * np.eye(30)  # clearly indefinite
    L2, j2 = cholesky_jitter(K2)
    assert np.all(np.isfinite(L2)) and j2 > 1e-3 * np.trace(K) / 30
    L3, j3 = cholesky_jitter(np.eye(4))
    assert j3 == 0.0 and np.array_equal(L3, np.eye(4))
    with pytest.raises(ValueError, match="non-finite"):
        cholesky_jitter(np.full((2, 2), np.nan))


def test_rank_deficient_impedance_fit_reports_jitter_and_stays_finite():
    """Duplicated inputs and no noise: K_imp is singular; fit must not raise."""
    rng = np.random.default_rng(4)
    x = np.repeat(rng.normal(0, 0.02, (5, 2)), 4, axis=0)
    v = np.repeat(rng.normal(0, 0.1, (5, 2)), 4, axis=0)
    A = GPInputs(x, v, np.zeros_like(x))
    model = ImpedanceModel(noise_variance=0.0)
    gp = ExactGP(model).fit(A, rng.normal(size=20))
    assert gp.jitter_ > 0
    mean, std = gp.predict_desired(A)
    assert np.all(np.isfinite(mean)) and np.all(np.isfinite(std))


def test_non_finite_samples_are_skipped_and_counted():
    rng = np.random.default_rng(5)
    n = 20
    A = GPInputs(rng.normal(0, 0.02, (n, 2)), rng.normal(0, 0.1, (n, 2)), rng.normal(0, 1, (n, 2)))
    y = rng.normal(size=n)
    xbad = A.x.copy()
    xbad[3, 1] = np.nan
    ybad = y.copy()
    ybad[7] = np.inf
    model = ImpedanceModel()
    gp = ExactGP(model).fit(GPInputs(xbad, A.xdot, A.xddot), ybad)
    assert gp.n_skipped_ == 2
    keep = np.setdiff1d(np.arange(n), [3, 7])
    ref = ExactGP(model).fit(A.subset(keep), y[keep])
    np.testing.assert_allclose(gp.predict(A), ref.predict(A), rtol=1e-12)
    with pytest.raises(RuntimeError, match="fit"):
        ExactGP(model).predict(A)
