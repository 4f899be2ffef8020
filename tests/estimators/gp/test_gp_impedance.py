"""Impedance model: Monte-Carlo check of eqs. 11-14, closed forms, LML gradients, learning."""

import numpy as np
import pytest

from impenv.estimators.gp.impedance import ImpedanceModel
from impenv.estimators.gp.inputs import GPInputs, theta_path
from impenv.estimators.gp.kernels import SquaredExponential
from impenv.estimators.gp.learning import (
    IMPEDANCE_PARAMS,
    fit_impedance_hyperparameters,
    get_impedance_params,
    impedance_lml,
    set_impedance_params,
)


def rff_sampler(k: SquaredExponential, p: int, n_draws: int, n_feat: int, rng: np.random.Generator):
    """Random-Fourier-feature draws f(z) = sqrt(2 s^2/J) sum_j a_j cos(w_j.z + phi_j) whose
    covariance is exactly k (w ~ N(0, 2 diag(weights))). Returns f, df/dt, d^2f/dt^2 along a path.

    Independent of the kernel-derivative code: the derivatives are those of the cosines."""
    W = rng.normal(size=(n_draws, n_feat, p)) * np.sqrt(2.0 * k.weights(p))
    phi = rng.uniform(0, 2 * np.pi, (n_draws, n_feat))
    a = rng.normal(size=(n_draws, n_feat))
    c = np.sqrt(2.0 * k.variance / n_feat)

    def evaluate(z, dz=None, ddz=None):
        g = np.einsum("sjp,np->snj", W, z) + phi[:, None, :]
        f = c * np.einsum("sj,snj->sn", a, np.cos(g))
        if dz is None:
            return f
        wd = np.einsum("sjp,np->snj", W, dz)
        df = -c * np.einsum("sj,snj->sn", a, np.sin(g) * wd)
        wdd = np.einsum("sjp,np->snj", W, ddz)
        ddf = -c * np.einsum("sj,snj->sn", a, np.cos(g) * wd**2 + np.sin(g) * wdd)
        return f, df, ddf

    return evaluate


def points() -> GPInputs:
    x = np.array([[0.010, -0.005], [0.014, 0.002], [-0.02, 0.01]])
    xd = np.array([[0.08, -0.05], [0.06, 0.02], [-0.1, 0.04]])
    xdd = np.array([[0.5, 0.3], [-0.4, 0.1], [0.2, -0.6]])
    xddd = np.array([[3.0, -2.0], [1.0, 4.0], [-2.0, 1.0]])
    return GPInputs(x, xd, xdd, xddd, np.array([0.0, 0.03, 0.2]))


CASES = {
    "random_constant_prior_position": dict(
        theta="position",
        sigma_m2=0.8,
        k_d=SquaredExponential(16.0, [0.05, 0.05, 0.2, 0.2]),
        k_k=SquaredExponential(900.0, [0.05, 0.05, 0.2, 0.2]),
        xd_prior=0.004,
        mu_m=2.0,
        mu_d=12.0,
        mu_k=250.0,
        k_xd=SquaredExponential(1e-4, [0.02, 0.03]),
    ),
    "random_equilibrium_state": dict(
        theta="state",
        sigma_m2=0.5,
        k_d=SquaredExponential(16.0, [0.05, 0.05, 0.2, 0.2]),
        k_k=SquaredExponential(900.0, [0.05, 0.05, 0.2, 0.2]),
        k_xd=SquaredExponential(1e-4, [0.02, 0.03, 0.1, 0.1]),
    ),
    "deterministic_time": dict(theta="time", xd_prior=0.0, k_xd=SquaredExponential(1e-4, 0.15)),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_kernel_mean_and_cross_cov_match_monte_carlo(case):
    """Sample m, d(xi), k(xi), x_d independently (eq. 10), form u_imp (eq. 9) and compare the
    sample mean/covariance with mean() (eq. 11) and cov() (eqs. 13-14), plus the cross
    covariances with x_d and xdot_d, each within 4.5 Monte-Carlo standard errors."""
    kw = CASES[case]
    model = ImpedanceModel(dim=2, axis=1, noise_variance=0.0, **kw)
    rng = np.random.default_rng(11)
    A = points()
    S = GPInputs(
        np.array([[0.012, -0.002]]),
        np.array([[0.07, -0.03]]),
        np.array([[0.3, 0.2]]),
        np.array([[1.0, 1.0]]),
        np.array([0.05]),
    )
    N, J = 60000, 3
    PA = theta_path(A, model.theta)
    PS = theta_path(S, model.theta)
    p = PA.theta.shape[1]
    fx = rff_sampler(model.k_xd, p, N, J, rng)
    both = [np.vstack([getattr(PA, f), getattr(PS, f)]) for f in ("theta", "dtheta", "ddtheta")]
    f, df, ddf = fx(*both)
    fA, dfA, ddfA = f[:, :3], df[:, :3], ddf[:, :3]
    i = model.axis
    if model.xd_prior == "equilibrium":
        e, ed, edd = fA, dfA, ddfA
        xd_star, xdd_star = S.x[0, i] + f[:, 3], S.xdot[0, i] + df[:, 3]
    else:
        c = float(model.xd_prior)
        e, ed, edd = c + fA - A.x[:, i], dfA - A.xdot[:, i], ddfA - A.xddot[:, i]
        xd_star, xdd_star = c + f[:, 3], df[:, 3]
    m = model.mu_m + np.sqrt(model.sigma_m2) * rng.normal(size=(N, 1))
    d = model.mu_d + (rff_sampler(model.k_d, 4, N, J, rng)(A.xi) if model.k_d else 0.0)
    k = model.mu_k + (rff_sampler(model.k_k, 4, N, J, rng)(A.xi) if model.k_k else 0.0)
    u = m * edd + d * ed + k * e  # (N, 3)

    def check(samples_a, samples_b, analytic, what):
        da = samples_a - samples_a.mean(0)
        db = samples_b - samples_b.mean(0)
        prod = np.einsum("si,sj->sij", da, db)
        est = prod.mean(0)
        se = prod.std(0) / np.sqrt(N)
        z = (est - analytic) / se
        assert np.all(np.abs(z) < 4.5), (what, est, analytic, z)

    mean_z = (u.mean(0) - model.mean(A)) / (u.std(0) / np.sqrt(N))
    assert np.all(np.abs(mean_z) < 4.5), (u.mean(0), model.mean(A))
    check(u, u, model.cov(A), "cov")
    check(u, xd_star[:, None], model.cross_xd(A, S), "cross_xd")
    check(u, xdd_star[:, None], model.cross_xd_dot(A, S), "cross_xd_dot")
    assert np.var(xd_star) == pytest.approx(model.prior_var_xd(S)[0], rel=0.05)
    assert np.var(xdd_star) == pytest.approx(model.prior_var_xd_dot(S)[0], rel=0.05)
    np.testing.assert_allclose(np.diag(model.cov(A)), model.diag(A), rtol=1e-10)


def test_deterministic_variance_closed_form_theta_time():
    """theta = t, SE k_xd = s^2 exp(-w tau^2), deterministic impedance, equilibrium prior:
    Var[u] = s^2 ((mu_k - 2 w mu_m)^2 + 2 w mu_d^2 + 8 w^2 mu_m^2) (derived by hand from eq. 14)."""
    s2, ell = 2e-4, 0.2
    w = 1 / (2 * ell**2)
    mu_m, mu_d, mu_k = 3.0, 15.0, 300.0
    model = ImpedanceModel(
        dim=1,
        theta="time",
        mu_m=mu_m,
        mu_d=mu_d,
        mu_k=mu_k,
        k_xd=SquaredExponential(s2, ell),
        noise_variance=0.0,
    )
    A = GPInputs(np.zeros((2, 1)), np.zeros((2, 1)), np.zeros((2, 1)), None, np.array([0.0, 0.1]))
    expected = s2 * ((mu_k - 2 * w * mu_m) ** 2 + 2 * w * mu_d**2 + 8 * w**2 * mu_m**2)
    np.testing.assert_allclose(model.diag(A), expected, rtol=1e-12)
    # Cov[u(t), x_d(t)] at coincident time: s^2 (mu_k - 2 w mu_m)
    np.testing.assert_allclose(
        np.diag(model.cross_xd(A, A)), s2 * (mu_k - 2 * w * mu_m), rtol=1e-12
    )


def test_equilibrium_prior_mean_is_zero_and_constant_prior_mean_is_eq11():
    A = points()
    eq = ImpedanceModel(mu_m=2.0, mu_d=10.0, mu_k=200.0)
    np.testing.assert_array_equal(eq.mean(A), 0.0)
    np.testing.assert_array_equal(eq.prior_mean_xd(A), A.x[:, 0])
    c = ImpedanceModel(axis=1, mu_m=2.0, mu_d=10.0, mu_k=200.0, xd_prior=0.01)
    expected = 2.0 * (-A.xddot[:, 1]) + 10.0 * (-A.xdot[:, 1]) + 200.0 * (0.01 - A.x[:, 1])
    np.testing.assert_allclose(c.mean(A), expected)


def test_blocked_covariance_equals_unblocked_and_noise_on_diagonal():
    rng = np.random.default_rng(3)
    n = 11
    A = GPInputs(rng.normal(0, 0.02, (n, 2)), rng.normal(0, 0.1, (n, 2)), rng.normal(0, 1, (n, 2)))
    kw = dict(k_k=SquaredExponential(100.0, 0.1), sigma_m2=0.3, noise_variance=0.05)
    full = ImpedanceModel(**kw).cov(A, noise=True)
    blocked = ImpedanceModel(block_size=3, **kw).cov(A, noise=True)
    np.testing.assert_allclose(blocked, full, rtol=1e-12)
    np.testing.assert_allclose(np.diag(full), ImpedanceModel(**kw).diag(A, noise=True), rtol=1e-12)
    cross = ImpedanceModel(**kw).cov(A, A.subset(slice(0, 4)))
    np.testing.assert_allclose(cross, full[:, :4] - 0.05 * np.eye(n)[:, :4], rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(theta="velocity"),
        dict(mu_k=-1.0),
        dict(axis=2),
        dict(xd_prior="zero"),
        dict(noise_variance=np.nan),
        dict(k_xd=SquaredExponential(1e-4, [0.02, 0.02, 0.1])),
    ],
)
def test_invalid_configuration_raises(kwargs):
    with pytest.raises(ValueError):
        ImpedanceModel(**kwargs)


def test_missing_acceleration_raises_when_mass_term_active():
    A = GPInputs(np.zeros((3, 2)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="xddot"):
        ImpedanceModel(theta="position").cov(A)
    # no mass term, or the paper's state approximation: no acceleration needed
    ImpedanceModel(theta="position", mu_m=0.0).cov(A)
    ImpedanceModel(theta="state", zero_higher=True).cov(A)


@pytest.mark.parametrize("random", [False, True])
def test_lml_gradient_matches_finite_differences(random):
    rng = np.random.default_rng(5)
    n = 30
    A = GPInputs(rng.normal(0, 0.02, (n, 2)), rng.normal(0, 0.1, (n, 2)), rng.normal(0, 1, (n, 2)))
    y = rng.normal(0, 2, n)
    kw = {}
    if random:
        kw = dict(
            sigma_m2=0.5,
            k_d=SquaredExponential(25.0, 0.2),
            k_k=SquaredExponential(2500.0, 0.2),
            xd_prior=0.01,
            k_hat=SquaredExponential(1.0, 0.3),
        )
    model = ImpedanceModel(noise_variance=0.05, **kw)
    _, g = impedance_lml(model, A, y)
    p0 = get_impedance_params(model)
    h = 1e-6
    for name in IMPEDANCE_PARAMS:
        for j in range(p0[name].size):
            vals = []
            for s in (1, -1):
                pp = {k: v.copy() for k, v in p0.items()}
                pp[name][j] *= np.exp(s * h)
                set_impedance_params(model, pp)
                vals.append(impedance_lml(model, A, y)[0])
            set_impedance_params(model, p0)
            fd = (vals[0] - vals[1]) / (2 * h)
            assert g[name][j] == pytest.approx(fd, rel=1e-5, abs=1e-6), (name, j)


def test_learning_recovers_impedance_ratios_on_prior_data():
    """Data drawn from the impedance prior (RFF x_d, theta = x along a 4 cm oscillation, known
    mu's). With the k_xd variance fixed at its true value, the LML optimum recovers the ratios
    mu_d/mu_k and mu_m/mu_k, the k_xd length scale and the noise; the absolute mu_k (set by the
    amplitude of a single sampled x_d) only roughly. The LML improves over the initial guess."""
    rng = np.random.default_rng(8)
    true = ImpedanceModel(
        dim=1,
        mu_m=2.0,
        mu_d=20.0,
        mu_k=250.0,
        k_xd=SquaredExponential(1e-4, 0.02),
        noise_variance=0.01,
    )
    t = np.linspace(0, 6, 150)[:, None]
    A = GPInputs(0.04 * np.sin(2 * t), 0.08 * np.cos(2 * t), -0.16 * np.sin(2 * t), t=t[:, 0])
    P = theta_path(A, "position")
    f, df, ddf = rff_sampler(true.k_xd, 1, 1, 2000, rng)(P.theta, P.dtheta, P.ddtheta)
    y = 250.0 * f[0] + 20.0 * df[0] + 2.0 * ddf[0] + rng.normal(0, 0.1, t.size)
    model = ImpedanceModel(
        dim=1,
        mu_m=1.0,
        mu_d=5.0,
        mu_k=100.0,
        k_xd=SquaredExponential(1e-4, 0.05),
        noise_variance=0.1,
    )
    lml0 = impedance_lml(model, A, y)[0]
    res = fit_impedance_hyperparameters(model, A, y, n_restarts=0, random_state=0)
    assert res.log_marginal_likelihood > lml0 + 100
    assert model.mu_d / model.mu_k == pytest.approx(20.0 / 250.0, rel=0.25)
    assert model.mu_m / model.mu_k == pytest.approx(2.0 / 250.0, rel=0.25)
    assert model.mu_k == pytest.approx(250.0, rel=0.5)
    assert float(model.k_xd.length_scale) == pytest.approx(0.02, rel=0.2)
    assert model.noise_variance == pytest.approx(0.01, rel=0.3)


@pytest.mark.parametrize("case", sorted(CASES))
def test_impedance_covariance_symmetric_psd_on_random_inputs(case):
    rng = np.random.default_rng(12)
    n = 40
    A = GPInputs(
        rng.normal(0, 0.03, (n, 2)),
        rng.normal(0, 0.1, (n, 2)),
        rng.normal(0, 1, (n, 2)),
        rng.normal(0, 10, (n, 2)),
        rng.uniform(0, 2, n),
    )
    model = ImpedanceModel(dim=2, axis=0, noise_variance=0.0, **CASES[case])
    K = model.cov(A)
    B = A.subset(np.arange(n)[::-1])
    KB = model.cov(A, B)  # not symmetrised internally: checks k(a, b) = k(b, a) directly
    np.testing.assert_allclose(KB[:, ::-1], KB[:, ::-1].T, rtol=1e-9, atol=1e-12 * np.abs(K).max())
    assert np.linalg.eigvalsh(K).min() > -1e-9 * np.abs(K).max()
    np.testing.assert_allclose(model.diag(A), np.diag(K), rtol=1e-10)


def test_hyperprior_pins_parameters_and_reported_lml_is_the_likelihood():
    rng = np.random.default_rng(9)
    t = np.linspace(0, 3, 60)[:, None]
    A = GPInputs(0.04 * np.sin(2 * t), 0.08 * np.cos(2 * t), -0.16 * np.sin(2 * t))
    y = 300.0 * 0.01 * np.sin(9 * t[:, 0]) + rng.normal(0, 0.1, 60)
    model = ImpedanceModel(dim=1, mu_m=2.0, mu_d=15.0, mu_k=300.0, noise_variance=0.5)
    res = fit_impedance_hyperparameters(
        model, A, y, n_restarts=0, log_prior_std={"mu_m": 1e-4, "mu_d": 1e-4, "mu_k": 1e-4}
    )
    assert model.mu_m == pytest.approx(2.0, rel=1e-3)
    assert model.mu_d == pytest.approx(15.0, rel=1e-3)
    assert model.mu_k == pytest.approx(300.0, rel=1e-3)
    assert model.noise_variance != pytest.approx(0.5, rel=0.05)  # unpinned parameters move
    assert res.log_marginal_likelihood == pytest.approx(impedance_lml(model, A, y, ())[0])
    with pytest.raises(ValueError, match="log_prior_std"):
        fit_impedance_hyperparameters(model, A, y, n_restarts=0, log_prior_std={"mu_x": 1.0})
    with pytest.raises(ValueError, match="unknown fixed"):
        fit_impedance_hyperparameters(model, A, y, fixed=("stiffness",))
