"""Kernels: finite-difference checks of every derivative, symmetry/PSD, diag, conventions."""

import numpy as np
import pytest

from impenv.estimators.gp.inputs import GPInputs, ThetaPath, theta_path
from impenv.estimators.gp.kernels import (
    ALL_ORDERS,
    ConstantKernel,
    SquaredExponential,
    WhiteKernel,
    paper_to_standard_length_scale,
    standard_to_paper_length_scale,
)

RTOL = 1e-5


def traj(t: np.ndarray, phase: float) -> GPInputs:
    """Smooth 2-D trajectory with analytic velocity, acceleration and jerk (a few cm, ~0.1 m/s)."""
    w = np.array([2.6, 1.7])
    amp = np.array([0.04, 0.03])
    g = np.outer(t, w) + phase
    x = amp * np.sin(g)
    xd = amp * w * np.cos(g)
    xdd = -amp * w**2 * np.sin(g)
    xddd = -amp * w**3 * np.cos(g)
    return GPInputs(x, xd, xdd, xddd, t)


def kernel_for(mode: str, convention: str) -> SquaredExponential:
    ls = {"time": [0.3], "position": [0.02, 0.03], "state": [0.02, 0.03, 0.1, 0.08]}[mode]
    ls = np.array(ls)
    if convention == "paper":
        ls = standard_to_paper_length_scale(ls)
    return SquaredExponential(1.7, ls, convention=convention)


def rel_err(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


@pytest.mark.parametrize("convention", ["standard", "paper"])
@pytest.mark.parametrize("mode", ["time", "position", "state"])
def test_time_derivatives_match_finite_differences_along_trajectory(mode, convention):
    """Each analytic d^(i+j)k/dt^i dt'^j equals the central difference (in t or t') of the
    analytic derivative one order lower, along theta(t) built from a smooth trajectory; the
    order-(0,0) term is k itself. Covers theta = t, x, [x, xdot] with the full chain rule."""
    rng = np.random.default_rng(1)
    k = kernel_for(mode, convention)
    t1, t2 = rng.uniform(0, 2, 5), rng.uniform(0, 2, 4)

    def P(t, ph):
        return theta_path(traj(t, ph), mode)

    D = k.time_derivatives(P(t1, 0.0), P(t2, 0.4))
    np.testing.assert_allclose(D[(0, 0)], k(P(t1, 0.0).theta, P(t2, 0.4).theta), rtol=1e-12)
    h = 1e-5
    for i, j in ALL_ORDERS:
        if i > 0:
            lo = (i - 1, j)
            fd = (
                k.time_derivatives(P(t1 + h, 0.0), P(t2, 0.4), [lo])[lo]
                - k.time_derivatives(P(t1 - h, 0.0), P(t2, 0.4), [lo])[lo]
            ) / (2 * h)
            assert rel_err(D[(i, j)], fd) < RTOL, (mode, i, j, "t")
        if j > 0:
            lo = (i, j - 1)
            fd = (
                k.time_derivatives(P(t1, 0.0), P(t2 + h, 0.4), [lo])[lo]
                - k.time_derivatives(P(t1, 0.0), P(t2 - h, 0.4), [lo])[lo]
            ) / (2 * h)
            assert rel_err(D[(i, j)], fd) < RTOL, (mode, i, j, "t'")


def test_input_gradient_matches_finite_differences():
    rng = np.random.default_rng(2)
    k = SquaredExponential(0.8, [0.3, 0.5, 0.2])
    X, Y = rng.normal(size=(4, 3)) * 0.3, rng.normal(size=(5, 3)) * 0.3
    G = k.gradient_x1(X, Y)
    h = 1e-6
    for d in range(3):
        e = np.zeros(3)
        e[d] = h
        fd = (k(X + e, Y) - k(X - e, Y)) / (2 * h)
        assert rel_err(G[:, :, d], fd) < RTOL


def test_directional_second_input_derivatives_match_finite_differences():
    """With theta_ddot = 0, d^2k/dt dt' is the mixed directional input derivative a^T H b."""
    rng = np.random.default_rng(3)
    k = SquaredExponential(1.0, [0.4, 0.7])
    X, Y = rng.normal(size=(3, 2)) * 0.5, rng.normal(size=(4, 2)) * 0.5
    a, b = rng.normal(size=(3, 2)), rng.normal(size=(4, 2))
    z1, z2 = np.zeros_like(X), np.zeros_like(Y)
    D = k.time_derivatives(ThetaPath(X, a, z1), ThetaPath(Y, b, z2), [(1, 1), (2, 2)])
    h = 1e-4
    fd = (
        k(X + h * a, Y + h * b)
        - k(X + h * a, Y - h * b)
        - k(X - h * a, Y + h * b)
        + k(X - h * a, Y - h * b)
    ) / (4 * h * h)
    assert rel_err(D[(1, 1)], fd) < 1e-6


@pytest.mark.parametrize("convention", ["standard", "paper"])
def test_length_scale_gradient_of_time_derivatives(convention):
    rng = np.random.default_rng(4)
    k = kernel_for("state", convention)
    P1 = theta_path(traj(rng.uniform(0, 2, 4), 0.0), "state")
    P2 = theta_path(traj(rng.uniform(0, 2, 3), 1.0), "state")
    G = k.time_derivatives(P1, P2, length_scale_gradient=True)
    h = 1e-6
    ls0 = k.length_scale.copy()
    for q in range(ls0.size):
        e = np.zeros(ls0.size)
        e[q] = h
        k.length_scale = ls0 * np.exp(e)
        Dp = k.time_derivatives(P1, P2)
        k.length_scale = ls0 * np.exp(-e)
        Dm = k.time_derivatives(P1, P2)
        k.length_scale = ls0
        for o in ALL_ORDERS:
            assert rel_err(G[o][1][q], (Dp[o] - Dm[o]) / (2 * h)) < RTOL, (o, q)


@pytest.mark.parametrize(
    "kernel",
    [
        SquaredExponential(1.3, [0.5, 0.2]),
        SquaredExponential(0.7, 0.4, convention="paper"),
        SquaredExponential(1.0, [0.5, 0.2]) + WhiteKernel(0.1),
        SquaredExponential(1.0, [0.5, 0.2]) * ConstantKernel(2.0) + SquaredExponential(0.5, 1.0),
        2.0 * SquaredExponential(1.0, [0.3, 0.6]) * SquaredExponential(1.0, [1.0, 0.2]),
    ],
)
def test_hyperparameter_gradient_symmetry_psd_and_diag(kernel):
    rng = np.random.default_rng(5)
    X = rng.normal(size=(25, 2)) * 0.5
    K, G = kernel(X, eval_gradient=True)
    np.testing.assert_allclose(K, K.T, atol=1e-14)
    assert np.linalg.eigvalsh(K).min() > -1e-10 * np.abs(K).max()
    np.testing.assert_allclose(kernel.diag(X), np.diag(K), rtol=1e-12)
    theta = kernel.theta
    assert G.shape == (25, 25, theta.size)
    h = 1e-6
    for j in range(theta.size):
        e = np.zeros(theta.size)
        e[j] = h
        fd = (kernel.clone_with_theta(theta + e)(X) - kernel.clone_with_theta(theta - e)(X)) / (
            2 * h
        )
        assert rel_err(G[:, :, j], fd) < RTOL


@pytest.mark.parametrize("mode", ["time", "position", "state"])
def test_time_derivative_matrix_symmetric_psd_and_diagonal(mode):
    """The joint covariance of [x_d, dx_d/dt, d^2x_d/dt^2] at n points is symmetric PSD and the
    diagonal evaluation matches the full matrices."""
    rng = np.random.default_rng(6)
    k = kernel_for(mode, "standard")
    P = theta_path(traj(rng.uniform(0, 3, 12), 0.0), mode)
    D = k.time_derivatives(P, P)
    J = np.block([[D[(i, j)] for j in range(3)] for i in range(3)])
    np.testing.assert_allclose(J, J.T, rtol=1e-10, atol=1e-12 * np.abs(J).max())
    assert np.linalg.eigvalsh(J).min() > -1e-8 * np.abs(J).max()
    Dd = k.time_derivatives(P, P, diagonal=True)
    for o in ALL_ORDERS:
        np.testing.assert_allclose(Dd[o], np.diag(D[o]), rtol=1e-10, atol=1e-14)


def test_conventions_and_conversion():
    rng = np.random.default_rng(7)
    X, Y = rng.normal(size=(6, 2)), rng.normal(size=(5, 2))
    ls_std = np.array([0.3, 0.8])
    k_std = SquaredExponential(2.0, ls_std)
    k_pap = SquaredExponential(2.0, standard_to_paper_length_scale(ls_std), convention="paper")
    np.testing.assert_allclose(k_std(X, Y), k_pap(X, Y), rtol=1e-13)
    np.testing.assert_allclose(
        paper_to_standard_length_scale(standard_to_paper_length_scale(ls_std)), ls_std
    )
    # paper convention: exp(-r^2 / l) exactly (eq. 16)
    r = X[0] - Y[0]
    l_p = np.array([0.05, 0.3])
    expected = 1e-4 * np.exp(-np.sum(r**2 / l_p))
    assert SquaredExponential(1e-4, l_p, convention="paper")(X[:1], Y[:1])[0, 0] == pytest.approx(
        expected
    )


def test_state_theta_path_with_and_without_higher_derivatives():
    A = traj(np.linspace(0, 1, 7), 0.2)
    full = theta_path(A, "state")
    np.testing.assert_array_equal(full.dtheta, np.hstack([A.xdot, A.xddot]))
    np.testing.assert_array_equal(full.ddtheta, np.hstack([A.xddot, A.xdddot]))
    approx = theta_path(GPInputs(A.x, A.xdot), "state", zero_higher=True)
    np.testing.assert_array_equal(approx.dtheta, np.hstack([A.xdot, np.zeros_like(A.x)]))
    np.testing.assert_array_equal(approx.ddtheta, np.zeros((7, 4)))
    with pytest.raises(ValueError, match="xdddot"):
        theta_path(GPInputs(A.x, A.xdot, A.xddot), "state")
    with pytest.raises(ValueError, match="theta mode"):
        theta_path(A, "velocity")


def test_theta_bounds_and_params_round_trip():
    k = SquaredExponential(2.0, [0.1, 0.2], fixed=("variance",)) + WhiteKernel(0.3)
    assert k.theta.shape == (3,)
    assert k.bounds.shape == (3, 2)
    k2 = k.clone_with_theta(k.theta + np.log(2.0))
    p = k2.get_params()
    np.testing.assert_allclose(p["k1__length_scale"], [0.2, 0.4])
    np.testing.assert_allclose(p["k1__variance"], [2.0])
    np.testing.assert_allclose(p["k2__noise_level"], [0.6])
    with pytest.raises(ValueError, match="unknown hyperparameter"):
        SquaredExponential().set_params(lengthscale=1.0)
    with pytest.raises(ValueError, match="convention"):
        SquaredExponential(convention="half")
