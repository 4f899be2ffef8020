"""Honest x_d bands: the innovation model-error scale and the matrix-valued stiffness mixture."""

from __future__ import annotations

import numpy as np
from simulated_human import simulate_human

from impenv.estimators.gp import IntentionEstimator
from impenv.estimators.gp.calibration import LongRunVariance, StiffnessMixture, doubling_horizons
from impenv.estimators.gp.excited import scale_mixture_variance


def ar1(n: int, phi: float, seed: int) -> np.ndarray:
    """(n, 2) unit-variance AR(1) rows: long-run variance (1 + φ) / (1 − φ)."""
    rng = np.random.default_rng(seed)
    w = rng.standard_normal((n, 2)) * np.sqrt(1.0 - phi**2)
    z = np.empty((n, 2))
    s = rng.standard_normal(2)
    for i in range(n):
        s = phi * s + w[i]
        z[i] = s
    return z


def test_long_run_variance_matches_closed_forms():
    rng = np.random.default_rng(0)
    white = LongRunVariance(2, doubling_horizons(64))
    white.add(rng.standard_normal((40_000, 2)))
    assert np.all(np.abs(white.ratio() - 1.0) < 0.15)  # the model's own value
    scaled = LongRunVariance(2, doubling_horizons(64))
    scaled.add(2.0 * rng.standard_normal((40_000, 2)))
    np.testing.assert_allclose(scaled.ratio(), 4.0, rtol=0.15)  # σ² for white noise
    phi = 0.6
    col = LongRunVariance(2, doubling_horizons(64))
    col.add(ar1(40_000, phi, 1))
    lrv = (1 + phi) / (1 - phi)  # 4; unit marginal variance: the variance alone says 1
    np.testing.assert_allclose(col.ratio(), lrv, rtol=0.2)
    assert np.all(LongRunVariance(2, (1,)).ratio() == 1.0)  # no data: the model's value


def test_long_run_variance_is_the_same_row_by_row_and_in_batches():
    z = ar1(1000, 0.5, 2)
    a, b = LongRunVariance(2, doubling_horizons(16)), LongRunVariance(2, doubling_horizons(16))
    a.add(z)
    for i in range(0, 1000, 7):
        b.add(z[i : i + 7])
        b.ratio()  # reads in between do not change the statistic
    b.add(np.full((1, 2), np.nan))  # ignored
    np.testing.assert_allclose(a.ratio(), b.ratio(), rtol=1e-12)


def test_scale_mixture_is_the_closed_form():
    cov = np.array([[[1e-6, 0.0], [0.0, 2e-6]]])
    dev = np.array([[2e-3, -1e-3]])
    got = StiffnessMixture.scale(0.04, 2).variance(cov, dev)
    np.testing.assert_allclose(got[0], scale_mixture_variance(np.array([1e-6, 2e-6]), dev[0], 0.04))
    np.testing.assert_array_equal(
        StiffnessMixture.scale(0.0, 2).variance(cov, dev)[0], [1e-6, 2e-6]
    )
    # the matrix mixture with a pure-scale covariance of vech K agrees with it
    K = np.array([[300.0, -100.0], [-100.0, 200.0]])
    v = np.array([K[0, 0], K[0, 1], K[1, 1]])
    mat = StiffnessMixture.matrix(K, 0.04 * np.outer(v, v)).variance(cov, dev)
    np.testing.assert_allclose(mat, got, rtol=0.03)


def test_matrix_mixture_widens_along_rotations_an_isotropic_scale_misses():
    """Only the coupling K_xy is uncertain: a force along x then moves the hand along y. The
    mixture's variance matches an independent Monte Carlo over K ~ N(K̂, Σ) (delta regime);
    a scale mixture built from the per-axis stiffness variances sees nothing."""
    K = np.array([[400.0, 0.0], [0.0, 300.0]])
    se = 20.0  # N/m on K_xy only
    cov_vech = np.diag([0.0, se**2, 0.0])
    dev = np.array([[3e-3, 0.0]])  # along x
    V = np.array([[[1e-8, 0.0], [0.0, 1e-8]]])
    got = StiffnessMixture.matrix(K, cov_vech).variance(V, dev)[0]
    rng = np.random.default_rng(5)
    kxy = rng.normal(0.0, se, 200_000)
    Ks = np.broadcast_to(K, (kxy.size, 2, 2)).copy()
    Ks[:, 0, 1] = Ks[:, 1, 0] = kxy
    T = np.linalg.solve(Ks, np.broadcast_to(K, Ks.shape))  # K⁻¹ K̂
    moved = T @ dev[0]
    mc = np.mean((moved - dev[0]) ** 2, axis=0) + np.mean(T**2 @ np.diag(V[0]), axis=0)
    np.testing.assert_allclose(got, mc, rtol=0.1)
    assert got[1] > 3 * V[0, 1, 1]  # the y band opens: sd of the y motion ~ se / k_y × 3 mm
    naive = scale_mixture_variance(np.diag(V[0]), dev[0], np.zeros(2))  # s² of the diagonal
    assert naive[1] == V[0, 1, 1]


HUMAN = {"m": np.array([1.5, 1.5]), "d": np.array([10.0, 12.0]), "k": np.array([120.0, 150.0])}


def coverage(calibrate: bool, modulation: float, rel_std: float = 0.0) -> tuple[float, np.ndarray]:
    periods = 8
    _t, X, V, A, U, xd = simulate_human(
        HUMAN["m"], HUMAN["d"], HUMAN["k"], periods=periods, motor_noise=0.1, seed=2,
        stiffness_modulation=modulation,
    )  # fmt: skip
    est = IntentionEstimator(
        mu_m=HUMAN["m"], mu_d=HUMAN["d"], mu_k=HUMAN["k"], calibrate=calibrate,
        impedance_rel_std=rel_std,
    )  # fmt: skip
    hits = []
    n = X.shape[0]
    for k in range(0, n, 10):  # 100 Hz, as the wrapper feeds it
        est.update(X[k], V[k], A[k], U[k])
        if k > n // 3:
            m, v = est.predict_desired(X[k], V[k])
            hits.append(np.abs(m[0] - xd[k]) <= 2.0 * np.sqrt(v[0]))
    return float(np.mean(hits)), est.model_error_scale


def test_model_error_scale_is_nominal_for_a_constant_impedance():
    cal, rho = coverage(True, 0.0)
    assert 0.85 <= cal <= 0.995
    assert np.all(rho < 1.6)


def test_model_error_scale_widens_for_a_varying_impedance_but_only_its_spread_covers_it():
    """The time-averaged impedance is given as exact, but the hand's K and D vary ±40 % with
    the movement. The innovations show part of the misfit (ρ > 1.2) and ρ widens the band; the
    rest of the x_d error is proportional to the deviation, ``−K̄⁻¹ ΔK δ``, which no force
    innovation shows (the GP's x_d(θ) absorbs it), so ρ alone stays below the nominal rate.
    Declaring the spread (``impedance_rel_std`` 0.28, the rms of ±40 %) covers it."""
    naive, _ = coverage(False, 0.4)
    cal, rho = coverage(True, 0.4)
    assert np.all(rho > 1.2)
    assert cal > naive + 0.05
    assert cal < 0.85  # the pitfall: the innovations cannot see an impedance error
    declared, _ = coverage(True, 0.4, rel_std=0.28)
    assert 0.85 <= declared <= 0.99


def test_calibrate_false_is_the_plain_posterior_and_rho_is_one():
    _t, X, V, A, U, _xd = simulate_human(HUMAN["m"], HUMAN["d"], HUMAN["k"], periods=1)
    a = IntentionEstimator(mu_k=HUMAN["k"], calibrate=False)
    b = IntentionEstimator(mu_k=HUMAN["k"])
    for k in range(0, X.shape[0], 10):
        a.update(X[k], V[k], A[k], U[k])
        b.update(X[k], V[k], A[k], U[k])
    ma, va = a.predict_desired(X[-1], V[-1])
    mb, vb = b.predict_desired(X[-1], V[-1])
    np.testing.assert_array_equal(ma, mb)  # the scale never moves the mean
    np.testing.assert_allclose(vb, va * b.model_error_scale, rtol=1e-12)
    np.testing.assert_array_equal(a.model_error_scale, np.ones(2))


def test_exact_gp_innovations_are_the_whitened_window():
    """sparse=False: ρ from L⁻¹(u − m) of the fitted window; white data from the model give
    ρ near 1 and the scale is read once per refit."""
    rng = np.random.default_rng(3)
    n = 400
    x = np.column_stack([0.03 * np.sin(np.linspace(0, 12, n)), np.zeros(n)])
    v = np.gradient(x, axis=0) / 0.01
    u = 0.1 * rng.standard_normal((n, 2))  # pure noise around x_d = x
    est = IntentionEstimator(sparse=False, mu_k=300.0, noise_variance=1e-2)
    est.fit(x, v, np.zeros_like(x), u)
    rho = est.model_error_scale
    assert np.all((rho > 0.7) & (rho < 1.5))
    np.testing.assert_array_equal(est.model_error_scale, rho)
