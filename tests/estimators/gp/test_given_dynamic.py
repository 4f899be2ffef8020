"""The x_d band's damping and mass term and the given posture model's exact stiffness band
(:mod:`impenv.estimators.gp.calibration`: ``RateMoments``, ``dynamic_variance``,
``PostureScaleBand``)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from first_order_band import first_order_variance

from impenv.estimators.gp import IntentionEstimator
from impenv.estimators.gp.calibration import PostureScaleBand, RateMoments, dynamic_variance
from impenv.estimators.gp.excited import MassTermObserver, scale_mixture_variance
from impenv.estimators.identification import PostureImpedance

sys.path.insert(0, str(Path(__file__).parents[1] / "identification"))
from closed_loop import HAND_D, HAND_K, HAND_M, simulate


def _vech(a: np.ndarray) -> np.ndarray:
    return np.array([a[0, 0], a[0, 1], a[1, 1]])


def test_rate_moments_of_the_observer_rows_are_the_deviation_rates():
    """A known deviation e(t) (tones at 0.7-3.1 Hz, around the hand's resonance) and its slow
    force ``u_s = M ë + D ė + K e`` at a 10 ms row spacing: the mass-term observer's rows give
    the second moments of ė and ë (closed forms of the tones); ė without the ``−D ë`` term of
    ``ũ̇ = K ė + D ë`` (the broken variant) is far off."""
    h, n = 0.01, 6000
    t = np.arange(n) * h
    freqs = 2 * np.pi * np.array([[0.7, 1.9, 3.1], [1.1, 2.3, 2.9]])
    amps = np.array([[2e-3, 1e-3, 5e-4], [1.5e-3, 8e-4, 6e-4]])
    arg = freqs[None] * t[:, None, None]
    e = (amps * np.sin(arg)).sum(-1)
    de = (amps * freqs * np.cos(arg)).sum(-1)
    dde = -(amps * freqs**2 * np.sin(arg)).sum(-1)
    us = dde @ HAND_M + de @ HAND_D + e @ HAND_K
    obs = MassTermObserver(2)
    obs.set_impedance(HAND_M, HAND_D, HAND_K, h)
    massless = obs.run(us)
    rates = RateMoments(2)
    rates.set_impedance(np.linalg.inv(HAND_M), HAND_D, HAND_K, h)
    half = n // 2
    rates.add(us[:half], massless[:half])
    rates.add(us[half:], massless[half:])  # two batches: the difference spans them
    got_rate, got_accel = rates.moments()
    assert rates.count == n - 1
    for got, z in ((got_rate, de), (got_accel, dde)):
        mid = 0.5 * (z[1:] + z[:-1])
        want = mid.T @ mid / (n - 1)
        np.testing.assert_allclose(got, want, rtol=0.03, atol=0.03 * np.abs(want).max())
    naive = np.diff(massless, axis=0) / h @ np.linalg.inv(HAND_K).T
    assert np.abs(naive.T @ naive / (n - 1) - got_rate).max() > 0.3 * np.abs(got_rate).max()


def test_damping_and_mass_band_is_the_formula_with_the_true_deviation_rates(monkeypatch):
    """A noise-free hand (the mass-term observer's deviation is then x_d − x), given exact
    matrices declared ±20 %: the band's damping and mass part (the band minus the band with it
    removed, the broken variant) equals e^{s²} ``dynamic_variance`` with the second moments of
    the true ė = ẋ_d − ẋ and ë = ẍ_d − ẍ over the stream (finite differences of the
    simulated path; on this slow path ``M ë`` is a small residual ``u_s − ũ`` of the observer,
    hence the tolerance)."""
    rec = simulate(seconds=20.0, seed=2, noise_std=0.0, sensor_noise=0.0, excitation_rms=0.0)
    x, v, a, u, e = rec.seed(0)
    s = 0.2
    kw = dict(split_excitation=True, gp_every=10, robot_mass=2.0, robot_damping=6.0)
    est = IntentionEstimator(mu_m=HAND_M, mu_d=HAND_D, mu_k=HAND_K, impedance_rel_std=s, **kw)
    est.update_batch(x, v, a, u, excitation=e)
    xs, vs, _, _ = est.last_state
    _, full = est.predict_desired(xs, vs)
    monkeypatch.setattr(est, "_dynamic_variance", lambda pos: None)
    _, k_only = est.predict_desired(xs, vs)
    dt = 1e-3
    rate = np.gradient(rec.x_d[0], dt, axis=0) - v
    accel = np.gradient(np.gradient(rec.x_d[0], dt, axis=0), dt, axis=0) - a
    moments = [z[1000:].T @ z[1000:] / z[1000:].shape[0] for z in (rate, accel)]
    vd, vm = _vech(HAND_D), _vech(HAND_M)
    want = np.exp(s**2) * dynamic_variance(
        np.linalg.inv(HAND_K), *moments, s**2 * np.outer(vd, vd), s**2 * np.outer(vm, vm)
    )
    assert np.all(full - k_only > 0)
    np.testing.assert_allclose(full - k_only, want, rtol=0.15)


def test_posture_scale_band_is_the_exact_second_moment():
    """Monte Carlo over the declared compliance scale c (log-normal, mean 1) and the GP's
    posterior ν: the second moment of ``c A (δ + ν) − δ``, ``A = K̂(x)⁻¹ K̄``, equals the band;
    with K̂(x) = K̄ it is the scale mixture; the first-order band (first_order_band.py, the broken
    variant for a large ΔK) understates it where the arm is more compliant than K̄."""
    rng = np.random.default_rng(1)
    x = rng.uniform(-0.05, 0.05, size=(200, 2))
    k_bar = HAND_K
    soft = 1.0 - 6.0 * (x[:, 0] + 0.05)  # K(x) down to 40 % of K̄ toward +x_0
    mats = (np.broadcast_to(HAND_M, (200, 2, 2)), np.broadcast_to(HAND_D, (200, 2, 2)))
    post = PostureImpedance.fit(x, *mats, soft[:, None, None] * k_bar, rel_std=0.2)
    band = PostureScaleBand(k_bar, post)
    q = np.array([[0.04, 0.0], [-0.04, 0.01]])  # compliant, stiff
    dev = np.array([[2e-3, -1e-3], [1e-3, 2e-3]])
    cov = np.broadcast_to(np.diag([4e-8, 9e-8]), (2, 2, 2)).copy()
    got = band.variance(q, dev, cov)
    k_q = post.at(q)[2]
    n = 400_000
    c = np.exp(0.2 * rng.standard_normal(n) - 0.02)
    for r in range(2):
        A = np.linalg.solve(k_q[r], k_bar)
        nu = rng.multivariate_normal(np.zeros(2), cov[r], n)
        err = c[:, None] * ((dev[r] + nu) @ A.T) - dev[r]
        np.testing.assert_allclose(got[r], np.mean(err**2, axis=0), rtol=0.02)
    flat = PostureImpedance.fit(x, *mats, np.broadcast_to(k_bar, (200, 2, 2)), rel_std=0.2)
    np.testing.assert_allclose(
        PostureScaleBand(k_bar, flat).variance(q, dev, cov),
        scale_mixture_variance(np.diag(cov[0])[None], dev, 0.04),
        rtol=1e-9,
    )
    first = first_order_variance(k_bar, post, q, dev, cov)
    assert np.all(first[0] < 0.8 * got[0])


def test_dynamic_band_precomputation_is_the_formula_at_every_position():
    """DynamicBand (Λ precomputed per moment update, the closed-form 2-D inverse) equals
    :func:`dynamic_variance` evaluated with the posture model's local compliance, offsets and
    covariances at each query position (a model with a full random covariance, quadratic K),
    and its constant form equals the formula with the given covariances."""
    from impenv.estimators.gp.calibration import DynamicBand

    rng = np.random.default_rng(5)
    x = rng.uniform(-0.05, 0.05, size=(300, 2))
    s = 5.0 * x.sum(axis=1)[:, None, None]
    mats = (HAND_M * (1 + 0.5 * s), HAND_D * (1 + s), HAND_K * (1 + s + 30 * s**2))
    fit = PostureImpedance.fit(x, *mats)
    a = rng.normal(size=(54, 54)) * 0.3
    post = PostureImpedance(fit.center, fit.scale, fit.theta, a @ a.T, True)
    moments = []
    for scale in (0.05, 1.0):
        b = rng.normal(size=(2, 2)) * scale
        moments.append(b @ b.T)
    d_bar, m_bar = HAND_D * 1.1, HAND_M * 0.9
    band = DynamicBand(posture=post, damping=d_bar, mass=m_bar, factor=1.3)
    band.update(*moments, count=10)
    q = rng.uniform(-0.05, 0.05, size=(4, 2))
    m_x, d_x, k_x = post.at(q)
    cov = post.covariance_at(q)
    want = 1.3 * dynamic_variance(
        np.linalg.inv(k_x), *moments, cov[:, 3:6, 3:6], cov[:, :3, :3], d_x - d_bar, m_x - m_bar
    )
    np.testing.assert_allclose(band.variance(q), want, rtol=1e-10)
    const = DynamicBand(compliance=np.linalg.inv(HAND_K), damping_cov=cov[0, 3:6, 3:6],
                        mass_cov=cov[0, :3, :3])  # fmt: skip
    const.update(*moments, count=10)
    np.testing.assert_allclose(
        const.variance(q),
        dynamic_variance(np.linalg.inv(HAND_K), *moments, cov[0, 3:6, 3:6], cov[0, :3, :3]),
        rtol=1e-12,
    )
