"""One-row x_d bands (``DynamicBand.variance_one``, ``PostureScaleBand.variance_one``, the
estimator's one-row ``predict_desired``) against their batch formulas: equal to rtol 1e-9 for a
given constant impedance, a given posture model and an identified one, with and without the
mass observer's damping and mass term, dim 2 and 3; a deliberately broken variant differs."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from impenv.estimators.gp import IntentionEstimator
from impenv.estimators.gp.calibration import DynamicBand, PostureScaleBand
from impenv.estimators.identification import PostureImpedance
from impenv.estimators.identification.parameters import FeaturePairs

sys.path.insert(0, str(Path(__file__).parents[1] / "identification"))
from closed_loop import HAND_D, HAND_K, HAND_M, simulate


def _matrices(dim: int, rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An anisotropic, non-diagonal hand (kg, Ns/m, N/m)."""
    a = rng.normal(size=(dim, dim)) * 0.2
    rot = np.linalg.qr(np.eye(dim) + a)[0]
    k = rot @ np.diag(np.linspace(120.0, 320.0, dim)) @ rot.T
    return 1.5 * np.eye(dim), 0.06 * k + 2.0 * np.eye(dim), k


def _posture(dim: int, rng, quadratic: bool = True, full_cov: bool = False) -> PostureImpedance:
    """A posture model whose K and D change with the position (a declared ±20 %, or a full
    random covariance)."""
    m, d, k = _matrices(dim, rng)
    x = rng.uniform(-0.06, 0.06, size=(200, dim))
    s = 4.0 * x.sum(axis=1)[:, None, None]
    mats = (np.broadcast_to(m, s.shape[:1] + m.shape), d * (1 + s), k * (1 + s + 20 * s**2))
    fit = PostureImpedance.fit(x, *mats, rel_std=0.2, quadratic=quadratic)
    if not full_cov:
        return fit
    a = rng.normal(size=fit.covariance.shape) * 0.3
    return PostureImpedance(fit.center, fit.scale, fit.theta, a @ a.T, quadratic)


def _moments(dim: int, rng) -> list[np.ndarray]:
    out = []
    for scale in (0.05, 1.0):
        b = rng.normal(size=(dim, dim)) * scale
        out.append(b @ b.T)
    return out


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("quadratic", [False, True])
def test_dynamic_band_one_row_equals_batch(dim, quadratic):
    """Posture form (a full random covariance) and constant form, at positions spread over and
    beyond the model's range; zeroing Λ's cross terms (broken) changes the result."""
    rng = np.random.default_rng(dim + 10 * quadratic)
    post = _posture(dim, rng, quadratic, full_cov=True)
    m, d, _ = _matrices(dim, rng)
    band = DynamicBand(posture=post, damping=1.1 * d, mass=0.9 * m, factor=1.3)
    band.update(*_moments(dim, rng), count=10)
    x = rng.uniform(-0.08, 0.08, size=(6, dim))
    batch = band.variance(x)
    assert np.all(batch > 0)
    for i in range(x.shape[0]):
        np.testing.assert_allclose(band.variance_one(x[i].tolist()), batch[i], rtol=1e-10)
    groups = post.theta.shape[0]
    q = dim * (dim + 1) // 2
    iu = np.triu_indices(dim)
    diagonal = band._lam[:, :, iu[0], iu[1]] * np.eye(groups)[:, :, None]
    band._pairs = FeaturePairs(post, band._theta_k, diagonal)  # broken: Λ_jl for j = l only
    broken = np.array([band.variance_one(r.tolist()) for r in x])
    assert not np.allclose(broken, batch, rtol=1e-3)
    cd, cm = (a @ a.T for a in rng.normal(size=(2, q, q)))
    const = DynamicBand(compliance=np.linalg.inv(_matrices(dim, rng)[2]), damping_cov=cd,
                        mass_cov=cm, factor=1.2)  # fmt: skip
    const.update(*_moments(dim, rng), count=4)
    np.testing.assert_allclose(const.variance_one(x[0].tolist()), const.variance(x)[0], rtol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_posture_scale_band_one_row_equals_batch(dim):
    """The closed-form 2-D (and the generic) one-row band equals the batch band; with K̄ K̂(x)⁻¹
    in place of K̂(x)⁻¹ K̄ (broken) it differs."""
    rng = np.random.default_rng(40 + dim)
    post = _posture(dim, rng)
    k_bar = _matrices(dim, rng)[2] * 1.1
    band = PostureScaleBand(k_bar, post)
    n = 6
    x = rng.uniform(-0.08, 0.08, size=(n, dim))
    dev = rng.normal(0, 3e-3, (n, dim))
    a = rng.normal(0, 1e-4, (n, dim, dim))
    cov = a @ a.transpose(0, 2, 1)
    batch = band.variance(x, dev, cov)
    for i in range(n):
        one = band.variance_one(x[i].tolist(), dev[i].tolist(), cov[i].tolist())
        np.testing.assert_allclose(one, batch[i], rtol=1e-10)
    wrong = PostureScaleBand(k_bar, post)
    wrong.stiffness = np.linalg.inv(k_bar)  # broken: a wrong K̄ in the batch formula
    assert not np.allclose(wrong.variance(x, dev, cov), batch, rtol=1e-3)


def _synthetic(dim: int, n: int, seed: int):
    """x, ẋ, ẍ, u, excitation (n, dim) of a hand with the matrices of :func:`_matrices`
    tracking a smooth x_d (1 kHz; the estimators only need consistent rows)."""
    rng = np.random.default_rng(seed)
    m, d, k = _matrices(dim, np.random.default_rng(0))
    t = np.arange(n) * 1e-3
    f = rng.uniform(0.2, 0.6, dim)
    x = 0.04 * np.sin(2 * np.pi * f * t[:, None] + rng.uniform(0, 6, dim))
    xd = x + 0.004 * np.sin(2 * np.pi * 0.3 * f * t[:, None])
    v = np.gradient(x, 1e-3, axis=0)
    a = np.gradient(v, 1e-3, axis=0)
    e = 0.3 * np.sin(2 * np.pi * 5.0 * t)[:, None] * np.ones(dim)
    u = (xd - x) @ k - v @ d - a @ m + 0.05 * rng.standard_normal((n, dim))
    return x, v, a, u, e, (m, d, k)


def _assert_one_row_is_batch(est: IntentionEstimator, x0, v0, dim: int, monkeypatch) -> None:
    """One-row queries near ``x0``, ``v0`` against the batch query's rows. The GP's own
    one-row posterior (tested in test_fast_desired.py; its projected variance differs from the
    batch one by rounding of ~1e-9) is replaced by its batch one, so what is compared is the
    rotation, the bands and the D/M term."""
    rng = np.random.default_rng(1)
    X = x0 + rng.normal(0, 0.01, (5, dim))
    V = v0 + rng.normal(0, 0.05, (5, dim))
    bm, bv = est.predict_desired(X, V)  # batch (n > 1)
    gp = est._set.predict
    monkeypatch.setattr(
        est._set,
        "predict",
        lambda Z, desired, n: tuple(r[:1] for r in gp(np.vstack([Z, Z]), desired, n)),
    )
    for i in range(X.shape[0]):
        m, v = est.predict_desired(X[i], V[i])
        assert m.shape == v.shape == (1, dim)
        np.testing.assert_allclose(m[0] - X[i], bm[i] - X[i], rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(v[0], bv[i], rtol=1e-9)
    monkeypatch.undo()


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("knowledge", ["constant", "constant, no observer", "posture"])
def test_given_one_row_desired_equals_batch(dim, knowledge, monkeypatch):
    """Given ±20 % (one constant matrix, with and without the mass observer) and a given posture
    model: the one-row query equals the batch query's row, with the D/M term present."""
    x, v, a, u, e, (m, d, k) = _synthetic(dim, 3000, seed=dim)
    kw = dict(split_excitation=True, gp_every=10, impedance_rel_std=0.2)
    if dim == 3:
        kw.update(n_centres=2, n_position=2, n_velocity=2)
    if knowledge == "constant, no observer":
        kw["mass_observer"] = False
    if knowledge == "posture":
        kw["posture_impedance"] = _posture(dim, np.random.default_rng(0))
    est = IntentionEstimator(dim=dim, mu_m=m, mu_d=d, mu_k=k, **kw)
    est.update_batch(x, v, a, u, excitation=e)
    assert (est._dynamic_variance(x[:1]) is None) == (knowledge == "constant, no observer")
    xs, vs, _, _ = est.last_state
    _assert_one_row_is_batch(est, xs, vs, dim, monkeypatch)


@pytest.fixture(scope="module")
def identified():
    rec = simulate(
        HAND_M, HAND_D, HAND_K, seconds=20.0, seed=4, band=(2.0, 8.0),
        stiffness_slope=np.stack([5.0 * HAND_K] * 2), damping_slope=np.stack([5.0 * HAND_D] * 2),
    )  # fmt: skip
    x, v, a, u, e = rec.seed(0)
    est = IntentionEstimator(
        impedance="identify", gp_every=10, robot_mass=2.0, robot_damping=6.0,
        identifier_kwargs={"band": (2.0, 8.0), "posture": True},
    )  # fmt: skip
    est.update_batch(x, v, a, u, excitation=e)
    return est


def test_identified_one_row_desired_equals_batch(identified, monkeypatch):
    """A valid identification with its posture fit (the posture band and the posture D/M band):
    the one-row query equals the batch row; without the D/M term in the one-row path only
    (broken) it does not."""
    est = identified
    assert est.impedance_estimate is not None and est.impedance_estimate.valid
    assert est._posture_band() is not None and est._dynamic_band().posture is not None
    xs, vs, _, _ = est.last_state
    _assert_one_row_is_batch(est, xs, vs, 2, monkeypatch)
    _, full = est.predict_desired(np.vstack([xs, xs]), np.vstack([vs, vs]))
    keep = est._dynamic_variance
    monkeypatch.setattr(
        est, "_dynamic_variance", lambda p: keep(p) if p.__class__ is np.ndarray else None
    )
    _, broken = est.predict_desired(xs, vs)
    assert np.all(full[0] - broken[0] > 1e-3 * full[0])
