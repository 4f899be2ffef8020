"""Section III search: exact recovery, the criterion's algebra, 2-D/3-D synthetic accuracy."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from impenv.estimators.perception import ImpedancePerception, search_surface
from impenv.estimators.perception.surface import SurfaceCriterion, _rotate
from impenv.estimators.perception.synthetic import sliding_contact


def _spd(d: int, rng: np.random.Generator, scale: float) -> np.ndarray:
    a = rng.normal(size=(d, d))
    return scale * (a @ a.T + d * np.eye(d))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_exact_surface_matrix_recovers_n_kappa_mu(d: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = _unit(rng.normal(size=d))
    t = _unit(rng.normal(size=d) - (rng.normal(size=d) @ n) * n)
    t = _unit(t - (t @ n) * n)
    kappa, mu = rng.uniform(100.0, 700.0), rng.uniform(0.1, 0.6)
    k = np.outer(kappa * n + kappa * mu * t, n)  # eq. (14)
    p = _spd(d, rng, 1.0)
    s = _spd(d, rng, 1e-6)  # a precise K̂: the maximiser of Φ is the truth up to O(Π)
    res = search_surface(k, p, s)
    assert res is not None
    res = res.oriented(-n)  # a pressing mean force: f̄ ∝ −n
    np.testing.assert_allclose(res.normal, n, atol=1e-6)
    np.testing.assert_allclose(res.tangent, t, atol=1e-6)
    assert res.kappa == pytest.approx(kappa, rel=1e-6)
    assert res.friction == pytest.approx(mu, abs=1e-6)
    assert res.distance < 1e-6


def test_criterion_matches_kronecker_definitions() -> None:
    """V_L, λ̂_L, D̂_L from the 2×2 closed forms equal the d²-dimensional definitions (15)-(17)."""
    rng = np.random.default_rng(3)
    d = 3
    k = rng.normal(size=(d, d)) * 100.0
    p, s = _spd(d, rng, 1e-3), _spd(d, rng, 0.1)
    n = _unit(rng.normal(size=d))
    t = _unit(np.cross(n, rng.normal(size=d)))
    crit = SurfaceCriterion(k, p, s)
    out = crit.evaluate(n[None], t[None])
    pi_inv = np.linalg.inv(np.kron(p, s))  # Π = P ⊗ S, vec stacks columns
    big_l = np.kron(n[:, None], np.stack([n, t], axis=1))  # L = n ⊗ [n, t]
    kv = k.flatten(order="F")
    v_l = np.linalg.inv(big_l.T @ pi_inv @ big_l)
    h = big_l.T @ pi_inv @ kv
    lam = v_l @ h
    d_l = kv @ pi_inv @ kv - h @ v_l @ h
    assert out["kappa"][0] == pytest.approx(lam[0], rel=1e-9)
    assert out["gamma"][0] == pytest.approx(lam[1], rel=1e-9)
    assert out["v11"][0] == pytest.approx(v_l[0, 0], rel=1e-9)
    assert out["v22"][0] == pytest.approx(v_l[1, 1], rel=1e-9)
    assert out["distance"][0] == pytest.approx(d_l, rel=1e-7)
    assert crit.gate == pytest.approx(kv @ pi_inv @ kv, rel=1e-9)
    phi = (
        max(lam[0], 0) ** 2
        / ((1 + d_l) * v_l[0, 0])
        * (t @ np.linalg.inv(p) @ t)
        / ((1 + d_l) * np.trace(s))
    )
    assert np.exp(out["log_phi"][0]) == pytest.approx(phi, rel=1e-7)


@pytest.mark.parametrize("stiffness", [5e4, 260.0])
def test_wrong_force_sign_shows_as_negative_friction_or_no_estimate(stiffness: float) -> None:
    """t̂ is oriented against the sliding velocity, so f → −f gives μ̂ < 0 (NOTES.md) where the
    finger keeps κ̂ > 0 (rigid: the virtual position then follows −f/K_v). On a surface softer
    than the finger, −f makes κ < 0 in every frame (Φ = 0): no valid estimate at all."""
    run = sliding_contact(np.array([0.3, 1.0]), stiffness, 0.41, seed=1)
    for sign in (1.0, -1.0):
        est = ImpedancePerception(2, run.dt, detect=False)
        mu, n = [], 0
        for i, (p, f) in enumerate(zip(run.position, sign * run.force, strict=True)):
            est.update(p, f)
            if i >= 150 and i % 5 == 0:
                n += 1
                s = est.surface()
                if s.valid:
                    mu.append(s.friction)
        if sign < 0.0 and stiffness < est.soft_finger_stiffness:
            assert len(mu) <= 0.05 * n
            continue
        assert len(mu) >= 0.8 * n
        assert np.sign(np.median(mu)) == sign


def _run_estimates(run, every: int = 5, start: int = 150, **kwargs):
    est = ImpedancePerception(run.position.shape[1], run.dt, detect=False, **kwargs)
    out = []
    for i, (p, f) in enumerate(zip(run.position, run.force, strict=False)):
        est.update(p, f)
        if i >= start and i % every == 0:
            s = est.surface()
            if s.valid:
                out.append(s)
    return out


@pytest.mark.parametrize(
    ("d", "stiffness", "max_normal_deg"),
    [(2, 5e4, 1.0), (2, 260.0, 1.0), (3, 5e4, 1.5), (3, 260.0, 5.0)],
)
def test_synthetic_sliding_accuracy(d: int, stiffness: float, max_normal_deg: float) -> None:
    rng = np.random.default_rng(11)
    run = sliding_contact(_unit(rng.normal(size=d)), stiffness, 0.41, seed=d, duration=1.0)
    est = _run_estimates(run)
    assert len(est) >= 30  # of 170 search instants
    ang = [np.degrees(np.arccos(min(1.0, s.normal @ run.normal))) for s in est]
    assert np.median(ang) <= max_normal_deg  # also checks the outward orientation
    kappa = np.array([s.stiffness for s in est])
    assert np.median(kappa) == pytest.approx(run.stiffness, rel=0.05)
    mu = np.array([s.friction for s in est])
    if d == 2:  # in 3-D the wiggle turns the friction direction within the memory: μ̂ is low
        assert np.median(mu) == pytest.approx(0.41, abs=0.03)
    else:
        assert 0.2 < np.median(mu) < 0.45
    # t̂ is the friction direction on the probe (against the sliding velocity)
    # (in 3-D the sideways wiggle turns the sliding direction by up to ~30°)
    assert np.median([s.tangent @ run.tangent for s in est]) > 0.8


def _exact_case(d: int, seed: int):
    rng = np.random.default_rng(1000 + seed)
    n = _unit(rng.normal(size=d))
    t = _unit(rng.normal(size=d))
    t = _unit(t - (t @ n) * n)
    kappa, mu = rng.uniform(100.0, 700.0), rng.uniform(0.1, 0.6)
    k = np.outer(kappa * n + kappa * mu * t, n)
    return k, _spd(d, rng, 1.0), _spd(d, rng, 1e-6), n, t, kappa, mu


@pytest.mark.parametrize("d", [2, 3])
def test_200_random_exact_cases_converge_to_the_truth(d: int) -> None:
    """Every exact case within 1e-6 in n, t, κ (relative) and μ, stopped at a verified maximum
    (the 3-D search used to stop at its iteration cap: 133 of 200 off by more than 1e-6)."""
    worst = 0.0
    for seed in range(200):
        k, p, s, n, t, kappa, mu = _exact_case(d, seed)
        res = search_surface(k, p, s)
        assert res is not None and res.converged and res.iterations < 60
        res = res.oriented(-n)
        err = max(
            np.max(np.abs(res.normal - n)),
            np.max(np.abs(res.tangent - t)),
            abs(res.kappa / kappa - 1.0),
            abs(res.friction - mu),
        )
        worst = max(worst, err)
    assert worst < 1e-6


def test_paper_tangent_is_undetermined_for_a_rank_one_matrix_in_3d() -> None:
    """The pitfall: τ̂ = argmin τᵀK̂ᵀS⁻¹K̂τ / τᵀPτ is any vector of a 2-D null space when K̂ is
    rank 1 (3-D), so a start built on it leaves t anywhere around n. The rank-1 fit's null
    space is exactly n⊥, and searching it finds t."""
    k, p, s, n, t, _, _ = _exact_case(3, 7)
    crit = SurfaceCriterion(k, p, s)
    w = scipy.linalg.eigh(k.T @ np.linalg.inv(s) @ k, p, eigvals_only=True)
    assert max(abs(w[0]), abs(w[1])) < 1e-9 * w[2]  # two (numerically) zero eigenvalues
    n0, a, null = crit.rank_one()
    assert abs(abs(n0 @ n) - 1.0) < 1e-12
    np.testing.assert_allclose(null @ n0, 0.0, atol=1e-12)
    # t is in the null space but not along a particular element of it: a start taken from
    # the first null-space vector, as eigh returns it, is off by an arbitrary angle
    tau = _unit(null[0])
    assert abs(tau @ t) < 0.99
    ta = _unit(a - (a @ n0) * n0)  # the fit's own tangential direction is t
    assert abs(abs(ta @ t) - 1.0) < 1e-9


def test_rank_one_start_minimises_the_distance_over_frames() -> None:
    """D̂_L at the rank-1 (Eckart-Young) frame is below D̂_L at any of 5,000 random frames."""
    rng = np.random.default_rng(5)
    k = rng.normal(size=(3, 3)) * 50.0 + np.outer([1.0, 0.2, 0.1], [0.3, 0.4, 1.0]) * 300.0
    crit = SurfaceCriterion(k, _spd(3, rng, 1e-3), _spd(3, rng, 1e-2))
    n0, a, _ = crit.rank_one()
    t0 = _unit(a - (a @ n0) * n0)
    d0 = crit.evaluate(n0[None], t0[None])["distance"][0]
    n = rng.normal(size=(5000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    t = np.cross(n, rng.normal(size=(5000, 3)))
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    assert d0 <= crit.evaluate(n, t)["distance"].min()


def test_search_stops_at_a_local_maximum_on_noisy_data() -> None:
    """On noisy 3-D K̂ the result is converged and no small rotation of its frame raises Φ."""
    rng = np.random.default_rng(3)
    run = sliding_contact(_unit(rng.normal(size=3)), 260.0, 0.41, seed=3, duration=0.6)
    est = ImpedancePerception(3, run.dt, detect=False, min_halving_samples=0)  # noisy K̂
    checked = 0
    for i, (p, f) in enumerate(zip(run.position, run.force, strict=True)):
        est.update(p, f)
        if i < 150 or i % 15:
            continue
        fit = est.fit()
        res = search_surface(fit.stiffness, fit.p_matrix, fit.residual) if fit.valid else None
        if res is None:
            continue
        assert res.converged
        crit = SurfaceCriterion(fit.stiffness, fit.p_matrix, fit.residual)
        omega = rng.normal(size=(300, 3)) * np.geomspace(1e-5, 1e-1, 300)[:, None]
        fr = _rotate(np.stack((res.normal, res.tangent)), omega)
        around = crit.evaluate(fr[:, 0], fr[:, 1])["log_phi"]
        assert np.log(res.criterion) >= around.max() - 1e-10
        checked += 1
    assert checked >= 6


@pytest.mark.parametrize("speed", [0.03, 0.06])
def test_default_weighting_holds_on_3d_soft_sliding_paper_rule_does_not(speed: float) -> None:
    """Independent data (seeds and speeds the benchmark does not use): the default forgetting
    (halving no sooner than (1 + 3d) × correlation samples) meets the benchmark's 3-D soft
    targets; the paper's rule (1 mm or 0.1 s, min_halving_samples=0) does not."""
    results = {}
    for label, kwargs in (("default", {}), ("paper", {"min_halving_samples": 0})):
        ang, kap, n_inst = [], [], 0
        for seed in (201, 202, 203):
            rng = np.random.default_rng(seed)
            run = sliding_contact(
                _unit(rng.normal(size=3)), 260.0, 0.3, seed=seed, duration=1.0, speed=speed
            )
            n_inst += len(range(150, len(run.position), 5))
            for s in _run_estimates(run, **kwargs):
                ang.append(np.degrees(np.arccos(min(1.0, s.normal @ run.normal))))
                kap.append(s.stiffness / run.stiffness - 1.0)
        results[label] = (len(ang) / n_inst, np.median(ang), np.median(kap))
    valid, normal_err, kappa_err = results["default"]
    assert valid >= 0.9 and normal_err <= 2.0 and abs(kappa_err) <= 0.05
    valid, normal_err, _ = results["paper"]
    assert valid < 0.9 or normal_err > 3.0


def test_search_is_total_on_bad_matrices() -> None:
    """Wrong shapes: ValueError; singular, indefinite or non-finite matrices: None."""
    k, p, s = np.eye(3), np.eye(3), np.eye(3)
    with pytest.raises(ValueError, match="shape"):
        search_surface(np.eye(4), np.eye(4), np.eye(4))
    with pytest.raises(ValueError, match="shape"):
        search_surface(k, np.eye(2), s)
    assert search_surface(k, np.zeros((3, 3)), s) is None
    assert search_surface(k, p, -s) is None
    assert search_surface(k * np.nan, p, s) is None
    assert search_surface(-np.outer([0, 0, 1.0], [0, 0, 1.0]), p, s * 1e-6) is None  # κ < 0
