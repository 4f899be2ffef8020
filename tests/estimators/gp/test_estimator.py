"""IntentionEstimator on a numpy-simulated impedance human pushing an admittance handle."""

from __future__ import annotations

import numpy as np
import pytest
from simulated_human import simulate_human

from impenv.estimators.gp.estimator import IntentionEstimator, principal_axes
from impenv.estimators.gp.metrics import smse

HUMAN = {"m": np.array([1.5, 1.5]), "d": np.array([10.0, 12.0]), "k": np.array([120.0, 150.0])}


def simulate(robot_damping=6.0, periods=3.0, noise=0.05, seed=0, dt=1e-3):
    """The per-axis impedance human HUMAN: t, x, ẋ, ẍ, noisy u, x_d (see simulated_human)."""
    return simulate_human(
        HUMAN["m"], HUMAN["d"], HUMAN["k"], robot_damping, periods=periods, noise=noise,
        seed=seed, dt=dt,
    )  # fmt: skip


@pytest.fixture(scope="module")
def episode():
    return simulate()


def _truth_priors(scale=1.0):
    return {"mu_m": scale * HUMAN["m"], "mu_d": scale * HUMAN["d"], "mu_k": scale * HUMAN["k"]}


def _xd_scores(est, X, V, xd):
    mean, var = est.predict_desired(X, V)
    rmse = np.sqrt(np.mean((mean - xd) ** 2))
    trivial = np.sqrt(np.mean((X - xd) ** 2))
    cover = np.mean(np.abs(mean - xd) <= 2 * np.sqrt(var))
    return rmse / trivial, cover, mean


@pytest.mark.parametrize("scale", [0.8, 1.2])
def test_sparse_intention_beats_trivial_with_priors_within_20_percent(episode, scale):
    t, X, V, A, U, xd = episode
    est = IntentionEstimator(**_truth_priors(scale))
    tr = slice(0, len(t) // 3, 5)
    est.fit(X[tr], V[tr], A[tr], U[tr])
    te = slice(len(t) // 3, None, 11)  # later repetitions
    ratio, cover, _ = _xd_scores(est, X[te], V[te], xd[te])
    assert ratio < 0.5
    assert cover > 0.8


def test_wrong_force_sign_puts_intention_on_the_wrong_side(episode):
    """NOTES: a flipped force sign leaves SMSE unchanged but x̂_d ends up behind x."""
    t, X, V, A, U, xd = episode
    tr, te = slice(0, len(t) // 3, 5), slice(len(t) // 3, None, 11)
    good = IntentionEstimator(**_truth_priors()).fit(X[tr], V[tr], A[tr], U[tr])
    bad = IntentionEstimator(**_truth_priors()).fit(X[tr], V[tr], A[tr], -U[tr])
    r_good, _, m_good = _xd_scores(good, X[te], V[te], xd[te])
    r_bad, _, m_bad = _xd_scores(bad, X[te], V[te], xd[te])
    assert r_good < 0.5 < 1.0 < r_bad
    true_offset = xd[te] - X[te]
    assert np.sum((m_good - X[te]) * true_offset) > 0 > np.sum((m_bad - X[te]) * true_offset)
    f_good = good.predict_force(X[te], V[te], A[te])[0]
    f_bad = bad.predict_force(X[te], V[te], A[te])[0]
    assert np.max(np.abs(smse(U[te], f_good) - smse(-U[te], f_bad))) < 0.05


def test_batch_fit_equals_online_updates(episode):
    _t, X, V, A, U, _xd = episode
    sl = slice(0, 1500, 7)
    batch = IntentionEstimator().fit(X[sl], V[sl], A[sl], U[sl])
    online = IntentionEstimator()
    for x, v, a, u in zip(X[sl], V[sl], A[sl], U[sl], strict=True):
        online.update(x, v, a, u)
    q = slice(0, 1500, 37)
    for f in ("predict_force", "predict_desired"):
        mb, vb = getattr(batch, f)(X[q], V[q])
        mo, vo = getattr(online, f)(X[q], V[q])
        np.testing.assert_allclose(mb, mo, rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(vb, vo, rtol=1e-6, atol=1e-12)
    assert batch.n_samples == online.n_samples == len(range(0, 1500, 7))


def test_exact_and_sparse_agree_in_distribution(episode):
    t, X, V, A, U, xd = episode
    tr, te = slice(0, len(t) // 3, 15), slice(len(t) // 3, None, 23)
    ex = IntentionEstimator(sparse=False, **_truth_priors()).fit(X[tr], V[tr], A[tr], U[tr])
    sp = IntentionEstimator(**_truth_priors()).fit(X[tr], V[tr], A[tr], U[tr])
    r_ex, c_ex, m_ex = _xd_scores(ex, X[te], V[te], xd[te])
    _r_sp, _, m_sp = _xd_scores(sp, X[te], V[te], xd[te])
    assert r_ex < 0.5 and c_ex > 0.8
    assert np.sqrt(np.mean((m_ex - m_sp) ** 2)) < 0.5 * np.sqrt(np.mean((X[te] - xd[te]) ** 2))


def test_time_parametrised_model_transfers_to_other_robot_damping():
    """θ = t with a constant prior learns x_d(t); the naive GP learns a state→force map."""
    t, X, V, A, U, _ = simulate(robot_damping=6.0, periods=2.0)
    t4, X4, V4, A4, U4, _ = simulate(robot_damping=4.0, periods=2.0, seed=1)
    tr, te = slice(0, len(t), 10), slice(0, len(t4), 7)
    imp = IntentionEstimator(theta="time", sparse=False, **_truth_priors())
    imp.fit(X[tr], V[tr], A[tr], U[tr], t=t[tr])
    naive = IntentionEstimator(model="naive", sparse=False, naive_variance=0.5)
    naive.fit(X[tr], V[tr], A[tr], U[tr])
    s_imp = smse(U4[te], imp.predict_force(X4[te], V4[te], A4[te], t=t4[te])[0])
    s_naive = smse(U4[te], naive.predict_force(X4[te], V4[te])[0])
    assert np.all(s_imp < 0.6 * s_naive)


def test_naive_model_ignores_acceleration_and_has_no_intention(episode):
    _t, X, V, A, U, _ = episode
    sl = slice(0, 2000, 10)
    est = IntentionEstimator(model="naive").fit(X[sl], V[sl], A[sl], U[sl])
    m1, v1 = est.predict_force(X[sl], V[sl], A[sl])
    m2, v2 = est.predict_force(X[sl], V[sl], 100 * A[sl] + 3.0)
    np.testing.assert_array_equal(m1, m2)
    np.testing.assert_array_equal(v1, v2)
    assert not est.has_intention
    with pytest.raises(ValueError, match="naive"):
        est.predict_desired(X[sl], V[sl])


def test_non_finite_samples_are_skipped_and_counted(episode):
    _t, X, V, A, U, _ = episode
    est = IntentionEstimator()
    assert not est.valid
    assert est.update(X[0], V[0], A[0], U[0])
    assert not est.update(X[1], [np.nan, 0.0], A[1], U[1])
    assert not est.update(X[1], V[1], A[1], [np.inf, 0.0])
    assert est.n_samples == 1 and est.n_skipped == 2 and est.valid
    Xb = X[:50].copy()
    Xb[3] = np.nan
    est.fit(Xb, V[:50], A[:50], U[:50])
    assert est.n_skipped == 1 and est.n_samples == 49
    mean, _var = est.predict_desired(np.vstack([X[:2], [np.nan, 0.0]]), V[:3])
    assert np.all(np.isfinite(mean[:2])) and np.all(np.isnan(mean[2]))
    est.reset()
    assert est.n_samples == 0


def test_prior_before_data_and_degenerate_input_never_raise():
    est = IntentionEstimator()
    x = np.array([[0.01, -0.02]])
    mean, var = est.predict_desired(x, np.zeros((1, 2)))
    np.testing.assert_allclose(mean, x)  # equilibrium prior: x_d = x
    np.testing.assert_allclose(var, (0.8 / 300.0) ** 2)  # default (force_scale / mu_k)²
    for _ in range(300):  # the same sample over and over: ill-conditioned but must not raise
        est.update([0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [1.0, -1.0])
    mean, var = est.predict_force(np.zeros((1, 2)), np.zeros((1, 2)))
    assert np.all(np.isfinite(mean)) and np.all(var > 0)
    ex = IntentionEstimator(sparse=False)
    mean, var = ex.predict_force(np.zeros((1, 2)), np.zeros((1, 2)))
    assert np.all(np.isfinite(mean)) and np.all(var > 0)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"model": "svm"}, "model"),
        ({"theta": "phase"}, "theta"),
        ({"mu_k": -1.0}, "mu_k"),
        ({"mu_d": [1.0, 2.0, 3.0]}, "mu_d"),
        ({"noise_variance": 0.0}, "noise_variance"),
        ({"forgetting": 1.5}, "forgetting"),
        ({"threshold": -0.1}, "threshold"),
        ({"theta": "time"}, "sparse"),
        ({"xd_length_scale": (0.02,)}, "xd_length_scale"),
        ({"dim": 0}, "dim"),
        ({"n_restarts": -1}, "n_restarts"),
        ({"n_restarts": 1.5}, "n_restarts"),
        ({"n_restarts": True}, "n_restarts"),
    ],
)
def test_invalid_configuration_names_the_parameter(kwargs, name):
    with pytest.raises(ValueError, match=name):
        IntentionEstimator(**kwargs)


@pytest.mark.parametrize("max_points", [1, 2, 5])
def test_exact_window_keeps_the_most_recent_max_points_samples(episode, max_points):
    _t, X, V, A, U, _ = episode
    est = IntentionEstimator(sparse=False, max_points=max_points)
    n = 8
    for i in range(n):
        assert est.update(X[i], V[i], A[i], U[i])
    assert est.n_samples == n
    assert est._set.Z.shape == (max_points, 4) and est._set.U.shape == (max_points, 2)
    np.testing.assert_array_equal(est._set.Z, np.hstack([X, V])[n - max_points : n])
    np.testing.assert_array_equal(est._set.U, U[n - max_points : n])
    batch = IntentionEstimator(sparse=False, max_points=max_points).fit(X[:n], V[:n], A[:n], U[:n])
    np.testing.assert_array_equal(batch._set.Z, est._set.Z)  # online window == batch window
    mean, _ = est.predict_force(X[:3], V[:3])
    np.testing.assert_allclose(mean, batch.predict_force(X[:3], V[:3])[0], rtol=1e-12)


def test_failed_hyperparameter_fit_is_counted(episode, monkeypatch):
    import impenv.estimators.gp.stream as module

    t, X, V, A, U, _ = episode
    sl = slice(0, len(t) // 3, 40)
    est = IntentionEstimator(n_restarts=0, optimize_points=60)
    assert est.n_fit_failed == 0
    before = est.parameters()

    def broken(*args, **kwargs):
        raise np.linalg.LinAlgError("not positive definite")

    monkeypatch.setattr(module, "fit_impedance_hyperparameters", broken)
    est.fit(X[sl], V[sl], A[sl], U[sl], optimize=True)
    assert est.n_fit_failed == 2  # both axes failed and kept their hyperparameters
    for a, b in zip(est.parameters(), before, strict=True):
        assert (a.mu_m, a.mu_d, a.mu_k, a.length_scale) == (b.mu_m, b.mu_d, b.mu_k, b.length_scale)
    assert est.n_samples == len(X[sl])  # the data is still absorbed
    est.reset()
    assert est.n_fit_failed == 0
    monkeypatch.undo()
    est.fit(X[sl], V[sl], A[sl], U[sl], optimize=True)
    assert est.n_fit_failed == 0


def test_per_axis_priors_build_separate_models_and_learning_runs(episode):
    t, X, V, A, U, xd = episode
    est = IntentionEstimator(mu_k=[100.0, 200.0])
    assert len(est._set.groups) == 2
    shared = IntentionEstimator()
    assert len(shared._set.groups) == 1
    sl = slice(0, len(t) // 3, 20)
    learned = IntentionEstimator(mu_m=2.0, mu_d=20.0, mu_k=250.0, n_restarts=0, optimize_points=150)
    learned.fit(X[sl], V[sl], A[sl], U[sl], optimize=True)
    p = learned.parameters()
    assert len(p) == 2 and all(np.isfinite(q.mu_k) and q.mu_k > 0 for q in p)
    assert any(q.mu_k != 250.0 for q in p)  # something was learned
    ratio, _, _ = _xd_scores(learned, X[sl], V[sl], xd[sl])
    assert np.isfinite(ratio)


# --------------------------------------------------------------------- coupled (matrix) priors
COUPLED = {
    "m": np.array([[2.0, -0.3], [-0.3, 1.2]]),
    "k": np.array([[120.0, -55.0], [-55.0, 150.0]]),
}
COUPLED["d"] = COUPLED["k"] / 12.0  # D ∝ K, as for the two-link arm's muscles


def simulate_coupled(periods=3.0, noise=0.05, seed=1, dt=1e-3):
    """As ``simulate`` with a coupled Cartesian impedance: u = M ë + D ė + K e (2 × 2 matrices)."""
    return simulate_human(
        COUPLED["m"], COUPLED["d"], COUPLED["k"], periods=periods, noise=noise, seed=seed, dt=dt
    )


def test_principal_axes_diagonalise_the_stiffness_prior():
    R = principal_axes(COUPLED["k"])
    np.testing.assert_allclose(R @ R.T, np.eye(2), atol=1e-12)
    inner = R @ COUPLED["k"] @ R.T
    np.testing.assert_allclose(inner, np.diag(np.diag(inner)), atol=1e-9)
    np.testing.assert_allclose(np.sort(np.diag(inner)), np.linalg.eigvalsh(COUPLED["k"]))
    assert np.array_equal(principal_axes(np.diag([120.0, 150.0])), np.eye(2))
    est = IntentionEstimator(mu_k=COUPLED["k"], mu_d=COUPLED["d"], mu_m=COUPLED["m"])
    assert est.rotated
    np.testing.assert_allclose(est.mu_k, np.diag(inner))
    np.testing.assert_allclose(est.mu_d, np.diag(inner) / 12.0)


def test_coupled_prior_equals_a_diagonal_model_in_rotated_coordinates():
    _, X, V, A, U, _ = simulate_coupled(periods=1.0)
    sl = slice(0, None, 10)
    kw = {"mu_k": COUPLED["k"], "mu_d": COUPLED["d"], "mu_m": COUPLED["m"]}
    coupled = IntentionEstimator(**kw).fit(X[sl], V[sl], A[sl], U[sl])
    R = coupled.rotation
    # independent construction: a diagonal estimator on data rotated by hand
    diag = IntentionEstimator(mu_k=coupled.mu_k, mu_d=coupled.mu_d, mu_m=coupled.mu_m)
    assert not diag.rotated
    diag.fit(X[sl] @ R.T, V[sl] @ R.T, A[sl] @ R.T, U[sl] @ R.T)
    S = slice(5, None, 37)
    m_c, v_c = coupled.predict_desired(X[S], V[S])
    m_d, v_d = diag.predict_desired(X[S] @ R.T, V[S] @ R.T)
    np.testing.assert_allclose(m_c, m_d @ R, atol=1e-12)
    np.testing.assert_allclose(v_c, v_d @ R**2, rtol=1e-9)
    f_c, fv_c = coupled.predict_force(X[S], V[S], A[S])
    f_d, fv_d = diag.predict_force(X[S] @ R.T, V[S] @ R.T, A[S] @ R.T)
    np.testing.assert_allclose(f_c, f_d @ R, atol=1e-10)
    np.testing.assert_allclose(fv_c, fv_d @ R**2, rtol=1e-9)
    # the per-sample paths agree with the batch ones
    one = IntentionEstimator(**kw)
    for k in range(0, 600, 10):
        one.update(X[k], V[k], A[k], U[k])
    batch = IntentionEstimator(**kw).fit(X[0:600:10], V[0:600:10], A[0:600:10], U[0:600:10])
    m1, v1 = one.predict_desired(X[300], V[300])
    mb, vb = batch.predict_desired(X[300:301], V[300:301])
    np.testing.assert_allclose(m1, mb, atol=1e-12)
    np.testing.assert_allclose(v1, vb, rtol=1e-9)


def test_coupled_prior_recovers_intention_where_the_diagonal_model_cannot():
    t, X, V, A, U, xd = simulate_coupled()
    idx = np.arange(0, t.size, 10)
    first, later = idx[idx < t.size // 3], idx[idx >= t.size // 3]
    scores = {}
    for name, kw in {
        "coupled": {"mu_k": COUPLED["k"], "mu_d": COUPLED["d"], "mu_m": COUPLED["m"]},
        "diagonal": {
            "mu_k": np.diag(COUPLED["k"]),
            "mu_d": np.diag(COUPLED["d"]),
            "mu_m": np.diag(COUPLED["m"]),
        },
    }.items():
        est = IntentionEstimator(**kw).fit(X[first], V[first], A[first], U[first])
        scores[name] = _xd_scores(est, X[later], V[later], xd[later])[:2]
    assert scores["coupled"][0] < 0.3 and scores["coupled"][1] >= 0.8  # measured 0.17, 1.0
    assert scores["diagonal"][0] > 2 * scores["coupled"][0]  # 0.46: the mismatch is what costs


def test_non_symmetric_matrix_prior_is_rejected():
    with pytest.raises(ValueError, match="mu_k"):
        IntentionEstimator(mu_k=[[100.0, 10.0], [0.0, 100.0]])
    with pytest.raises(ValueError, match="mu_d"):
        IntentionEstimator(mu_d=np.ones((3, 3)))
