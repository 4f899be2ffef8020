"""Section III search: exact recovery, the criterion's algebra, 2-D/3-D synthetic accuracy."""

from __future__ import annotations

import numpy as np
import pytest

from impenv.estimators.perception import ImpedancePerception, search_surface
from impenv.estimators.perception.surface import SurfaceCriterion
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
