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


def _time_model_data(rng, stiffness_factor: float, reps: int = 120):
    """θ = t exact GP (k_xd SE 1 cm, 0.1 s; equilibrium-free prior 0 m) on 3 s of 100 Hz forces
    from a spring-damper hand whose x_d is a prior draw; the hand's K and D are
    ``stiffness_factor`` × the model's. Returns the z-scores of x_d at the last sample and ρ
    (batch means of the window's whitened innovations L⁻¹(u − m), as ModelSet gives them)."""
    from scipy.linalg import solve_triangular

    from impenv.estimators.gp.calibration import LongRunVariance, doubling_horizons

    K, D = 300.0, 15.0
    model = ImpedanceModel(
        dim=1, theta="time", mu_m=0.0, mu_d=D, mu_k=K, k_xd=SquaredExponential(1e-4, 0.1),
        noise_variance=1e-2, xd_prior=0.0,
    )  # fmt: skip
    n = 300
    t = np.arange(n) * 0.01
    x, v = 0.02 * np.sin(2 * t), 0.04 * np.cos(2 * t)
    A = GPInputs(x[:, None], v[:, None], -0.08 * np.sin(2 * t)[:, None], t=t)
    S = GPInputs(x[-1:, None], v[-1:, None], np.zeros((1, 1)), t=t[-1:])
    z, rho = [], []
    th = t[:, None]
    for _ in range(reps):
        f = rff(model.k_xd, 1, 400, rng)
        xd, dxd, _ = f(th, np.ones_like(th), np.zeros_like(th))
        c = stiffness_factor
        y = c * K * (xd - x) + c * D * (dxd - v) + rng.normal(0, 0.1, n)
        gp = ExactGP(model).fit(A, y)
        mean, std = gp.predict_desired(S)
        z.append((xd[-1] - mean[0]) / std[0])
        lrv = LongRunVariance(1, doubling_horizons(32))
        lrv.add(solve_triangular(gp.L_, y - model.mean(A), lower=True)[:, None])
        rho.append(lrv.ratio()[0])
    return np.array(z), np.array(rho)


def test_exact_time_band_is_calibrated_on_model_data_and_blind_to_a_stiffness_error():
    """θ = t, exact GP, data from the model: x_d z-scores ~ N(0, 1), 2σ coverage nominal, and
    the whitened innovations give ρ near 1. The broken variant (the hand 20 % stiffer and more
    damped than the model) makes the band cover almost nothing while ρ stays small: the GP's
    x_d(t) absorbs an impedance error, so only a declared impedance spread can cover it."""
    rng = np.random.default_rng(4)
    z, rho = _time_model_data(rng, 1.0)
    assert 0.9 <= np.mean(np.abs(z) <= 2.0) <= 0.99
    assert 0.8 < np.std(z) < 1.2 and abs(np.mean(z)) < 0.25
    assert 0.8 < np.median(rho) < 1.3
    zb, rhob = _time_model_data(rng, 1.2, reps=40)
    assert np.mean(np.abs(zb) <= 2.0) < 0.5
    assert np.median(rhob) < 2.0  # the innovations do not show it


def test_long_run_variance_floor_only_widens():
    """Innovations of variance 1/4 (an over-stated noise): without a floor ρ follows them down
    (the old behaviour), with ``floor=1`` it stays 1; above the floor both agree."""
    from impenv.estimators.gp.calibration import LongRunVariance

    rng = np.random.default_rng(5)
    small = 0.5 * rng.standard_normal((4000, 2))
    plain, floored = LongRunVariance(2, (1, 4)), LongRunVariance(2, (1, 4), floor=1.0)
    for lrv in (plain, floored):
        lrv.add(small)
    assert np.all(plain.ratio() < 0.35)
    np.testing.assert_array_equal(floored.ratio(), np.ones(2))
    big = 2.0 * rng.standard_normal((4000, 2))
    plain.reset(), floored.reset()
    for lrv in (plain, floored):
        lrv.add(big)
    np.testing.assert_array_equal(floored.ratio(), plain.ratio())
    assert np.all(plain.ratio() > 3.0)
    with pytest.raises(ValueError, match="floor"):
        LongRunVariance(2, (1,), floor=-1.0)


def test_dynamic_variance_is_the_first_order_error_of_uncertain_damping_and_mass():
    """A hand K e + D ė + M ë = u with a two-tone deviation; the quasi-static deviation solve
    ê = K̂⁻¹ (u − D̂ ė − M̂ ë) with K̂, D̂, M̂ each off by an independent relative error of
    std 0.1. The stiffness mixture plus :func:`dynamic_variance` covers the error at the
    nominal rate and matches its variance; the stiffness mixture alone (the broken variant,
    the damping and mass terms as large as K e) under-covers."""
    from impenv.estimators.gp.calibration import StiffnessMixture, dynamic_variance

    rng = np.random.default_rng(6)
    K, D, M, s = 300.0, 15.0, 1.5, 0.1
    t = np.linspace(0, 3, 301)
    w1, w2 = 2 * np.pi * 2.0, 2 * np.pi * 3.3  # D ω / K ~ 0.6-1, M ω² / K ~ 0.8-2
    e = 0.003 * np.sin(w1 * t) + 0.002 * np.cos(w2 * t)
    de = 0.003 * w1 * np.cos(w1 * t) - 0.002 * w2 * np.sin(w2 * t)
    dde = -0.003 * w1**2 * np.sin(w1 * t) - 0.002 * w2**2 * np.cos(w2 * t)
    u = K * e + D * de + M * dde
    mix = StiffnessMixture.scale(np.log1p(s**2), 1)
    hits_full, hits_k, errs, preds = [], [], [], []
    for _ in range(400):
        kh, dh, mh = (c * (1 + s * rng.standard_normal()) for c in (K, D, M))
        eh = (u - dh * de - mh * dde) / kh
        err = eh - e
        var_k = mix.variance(np.full((t.size, 1, 1), 1e-12), eh[:, None])[:, 0]
        dyn = dynamic_variance(
            np.array([[1.0 / kh]]), de[:, None, None] ** 2, dde[:, None, None] ** 2,
            np.array([[(s * dh) ** 2]]), np.array([[(s * mh) ** 2]]),
        )[:, 0]  # fmt: skip
        var = var_k + dyn
        hits_full.append(np.abs(err) <= 2 * np.sqrt(var))
        hits_k.append(np.abs(err) <= 2 * np.sqrt(var_k))
        errs.append(err**2)
        preds.append(var)
    assert 0.9 <= np.mean(hits_full) <= 0.99
    assert np.mean(hits_k) < 0.8
    assert 0.8 < np.mean(errs) / np.mean(preds) < 1.2


def test_dynamic_variance_matrix_form_matches_monte_carlo():
    """2-D: rates ė, ë drawn with full second moments, ``vech ΔD``, ``vech ΔM`` from full
    covariances around mean offsets; the sample second moment of ``P (ΔD ė + ΔM ë)`` per axis
    equals :func:`dynamic_variance` (closed form vs Monte Carlo, 200k draws), per row (one
    rate vector each: its outer product) and for stationary moments; a covariance that is not
    finite is refused."""
    from impenv.estimators.gp.calibration import dynamic_variance
    from impenv.estimators.identification import unvech as _unvech

    rng = np.random.default_rng(7)
    K = np.array([[400.0, 80.0], [80.0, 200.0]])
    P = np.linalg.inv(K)
    covs, offs, moms = [], [], []
    for scale in (1.0, 0.05):
        a = rng.normal(size=(3, 3)) * scale
        covs.append(a @ a.T)
        offs.append(_unvech(rng.normal(size=(1, 3)) * scale, 2)[0])
        b = rng.normal(size=(2, 2)) * (0.05 if scale == 1.0 else 1.0)
        moms.append(b @ b.T)
    n = 200_000
    dD = _unvech(rng.multivariate_normal(np.zeros(3), covs[0], n), 2) + offs[0]
    dM = _unvech(rng.multivariate_normal(np.zeros(3), covs[1], n), 2) + offs[1]
    rate = rng.multivariate_normal(np.zeros(2), moms[0], n)
    accel = rng.multivariate_normal(np.zeros(2), moms[1], n)
    shift = np.einsum("ij,njk,nk->ni", P, dD, rate) + np.einsum("ij,njk,nk->ni", P, dM, accel)
    got = dynamic_variance(P, moms[0], moms[1], covs[0], covs[1], offs[0], offs[1])
    assert got.shape == (1, 2)
    np.testing.assert_allclose(got[0], np.mean(shift**2, axis=0), rtol=0.02)
    without = dynamic_variance(P, moms[0], moms[1], covs[0], covs[1])  # broken: offsets left out
    assert without.sum() < 0.8 * np.mean(shift**2, axis=0).sum()
    rows = rng.normal(size=(3, 2)) * 0.05, rng.normal(size=(3, 2))  # one rate per row
    per_row = dynamic_variance(
        np.broadcast_to(P, (3, 2, 2)), np.einsum("ni,nj->nij", rows[0], rows[0]),
        np.einsum("ni,nj->nij", rows[1], rows[1]), covs[0], covs[1],
    )  # fmt: skip
    dD0, dM0 = dD - offs[0], dM - offs[1]
    mc = np.einsum("ij,mjk,nk->mni", P, dD0[:20_000], rows[0]) + np.einsum(
        "ij,mjk,nk->mni", P, dM0[:20_000], rows[1]
    )
    np.testing.assert_allclose(per_row, mc.var(axis=0), rtol=0.05)
    with pytest.raises(ValueError, match="finite"):
        dynamic_variance(P, moms[0], moms[1], np.full((3, 3), np.nan), covs[1])


def test_whitened_window_is_the_prequential_one_step_ahead_innovations():
    """The innovations ModelSet gives exact GPs, ``L⁻¹ (y − m)`` of the window's in-order
    Cholesky, equal ``(y_i − E[y_i | y_<i]) / sd[y_i | y_<i]`` computed by Gaussian
    conditioning on the earlier rows alone (no refit leaks later rows into them); a reversed
    window (the broken variant) does not."""
    from scipy.linalg import solve_triangular

    rng = np.random.default_rng(8)
    model = ImpedanceModel(
        dim=1, theta="time", mu_m=0.0, mu_d=15.0, mu_k=300.0,
        k_xd=SquaredExponential(1e-4, 0.1), noise_variance=1e-2, xd_prior=0.0,
    )  # fmt: skip
    n = 40
    t = np.arange(n) * 0.02
    A = GPInputs(
        0.02 * np.sin(2 * t)[:, None], 0.04 * np.cos(2 * t)[:, None], np.zeros((n, 1)), t=t
    )
    y = rng.normal(0, 1.0, n)
    gp = ExactGP(model).fit(A, y)
    z = solve_triangular(gp.L_, y - model.mean(A), lower=True)
    C = model.cov(A, noise=True) + gp.jitter_ * np.eye(n)
    r = y - model.mean(A)
    direct = np.empty(n)
    for i in range(n):
        if i == 0:
            direct[i] = r[0] / np.sqrt(C[0, 0])
            continue
        w = np.linalg.solve(C[:i, :i], C[:i, i])
        direct[i] = (r[i] - w @ r[:i]) / np.sqrt(C[i, i] - w @ C[:i, i])
    np.testing.assert_allclose(z, direct, rtol=1e-6, atol=1e-9)
    rev = solve_triangular(np.linalg.cholesky(C[::-1, ::-1]), r[::-1], lower=True)[::-1]
    assert not np.allclose(rev, direct, rtol=1e-3)
