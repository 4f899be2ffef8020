"""Impedance perception: weighted sums, Θ̂ recovery, bounds, soft finger, robustness."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy import signal

from impenv.estimators.perception import ImpedancePerception
from impenv.estimators.perception.detector import DetectorConfig
from impenv.estimators.perception.synthetic import linear_impedance, sliding_contact

NO_FORGET = {"halving_distance": 1e9, "halving_time": 1e9}


def _impedance(d: int, seed: int = 1):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(d, d))
    k = a @ a.T * 100.0 + 300.0 * np.eye(d)
    b = 5.0 * np.eye(d) + rng.normal(size=(d, d))
    m = 0.1 * np.eye(d) + 0.01 * rng.normal(size=(d, d))
    c = rng.normal(size=d)
    return k, b, m, c


def _feed(est: ImpedancePerception, pos: np.ndarray, frc: np.ndarray) -> None:
    for p, f in zip(pos, frc, strict=False):
        est.update(p, f)


@pytest.mark.parametrize("d", [2, 3])
def test_noise_free_linear_impedance_recovered(d: int) -> None:
    k, b, m, c = _impedance(d)
    pos, frc = linear_impedance(k, b, m, c, samples=400)
    est = ImpedancePerception(d, 2e-3, detect=False, **NO_FORGET)
    _feed(est, pos, frc)
    fit = est.fit()
    assert fit.valid
    for est_x, true_x in ((fit.stiffness, k), (fit.damping, b), (fit.inertia, m), (fit.offset, c)):
        assert np.max(np.abs(est_x - true_x)) <= 1e-6 * np.max(np.abs(true_x))


def _paper_batch(pos_r, frc, dt, kv, bv, lam):
    """Batch weighted LS in the paper's basis ψ = [1, p_k, p_{k-1}, p_{k-2}], T = [0; I/4 ×3]."""
    d = pos_r.shape[1]
    g0, g1 = kv + 2 * bv / dt, kv - 2 * bv / dt
    dp = np.zeros_like(frc)
    dp[0] = frc[0] / kv
    for i in range(1, len(frc)):
        dp[i] = (frc[i] + frc[i - 1] - g1 * dp[i - 1]) / g0
    p = pos_r + dp - pos_r[0]  # a constant shift only moves c
    idx = np.arange(2, len(frc))
    psi = np.concatenate([np.ones((len(idx), 1)), p[idx], p[idx - 1], p[idx - 2]], axis=1)
    phi = frc[idx] + 2 * frc[idx - 1] + frc[idx - 2]
    # w_{k,i} = prod_{j>i} λ_j over the regression samples
    lam_r = lam[idx]
    w = np.concatenate([np.cumprod(lam_r[::-1])[::-1][1:], [1.0]])
    r = psi.T @ (w[:, None] * psi)
    q = psi.T @ (w[:, None] * phi)
    f = phi.T @ (w[:, None] * phi)
    theta = np.linalg.solve(r, q)
    s = f - q.T @ theta
    t = np.concatenate([np.zeros((1, d)), np.eye(d) / 4, np.eye(d) / 4, np.eye(d) / 4])
    p_mat = t.T @ np.linalg.solve(r, t)
    return theta.T @ t, p_mat, s


def test_recursive_sums_equal_batch_weighted_least_squares() -> None:
    run = sliding_contact(np.array([0.3, 1.0]), 260.0, 0.4, seed=2, duration=0.6)
    dt, kv, bv = run.dt, 700.0, 10.0
    est = ImpedancePerception(
        2, dt, detect=False, position_resolution=0.0, force_resolution=0.0, dof_correction=False
    )
    _feed(est, run.position, run.force)
    fit = est.fit()
    step = np.linalg.norm(np.diff(run.position, axis=0), axis=1)
    # halving per 1 mm or 0.1 s, but never within fewer than min_halving_samples samples
    n_min = est.min_halving_samples
    assert n_min == pytest.approx(7 * est.correlation)  # "auto": (1 + 3d) x correlation
    decay = np.maximum(np.minimum(step / est.halving_distance, 1.0 / n_min), dt / est.halving_time)
    assert np.mean(step / est.halving_distance > 1.0 / n_min) > 0.5  # the floor is active
    lam = np.concatenate([[1.0], 2.0**-decay])
    k_b, p_b, s_b = _paper_batch(run.position, run.force, dt, kv, bv, lam)
    np.testing.assert_allclose(fit.stiffness, k_b, rtol=1e-5, atol=1e-5 * np.abs(k_b).max())
    # Π = P ⊗ S is basis independent (the paper's φ is 4× ours: P·16, S/16 cancel)
    np.testing.assert_allclose(
        fit.pi, np.kron(p_b, s_b), rtol=1e-5, atol=1e-8 * np.abs(fit.pi).max()
    )
    assert est.weight_sum == pytest.approx(1.0 + np.sum(np.cumprod(lam[3:][::-1])), rel=1e-9)


def test_rigid_wall_reads_finger_stiffness() -> None:
    run = sliding_contact(np.array([0.0, 1.0]), 1e7, 0.2, seed=4)  # (near) rigid wall
    est = ImpedancePerception(2, run.dt, detect=False)
    _feed(est, run.position, run.force)
    s = est.surface()
    assert s.valid
    assert s.stiffness == pytest.approx(700.0, rel=0.05)


def test_bounds_contain_truth_and_shrink_with_data() -> None:
    hits_k, hits_mu = [], []
    for seed in range(3):
        run = sliding_contact(np.array([0.5, 1.0]), 260.0, 0.41, seed=seed, duration=1.0)
        est = ImpedancePerception(2, run.dt, detect=False)
        for i, (p, f) in enumerate(zip(run.position, run.force, strict=False)):
            est.update(p, f)
            if i >= 100 and i % 5 == 0:
                s = est.surface()
                if s.valid:
                    hits_k.append(abs(s.stiffness - run.stiffness) <= s.stiffness_bound)
                    hits_mu.append(abs(s.friction - run.friction) <= s.friction_bound)
    assert len(hits_k) >= 200  # of 3 x 80 search instants
    assert np.mean(hits_k) >= 0.8
    assert np.mean(hits_mu) >= 0.8
    # without forgetting: as informative data (load ripple) accumulate, the bounds narrow
    run = sliding_contact(
        np.array([0.5, 1.0]), 260.0, 0.41, seed=7, duration=2.0, weak_ripple_until=0.5
    )
    est = ImpedancePerception(2, run.dt, detect=False, **NO_FORGET)
    widths = []
    for i, (p, f) in enumerate(zip(run.position, run.force, strict=False)):
        est.update(p, f)
        if i + 1 in (250, 500, 1000):
            s = est.surface()
            widths.append((s.stiffness_bound, s.friction_bound))
            assert s.valid and np.isfinite(widths[-1]).all()
    # (the paper's ellipsoid is normalised by S, so it tracks the information per sample:
    # it narrows while informative data take over the sums, then settles)
    for j in (0, 1):
        assert widths[1][j] < 0.5 * widths[0][j]
        assert widths[2][j] <= 1.05 * widths[1][j]


def test_rotation_rotates_the_normal() -> None:
    run = sliding_contact(np.array([0.0, 1.0]), 260.0, 0.41, seed=5, duration=0.8)
    normals = []
    for ang in (0.0, 40.0):
        a = np.radians(ang)
        rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        est = ImpedancePerception(2, run.dt, detect=False)
        _feed(est, run.position @ rot.T, run.force @ rot.T)
        s = est.surface()
        assert s.valid
        normals.append(s.normal)
    # unrotated: the true outward normal (0, 1) within ≈ 1° (measured error 0.35°)
    np.testing.assert_allclose(normals[0], [0.0, 1.0], atol=0.02)
    a = np.radians(40.0)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    np.testing.assert_allclose(normals[1], rot @ normals[0], atol=1e-6)


def test_non_finite_samples_are_skipped_and_counted() -> None:
    run = sliding_contact(np.array([0.0, 1.0]), 260.0, 0.41, seed=6, duration=0.5)
    est = ImpedancePerception(2, run.dt, detect=False)
    bad = {50: (np.nan, 0.0), 120: (np.inf, 1.0), 121: (0.0, -np.inf)}
    for i, (p, f) in enumerate(zip(run.position, run.force, strict=False)):
        if i in bad:
            est.update(np.array([bad[i][0], 0.0]), np.array([0.0, bad[i][1]]))
        est.update(p, f)
    assert est.n_skipped == 3
    assert est.n_samples == len(run.position)  # skipped samples are not counted as samples
    assert est.time == pytest.approx((len(run.position) + 3 - 1) * run.dt)  # but keep their slot
    fit = est.fit()
    assert fit.valid and np.all(np.isfinite(fit.stiffness))
    assert est.surface().valid


@pytest.mark.parametrize("d", [2, 3])
def test_uninformative_data_gives_invalid_finite_estimate(d: int) -> None:
    est = ImpedancePerception(d, 2e-3)
    s = est.surface()  # no data at all
    assert not s.valid and not s.in_contact
    for _ in range(300):  # motionless probe, constant force: R singular
        est.update(np.full(d, 0.01), np.full(d, -0.5))
    assert not est.fit().valid
    s = est.surface()
    assert not s.valid
    vals = [*s.normal, *s.tangent, s.stiffness, s.stiffness_bound, s.friction, s.friction_bound]
    assert np.all(np.isfinite(vals))


def test_reset_returns_to_initial_state_exactly() -> None:
    run = sliding_contact(np.array([0.2, 1.0]), 260.0, 0.41, seed=8, duration=0.4)
    est = ImpedancePerception(2, run.dt)
    fresh = ImpedancePerception(2, run.dt)
    _feed(est, run.position, run.force)
    est.update(np.array([np.nan, 0.0]), np.zeros(2))
    est.reset()
    assert est.n_samples == 0 and est.n_skipped == 0 and est.events == []
    _feed(est, run.position, run.force)
    _feed(fresh, run.position, run.force)
    for a, b in zip(est.sums, fresh.sums, strict=False):
        np.testing.assert_array_equal(a, b)
    a, b = dataclasses.asdict(est.surface()), dataclasses.asdict(fresh.surface())
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])


def test_long_runs_stay_finite_and_bounded() -> None:
    """10^5 samples of motionless-then-moving data: the sums stay bounded (geometric weights)."""
    est = ImpedancePerception(2, 2e-3)
    rng = np.random.default_rng(0)
    sos = signal.butter(4, 50.0, fs=500.0, output="sos")
    noise = signal.sosfilt(sos, rng.normal(0, 0.01, size=(100_000, 2)), axis=0)
    x = np.cumsum(rng.normal(0, 1e-4, size=(100_000, 2)), axis=0)  # 2-D random walk, ~3 cm
    for i in range(100_000):
        est.update(x[i] if i > 50_000 else np.zeros(2), noise[i])
    r, q, f = est.sums
    assert np.all(np.isfinite(r)) and np.all(np.isfinite(q)) and np.all(np.isfinite(f))
    assert est.weight_sum <= 50.0 / (1.0 - 2.0 ** (-2e-3 / 0.1))
    assert np.all(np.abs(est.p_ref - x[-1]) < 0.05)
    assert np.all(np.isfinite(est.detector.p))


def test_invalid_configuration_raises() -> None:
    with pytest.raises(ValueError, match="dim"):
        ImpedancePerception(4, 2e-3)
    with pytest.raises(ValueError, match="dt"):
        ImpedancePerception(2, 0.0)
    with pytest.raises(ValueError, match="soft_finger_stiffness"):
        ImpedancePerception(2, 2e-3, soft_finger_stiffness=-1.0)
    with pytest.raises(ValueError, match="halving_distance"):
        ImpedancePerception(2, 2e-3, halving_distance=float("nan"))
    with pytest.raises(ValueError, match="min_halving_samples"):
        ImpedancePerception(2, 2e-3, min_halving_samples="paper")
    with pytest.raises(ValueError, match="min_halving_samples"):
        ImpedancePerception(2, 2e-3, min_halving_samples=-1.0)
    with pytest.raises(TypeError, match="contact_force"):
        ImpedancePerception(2, 2e-3, contact_force="0.05")


@pytest.mark.parametrize(
    ("kwargs", "name", "allowed"),
    [
        ({"filter_cutoff": 1e-6}, "filter_cutoff", r"\[0.05, 250\) Hz"),  # was 149 GiB
        ({"filter_cutoff": 250.0}, "filter_cutoff", r"\[0.05, 250\) Hz"),
        ({"filter_order": 100}, "filter_order", r"\[1, 16\]"),
        ({"grid": 10**9}, "grid", r"\[8, 10000\]"),
        ({"grid": 7}, "grid", r"\[8, 10000\]"),
        ({"iterations": 10**9}, "iterations", r"\[0, 10000\]"),
        ({"dt": 1e-9}, "dt", r"\[1e-06, 1\] s"),
        ({"holdoff": 1e6}, "holdoff", r"\[0, 20\] s"),
    ],
)
def test_allocation_driving_parameters_are_bounded(kwargs: dict, name: str, allowed: str) -> None:
    """Parameters that size arrays or loops are refused up front, naming the allowed range."""
    args = {"dim": 2, "dt": 2e-3, **kwargs}
    with pytest.raises(ValueError, match=f"{name} must be .*{allowed}"):
        ImpedancePerception(**args)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("threshold", -1.0),
        ("threshold", 0.0),
        ("drift", -0.5),
        ("drift", float("nan")),
        ("p_initial", 0.0),
        ("p_cap", -1.0),
        ("clip", 0.0),
        ("variance_forgetting", 1.5),
        ("variance_forgetting", 0.0),
        ("arm_samples", 0),
        ("arm_samples", 2.5),
        ("release_samples", 0),
    ],
)
def test_invalid_detector_config_raises_naming_field(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=f"DetectorConfig.{field}"):
        dataclasses.replace(DetectorConfig(), **{field: value})
    with pytest.raises(TypeError, match="detector"):
        ImpedancePerception(2, 2e-3, detector={field: value})


@pytest.mark.parametrize(("cutoff", "order"), [(50.0, 4), (20.0, 2), (100.0, 1)])
def test_residual_correlation_matches_filtered_noise(cutoff: float, order: int) -> None:
    """S inflation = integrated autocorrelation time of the filtered noise, checked by Monte
    Carlo: N · Var(mean of N filtered white-noise samples) / Var(sample) for large N."""
    dt = 2e-3
    est = ImpedancePerception(2, dt, filter_cutoff=cutoff, filter_order=order)
    sos = signal.butter(order, cutoff, fs=1.0 / dt, output="sos")
    rng = np.random.default_rng(0)
    blocks = signal.sosfilt(sos, rng.standard_normal((4000, 600)), axis=1)[:, 100:]
    tau = blocks.shape[1] * np.var(blocks.mean(axis=1)) / np.var(blocks)
    assert est.correlation == pytest.approx(tau, rel=0.08)
    assert ImpedancePerception(2, dt, filter_cutoff=None).correlation == 1.0
    with pytest.raises(ValueError, match="filter_order"):
        ImpedancePerception(2, dt, filter_order=0)


def test_calibrated_bounds_scale_with_correlation() -> None:
    """Bounds with Π_c = c Π: half-widths sqrt((c + D̂_L) V_L), gate / c; the maximiser is kept."""
    run = sliding_contact(np.array([0.3, 1.0]), 260.0, 0.41, seed=3, duration=0.5)
    # (the same forgetting for both: "auto" would follow the correlation)
    plain = ImpedancePerception(2, run.dt, detect=False, filter_cutoff=None, min_halving_samples=30)
    filt = ImpedancePerception(2, run.dt, detect=False, min_halving_samples=30)
    for p, f in zip(run.position, run.force, strict=False):
        plain.update(p, f)
        filt.update(p, f)
    a, b = plain.surface(), filt.surface()
    c = filt.correlation
    np.testing.assert_allclose(a.normal, b.normal, atol=1e-12)
    assert a.stiffness == pytest.approx(b.stiffness, rel=1e-12)
    assert b.gate == pytest.approx(a.gate, rel=1e-12)
    ratio = np.sqrt((c + a.distance) / (1.0 + a.distance))
    assert b.stiffness_bound == pytest.approx(a.stiffness_bound * ratio, rel=1e-9)
    assert b.friction_bound == pytest.approx(a.friction_bound * ratio, rel=1e-9)
