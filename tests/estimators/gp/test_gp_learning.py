"""Learning the impedance priors: the scale symmetry of the likelihood and MAP-II on a simulated
impedance human (numpy, independent of the env)."""

from __future__ import annotations

import numpy as np
import pytest
from simulated_human import simulate_human

from impenv.estimators.gp.estimator import IntentionEstimator
from impenv.estimators.gp.impedance import ImpedanceModel
from impenv.estimators.gp.inputs import GPInputs
from impenv.estimators.gp.kernels import SquaredExponential
from impenv.estimators.gp.learning import (
    DEFAULT_LOG_BOUNDS,
    fit_impedance_hyperparameters,
    impedance_lml,
)
from impenv.estimators.gp.regression import ExactGP

HUMAN = {"m": np.array([1.5, 1.5]), "d": np.array([10.0, 12.0]), "k": np.array([120.0, 150.0])}


def simulate(periods: float = 3.0, noise: float = 0.05, seed: int = 0, dt: float = 1e-3):
    """HUMAN behind a 2 kg, 6 Ns/m handle (see simulated_human): x, ẋ, ẍ, noisy u, x_d."""
    return simulate_human(
        HUMAN["m"], HUMAN["d"], HUMAN["k"], periods=periods, noise=noise, seed=seed, dt=dt
    )[1:]


@pytest.fixture(scope="module")
def episode():
    return simulate()


def _ratio(est, X, V, xd) -> float:
    mean, _ = est.predict_desired(X, V)
    return float(np.sqrt(np.mean((mean - xd) ** 2)) / np.sqrt(np.mean((X - xd) ** 2)))


@pytest.mark.parametrize("c", [0.25, 4.0])
def test_likelihood_sees_mu_times_sigma_only_but_xd_scales_as_one_over_mu(episode, c):
    """Why the absolute impedance cannot be learned: scaling every mu by c and the k_xd variance
    by 1/c^2 leaves the LML unchanged, while the posterior x_d - x scales by 1/c."""
    X, V, A, U, _ = episode
    sl = slice(0, 2400, 30)
    inp = GPInputs(X[sl], V[sl], A[sl])

    def model(scale: float) -> ImpedanceModel:
        return ImpedanceModel(
            theta="state",
            mu_m=3.0 * scale,
            mu_d=15.0 * scale,
            mu_k=300.0 * scale,
            k_xd=SquaredExponential(7e-6 / scale**2, [0.02, 0.02, 0.3, 0.3]),
            noise_variance=1e-2,
            zero_higher=True,
        )

    a, b = model(1.0), model(c)
    assert impedance_lml(a, inp, U[sl, 0], ())[0] == pytest.approx(
        impedance_lml(b, inp, U[sl, 0], ())[0], rel=1e-9
    )
    dev_a = ExactGP(a).fit(inp, U[sl, 0]).predict_desired(inp, return_std=False) - X[sl, 0]
    dev_b = ExactGP(b).fit(inp, U[sl, 0]).predict_desired(inp, return_std=False) - X[sl, 0]
    np.testing.assert_allclose(dev_b, dev_a / c, rtol=1e-6, atol=1e-12)
    assert np.abs(dev_a).max() > 1e-4  # the estimate is not trivially x


def test_map_ii_keeps_damping_physical_and_beats_ml_and_trivial(episode):
    """Pure ML (hyperprior_std=None) drives mu_d to its lower bound on admittance data (the
    damping term is nearly invisible under theta = [x, xdot] with acceleration zeroed, and the
    mass / stiffness terms absorb the force); the default log-normal hyperprior (MAP-II) keeps
    every mu within a small factor of the truth and gives a better x_d than ML and than x."""
    X, V, A, U, xd = episode
    n = X.shape[0]
    tr, te = slice(0, n // 3, 10), slice(n // 3, None, 11)  # first period / later periods
    kw = dict(optimize_points=150, n_restarts=0)  # start: the paper's 3 / 15 / 300
    ml = IntentionEstimator(hyperprior_std=None, **kw).fit(X[tr], V[tr], A[tr], U[tr], True)
    mp = IntentionEstimator(**kw).fit(X[tr], V[tr], A[tr], U[tr], optimize=True)
    assert all(q.mu_d < 1.01 * DEFAULT_LOG_BOUNDS["mu_d"][0] for q in ml.parameters())
    for i, q in enumerate(mp.parameters()):
        assert 0.5 < q.mu_d / HUMAN["d"][i] < 2.0
        assert 0.25 < q.mu_m / HUMAN["m"][i] < 4.0
        assert 0.25 < q.mu_k / HUMAN["k"][i] < 4.0
    r_ml, r_map = _ratio(ml, X[te], V[te], xd[te]), _ratio(mp, X[te], V[te], xd[te])
    assert r_map < 0.85
    assert r_map < r_ml - 0.1


def test_hyperprior_is_centred_at_the_constructor_values(episode):
    """Refitting starts from the learned values but pulls towards the user's priors: two
    consecutive fits give the same result (no drift of the hyperprior centre)."""
    X, V, A, U, _ = episode
    sl = slice(0, X.shape[0] // 3, 20)
    est = IntentionEstimator(optimize_points=80, n_restarts=0, hyperprior_std=0.1)
    first = est.fit(X[sl], V[sl], A[sl], U[sl], optimize=True).parameters()
    second = est.fit(X[sl], V[sl], A[sl], U[sl], optimize=True).parameters()
    for a, b in zip(first, second, strict=True):
        assert b.mu_d == pytest.approx(a.mu_d, rel=2e-2)
        assert b.mu_k == pytest.approx(a.mu_k, rel=2e-2)
        assert 15.0 / 1.5 < a.mu_d < 15.0 * 1.5  # a tight prior pins mu_d near its centre


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), {"mu_x": 0.5}, {"mu_d": 0.0}])
def test_bad_hyperprior_std_raises(bad):
    with pytest.raises(ValueError, match="hyperprior_std"):
        IntentionEstimator(hyperprior_std=bad)


def test_per_length_scale_bounds_are_respected_and_checked(episode):
    X, V, A, U, _ = episode
    sl = slice(0, 2400, 30)
    inp = GPInputs(X[sl], V[sl], A[sl])
    model = ImpedanceModel(theta="state", zero_higher=True, k_xd=SquaredExponential(7e-6, 0.05))
    model.k_xd.length_scale = np.array([0.02, 0.02, 0.3, 0.3])
    hi = np.array([10.0, 10.0, 0.35, 0.35])  # unbounded, the velocity scales run to 10 m/s
    fit_impedance_hyperparameters(
        model, inp, U[sl, 0], n_restarts=0, bounds={"xd_length_scale": (1e-3, hi)}
    )
    ls = np.asarray(model.k_xd.length_scale)
    assert np.all(ls <= hi * (1 + 1e-9))
    np.testing.assert_allclose(ls[2:], hi[2:], rtol=1e-6)  # the per-entry bound is active
    with pytest.raises(ValueError, match="bounds"):
        fit_impedance_hyperparameters(model, inp, U[sl, 0], bounds={"mu_k": (500.0, 100.0)})
