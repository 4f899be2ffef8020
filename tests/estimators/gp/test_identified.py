"""Intention under excitation: the response split, identified impedance, calibrated x_d bands."""

from __future__ import annotations

import numpy as np
import pytest
from simulated_human import multisine, simulate_human

from impenv.estimators.gp import ImpedanceModel, IntentionEstimator
from impenv.estimators.gp.excited import (
    ExcitationSplit,
    MassTermObserver,
    scale_mixture_variance,
)
from impenv.estimators.gp.inputs import GPInputs, theta_path
from impenv.estimators.gp.kernels import SquaredExponential

HUMAN = {"m": np.array([1.5, 1.5]), "d": np.array([10.0, 12.0]), "k": np.array([120.0, 150.0])}
TRUTH = {"mu_m": HUMAN["m"], "mu_d": HUMAN["d"], "mu_k": HUMAN["k"]}
PERIODS = 6
N = int(PERIODS * 2 * np.pi / 2.618 / 1e-3)


def episode(excited: bool):
    e = multisine(N, rms=1.0, seed=3) if excited else np.zeros((N, 2))
    t, X, V, A, U, xd = simulate_human(
        HUMAN["m"], HUMAN["d"], HUMAN["k"], periods=PERIODS, excitation=e, motor_noise=0.1, seed=2
    )
    return t, X, V, A, U, xd, e


@pytest.fixture(scope="module")
def excited():
    return episode(True)


def score(est, data, stream: bool):
    """x̂_d RMSE / trivial and 2σ coverage after the first third, estimates every 10 ms."""
    _t, X, V, A, U, xd, E = data
    ks, ms, vs = [], [], []
    for s in range(0, N - 10, 10):
        sl, k = slice(s, s + 10), s + 9
        if stream:  # every sample through the split (and identifier); GP every gp_every
            est.update_batch(X[sl], V[sl], A[sl], U[sl], excitation=E[sl])
            x, v, _, _ = est.last_state
        else:  # the plain model, as the wrapper feeds it (every 10th sample)
            est.update(X[k], V[k], A[k], U[k])
            x, v = X[k], V[k]
        m, var = est.predict_desired(x, v)
        ks.append(k), ms.append(m[0]), vs.append(var[0])
    k, m, var = np.array(ks), np.array(ms), np.array(vs)
    late = k > N // 3
    err = m[late] - xd[k[late]]
    trivial = X[k[late]] - xd[k[late]]
    ratio = np.sqrt(np.mean(err**2) / np.mean(trivial**2))
    return ratio, np.mean(np.abs(err) <= 2 * np.sqrt(var[late]))


def test_split_keeps_the_intention_under_excitation_where_the_plain_model_fails(excited):
    plain = score(IntentionEstimator(**TRUTH), excited, stream=False)
    split = score(IntentionEstimator(split_excitation=True, gp_every=10, **TRUTH), excited, True)
    assert split[0] < 0.25 and 0.85 <= split[1]  # measured 0.18, 0.998
    assert split[0] < 0.6 * plain[0]  # the shake enters θ̇ and the force: 0.34 without split


def test_identified_impedance_gives_an_accurate_and_covered_intention(excited):
    est = IntentionEstimator(impedance="identify", gp_every=10)  # prior 3 / 15 / 300: far off
    ratio, cover = score(est, excited, stream=True)
    h = est.impedance_estimate
    assert h.valid and est.n_rebuilds >= 1
    K = est.impedance_matrices[2]
    assert np.linalg.norm(K - np.diag(HUMAN["k"])) / np.linalg.norm(np.diag(HUMAN["k"])) < 0.15
    assert ratio < 0.35 and 0.85 <= cover  # measured 0.26, 0.997


def test_without_excitation_identification_stays_invalid_and_bands_stay_honest():
    data = episode(False)
    est = IntentionEstimator(impedance="identify", gp_every=10)
    _ratio, cover = score(est, data, stream=True)
    assert not est.impedance_estimate.valid
    np.testing.assert_allclose(est.impedance_matrices[2], 300.0 * np.eye(2))  # its prior
    assert np.all(est.impedance_rel_var >= 0.5)  # the identifier's vague prior
    assert cover >= 0.85  # wide bands around a wrong-scale estimate (measured 0.97)


@pytest.mark.parametrize("rel_std", [0.0, 0.3])
def test_scale_mixture_is_calibrated_on_data_drawn_from_the_model(rel_std):
    """Draw the impedance scale c (compliance log-normal, mean 1), then (u, x_d) jointly from the
    impedance model with impedance c·μ; estimate with μ and ``impedance_rel_std``: the 2σ
    coverage of x_d is nominal. Without the mixture (rel_std 0 on scale-uncertain data) it is
    not: the naive model falls into overconfidence."""
    rng = np.random.default_rng(11)
    s_true = 0.3
    mu = {"mu_m": 1.0, "mu_d": 10.0, "mu_k": 200.0}
    hits = []
    for _ in range(40):
        c = 1.0 / np.exp(rng.normal(-0.5 * s_true**2, s_true))
        n, m = 30, 8
        x = np.column_stack([np.linspace(-0.04, 0.04, n + m), np.zeros(n + m)])
        x = x[rng.permutation(n + m)]
        v = rng.uniform(-0.1, 0.1, (n + m, 2))
        a = rng.uniform(-0.5, 0.5, (n + m, 2))
        model = ImpedanceModel(
            theta="position",
            axis=0,
            mu_m=c * mu["mu_m"],
            mu_d=c * mu["mu_d"],
            mu_k=c * mu["mu_k"],
            k_xd=SquaredExponential((0.8 / (c * mu["mu_k"])) ** 2, [0.02, 0.02]),
            noise_variance=1e-2,
        )
        A = GPInputs(x, v, a)
        P = theta_path(A, "position")
        kxx = model.k_xd.time_derivatives(P, P, [(0, 0)])[(0, 0)]
        Kuu = model.cov(A.subset(slice(0, n)), noise=True)
        Cux = model.cross_xd(A.subset(slice(0, n)), A)
        joint = np.block([[Kuu, Cux], [Cux.T, kxx]]) + 1e-14 * np.eye(n + n + m)
        z = np.linalg.cholesky(joint) @ rng.standard_normal(2 * n + m)
        u0, xd_dev = z[:n], z[n + n :]
        est = IntentionEstimator(
            theta="position", sparse=False, impedance_rel_std=rel_std, noise_variance=1e-2, **mu
        )
        u = np.column_stack([u0, np.zeros(n)])
        est.fit(x[:n], v[:n], a[:n], u)
        mean, var = est.predict_desired(x[n:], v[n:])
        err = mean[:, 0] - (x[n:, 0] + xd_dev)
        hits.append(np.abs(err) <= 2 * np.sqrt(var[:, 0]))
    cover = np.mean(hits)
    if rel_std > 0:
        assert 0.9 <= cover <= 0.99
    else:
        assert cover < 0.85


def test_scale_mixture_variance_formula():
    var, dev, s2 = np.array([1e-6]), np.array([2e-3]), np.array([0.04])
    cs = np.exp(np.random.default_rng(0).normal(-0.02, 0.2, 400_000))  # compliance scale
    mc = np.mean(cs**2 * (var + dev**2)) - np.mean(cs * dev) ** 2  # mixture variance
    np.testing.assert_allclose(scale_mixture_variance(var, dev, s2), mc, rtol=5e-3)
    np.testing.assert_array_equal(scale_mixture_variance(var, dev, np.zeros(1)), var)


def test_excitation_split_is_the_closed_loop_steady_state_response():
    """A sinusoidal excitation through (M_r + M) ẍ + (D_r + D) ẋ + K x = e: amplitude and phase
    of x_f match the transfer function (independent closed form)."""
    dt, f = 1e-3, 5.0
    sp = ExcitationSplit(1, dt, np.array([2.0]), np.array([6.0]))
    sp.set_impedance(np.array([[1.5]]), np.array([[10.0]]), np.array([[150.0]]))
    t = np.arange(0, 6.0, dt)
    out = sp.run(np.sin(2 * np.pi * f * t)[:, None])
    w = 2 * np.pi * f
    G = 1.0 / (-(3.5) * w**2 + 16.0j * w + 150.0)
    ref = np.imag(G * np.exp(1j * w * t))
    late = t > 3.0  # transient decayed
    np.testing.assert_allclose(out[late, 0, 0], ref[late], atol=0.02 * abs(G))
    np.testing.assert_allclose(
        out[late, 1, 0], np.gradient(out[:, 0, 0], dt)[late], atol=0.05 * w * abs(G)
    )


def test_split_without_excitation_is_the_plain_model(excited):
    _t, X, V, A, U, _xd, _e = excited
    sl = slice(0, 3000)
    a = IntentionEstimator(split_excitation=True, gp_every=10, mass_observer=False, **TRUTH)
    a.update_batch(X[sl], V[sl], A[sl], U[sl])  # excitation None: x_f = 0
    b = IntentionEstimator(**TRUTH)
    for k in range(0, 3000, 10):
        b.update(X[k], V[k], A[k], U[k])
    for est in (a, b):
        assert est.n_samples == (3000 if est is a else 300)
    np.testing.assert_allclose(
        a.predict_desired(X[2990], V[2990])[0], b.predict_desired(X[2990], V[2990])[0], atol=1e-12
    )


def test_update_batch_equals_per_sample_updates_with_identification(excited):
    _t, X, V, A, U, _xd, E = excited
    sl = slice(0, 2500)
    batch = IntentionEstimator(impedance="identify", gp_every=10)
    batch.update_batch(X[sl], V[sl], A[sl], U[sl], excitation=E[sl])
    one = IntentionEstimator(impedance="identify", gp_every=10)
    for k in range(2500):
        one.update(X[k], V[k], A[k], U[k], excitation=E[k])
    assert batch.n_samples == one.n_samples == 2500
    xs, vs, _, _ = one.last_state
    np.testing.assert_allclose(batch.last_state[0], xs, atol=1e-12)
    np.testing.assert_allclose(
        batch.predict_desired(xs, vs)[0], one.predict_desired(xs, vs)[0], atol=1e-9
    )


def test_fit_with_optimize_is_for_given_impedance_only(excited):
    _t, X, V, A, U, _xd, E = excited
    est = IntentionEstimator(impedance="identify")
    with pytest.raises(ValueError, match="identif"):
        est.fit(X[:100], V[:100], A[:100], U[:100], optimize=True, excitation=E[:100])
    est.fit(X[:5000], V[:5000], A[:5000], U[:5000], excitation=E[:5000])
    assert est.n_samples == 5000


def _until_first_rebuild(est, data):
    """Feed ``data`` in 500-sample batches (the identifier is read every 500 samples) until
    the first rebuild; returns the samples fed."""
    _t, X, V, A, U, _xd, E = data
    n = 0
    while est.n_rebuilds == 0 and n < N:
        sl = slice(n, n + 500)
        est.update_batch(X[sl], V[sl], A[sl], U[sl], excitation=E[sl])
        n += 500
    assert est.n_rebuilds == 1
    return n


def test_rebuild_resplits_the_kept_rows_with_the_new_impedance(excited, monkeypatch):
    """After the rebuild the model equals one given the new matrices from the start and fed
    the same stream: the kept rows' slow states come from a split with the new impedance.
    Keeping the slow states of the prior's split (the naive refill) leaves the excitation
    response of the wrong impedance in θ and in the force."""
    _t, X, V, A, U, _xd, E = excited
    est = IntentionEstimator(impedance="identify", gp_every=10)
    n = _until_first_rebuild(est, excited)
    M, D, K = est.impedance_matrices
    ref = IntentionEstimator(split_excitation=True, gp_every=10, mu_m=M, mu_d=D, mu_k=K)
    ref.update_batch(X[:n], V[:n], A[:n], U[:n], excitation=E[:n])
    monkeypatch.setattr(IntentionEstimator, "_resplit", lambda self: None)
    naive = IntentionEstimator(impedance="identify", gp_every=10)
    assert _until_first_rebuild(naive, excited) == n
    # queries: slow states along the stream
    x, v = X[: n : n // 20], V[: n : n // 20]
    want = ref.predict_desired(x, v)[0]
    got = est.predict_desired(x, v)[0]
    off = naive.predict_desired(x, v)[0]
    scale = np.sqrt(np.mean((want - x) ** 2))
    assert np.max(np.abs(got - want)) < 1e-6 * scale
    assert np.max(np.abs(off - want)) > 0.05 * scale
    np.testing.assert_allclose(est.last_state[0], ref.last_state[0], rtol=0, atol=1e-12)


def test_mass_term_observer_recovers_the_massless_force_of_a_known_deviation():
    """Coupled hand, a known smooth deviation e(t) near the hand's resonance: from u = M ë +
    D ė + K e (closed form) the observer returns D ė + K e (the transient from rest decayed)."""
    M = np.array([[1.5, 0.2], [0.2, 1.2]])
    D = np.array([[10.0, -2.0], [-2.0, 13.0]])
    K = np.array([[125.0, -40.0], [-40.0, 160.0]])
    h = 0.01
    t = np.arange(0.0, 8.0, h)
    w = 2 * np.pi * np.array([[0.4, 1.3], [1.6, 0.9]])  # rad/s, two lines per axis
    amp = np.array([[4e-3, 2e-3], [3e-3, 2.5e-3]])
    ph = np.array([[0.3, 1.1], [2.0, 0.5]])
    arg = w[None] * t[:, None, None] + ph[None]
    e = (amp * np.sin(arg)).sum(-1)
    ed = (amp * w * np.cos(arg)).sum(-1)
    edd = -(amp * w**2 * np.sin(arg)).sum(-1)
    u = edd @ M.T + ed @ D.T + e @ K.T
    obs = MassTermObserver(2)
    obs.set_impedance(M, D, K, h)
    half = len(t) // 2
    out = np.vstack([obs.run(u[:half]), obs.run(u[half:])])  # state carried across calls
    want = ed @ D.T + e @ K.T
    late = t > 4.0
    err = np.abs(out[late] - want[late]).max()
    assert err < 0.02 * np.abs(want[late]).max()
    assert np.abs(u[late] - want[late]).max() > 0.3 * np.abs(want[late]).max()  # M ë matters
    obs.reset()
    const = obs.run(np.tile([0.5, -0.3], (2000, 1)))
    np.testing.assert_allclose(const[-1], [0.5, -0.3], atol=1e-6)  # G(0) = I


def test_mass_observer_removes_the_mass_term_the_state_model_drops(excited):
    """The state-θ model zeroes ẍ and the jerk in θ̇, θ̈, so M ë near the hand's resonance is
    taken for deviation; with the mass term taken out of the force the x_d error halves."""
    kw = {"split_excitation": True, "gp_every": 10, **TRUTH}
    plain = score(IntentionEstimator(mass_observer=False, **kw), excited, stream=True)
    observed = IntentionEstimator(**kw)
    assert observed.mass_observer and np.all(observed.mu_m == 0.0)
    np.testing.assert_allclose(np.diag(observed.impedance_matrices[0]), HUMAN["m"])
    ratio, cover = score(observed, excited, stream=True)
    assert ratio < 0.7 * plain[0]  # measured 0.10 vs 0.20
    assert cover >= 0.85
    with pytest.raises(ValueError, match="mass_observer needs split_excitation"):
        IntentionEstimator(mass_observer=True)
    with pytest.raises(ValueError, match="mass_observer=False"):
        IntentionEstimator(**kw).fit(*excited[1:5], optimize=True)
