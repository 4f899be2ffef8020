"""Naive SE baseline: LML gradient, hyperparameter recovery, no acceleration input, seeding."""

import numpy as np
import pytest

from impenv.estimators.gp.inputs import GPInputs
from impenv.estimators.gp.kernels import SquaredExponential
from impenv.estimators.gp.naive import NaiveModel


def prior_data(n: int, rng: np.random.Generator):
    """Forces drawn exactly from GP(0, SE) + noise with known hyperparameters on xi = [x, xdot]."""
    A = GPInputs(rng.uniform(-0.1, 0.1, (n, 1)), rng.uniform(-0.5, 0.5, (n, 1)))
    true = SquaredExponential(4.0, [0.02, 0.1])
    K = true(A.xi) + 0.05 * np.eye(n)
    y = np.linalg.cholesky(K) @ rng.normal(size=n)
    return A, y


def test_lml_gradient_matches_finite_differences():
    rng = np.random.default_rng(0)
    A, y = prior_data(40, rng)
    model = NaiveModel(dim=1, noise_variance=0.3)
    _, g = model.log_marginal_likelihood(A, y)
    th = model.theta
    h = 1e-6
    for j in range(th.size):
        e = np.zeros(th.size)
        e[j] = h
        fd = (
            model.log_marginal_likelihood(A, y, th + e)[0]
            - model.log_marginal_likelihood(A, y, th - e)[0]
        ) / (2 * h)
        assert g[j] == pytest.approx(fd, rel=1e-5, abs=1e-7)


def test_optimisation_recovers_known_hyperparameters():
    rng = np.random.default_rng(1)
    A, y = prior_data(200, rng)
    model = NaiveModel(dim=1, kernel=SquaredExponential(1.0, [0.1, 0.5]), noise_variance=1.0)
    model.fit_hyperparameters(A, y, n_restarts=1, random_state=0)
    p = model.kernel.get_params()
    assert p["variance"][0] == pytest.approx(4.0, rel=0.5)
    np.testing.assert_allclose(p["length_scale"], [0.02, 0.1], rtol=0.2)
    assert model.noise_variance == pytest.approx(0.05, rel=0.4)
    assert model.optimization_.n_starts == 2


def test_seeded_restarts_are_deterministic():
    rng = np.random.default_rng(2)
    A, y = prior_data(40, rng)
    thetas = []
    for _ in range(2):
        m = NaiveModel(dim=1).fit_hyperparameters(A, y, n_restarts=2, random_state=123)
        thetas.append(m.theta)
    np.testing.assert_array_equal(thetas[0], thetas[1])


def test_inputs_exclude_acceleration():
    """Admittance leak: the naive model sees [x, xdot] only, so xddot cannot change it."""
    rng = np.random.default_rng(3)
    x, v = rng.normal(0, 0.02, (10, 2)), rng.normal(0, 0.1, (10, 2))
    m = NaiveModel()
    K1 = m.cov(GPInputs(x, v, rng.normal(size=(10, 2))))
    K2 = m.cov(GPInputs(x, v, rng.normal(size=(10, 2))))
    np.testing.assert_array_equal(K1, K2)
    np.testing.assert_array_equal(m.mean(GPInputs(x, v)), 0.0)
    np.testing.assert_allclose(
        m.diag(GPInputs(x, v), noise=True), np.diag(m.cov(GPInputs(x, v), noise=True))
    )


def test_skips_non_finite_and_validates():
    rng = np.random.default_rng(4)
    A, y = prior_data(30, rng)
    y[5] = np.nan
    NaiveModel(dim=1).fit_hyperparameters(A, y, n_restarts=0, random_state=0)
    with pytest.raises(ValueError, match="noise_variance"):
        NaiveModel(noise_variance=0.0)
    with pytest.raises(ValueError, match="axes"):
        NaiveModel(dim=2).cov(A)


@pytest.mark.parametrize("bad", [-1, 1.5, True])
def test_negative_or_fractional_restarts_raise(bad: object) -> None:
    A, y = prior_data(30, np.random.default_rng(3))
    model = NaiveModel(2, SquaredExponential(1.0, [0.05, 0.2]), 0.1)
    with pytest.raises(ValueError, match="n_restarts"):
        model.fit_hyperparameters(A, y, n_restarts=bad, random_state=0)
    model.fit_hyperparameters(A, y, n_restarts=0, random_state=0)  # 0 restarts: x0 only
    assert model.optimization_.n_starts == 1
