"""Local sparse online GP against an exact GP written here (independent of the package kernels)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from impenv.estimators._linalg import jittered_inverse
from impenv.estimators.gp.sparse import LocalSparseGP, make_local_grid


class LatentSE:
    """Test model: x_d(z) ~ GP(z[:, 0], s2 SE(ell)), u = c (x_d − z[:, 0]) + mean offset ``m0``.

    A one-term "impedance" (pure stiffness ``c``) whose joint prior of u and x_d is exact, so the
    exact posterior of x_d is closed form.
    """

    def __init__(self, ell, s2=1.0, c=2.0, m0=0.0):
        self.ell = np.asarray(ell, dtype=float)
        self.s2, self.c, self.m0 = s2, c, m0

    def k(self, A, B):
        d = (A[:, None, :] - B[None, :, :]) / self.ell
        return self.s2 * np.exp(-0.5 * np.sum(d * d, axis=-1))

    def cov(self, A, B):
        return self.c**2 * self.k(A, B)

    def diag(self, A):
        return np.full(A.shape[0], self.c**2 * self.s2)

    def mean(self, A):
        return np.full(A.shape[0], self.m0)

    def cross_xd(self, A, star):
        return self.c * self.k(A, star)

    def prior_var_xd(self, star):
        return np.full(star.shape[0], self.s2)

    def prior_mean_xd(self, star):
        return star[:, 0].copy()

    def row_evaluator(self):
        return None


def exact(model, X, y, Xs, noise):
    K = model.cov(X, X) + noise * np.eye(len(X))
    Ki = np.linalg.inv(K)
    r = y - model.mean(X)
    ks = model.cov(Xs, X)
    mean = model.mean(Xs) + ks @ Ki @ r
    var = model.diag(Xs) - np.einsum("ij,jk,ik->i", ks, Ki, ks)
    c = model.cross_xd(X, Xs).T
    xm = model.prior_mean_xd(Xs) + c @ Ki @ r
    xv = model.prior_var_xd(Xs) - np.einsum("ij,jk,ik->i", c, Ki, c)
    return mean, var, xm, xv


def ident(z):
    return z


def one_model(model, U, noise, **kw):
    return LocalSparseGP(
        [model], np.zeros((1, 2)), U[None], noise, to_inputs=ident, threshold=0.0, **kw
    )


@pytest.fixture
def data():
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, size=(30, 2))
    y = np.sin(3 * X[:, 0]) + 0.5 * X[:, 1] + 0.05 * rng.standard_normal(30)
    Xs = rng.uniform(-1.2, 1.2, size=(17, 2))
    return X, y, Xs


def test_inducing_at_training_inputs_equals_exact_gp(data):
    X, y, Xs = data
    model = LatentSE(ell=[0.4, 0.6], m0=0.3)
    gp = one_model(model, X, noise=0.01)
    for xi, yi in zip(X, y, strict=True):
        gp.update(xi, [yi])
    m, v, xm, xv = exact(model, X, y, Xs, 0.01)
    pm, pv = gp.predict(Xs)
    np.testing.assert_allclose(pm[:, 0], m, atol=1e-6)
    np.testing.assert_allclose(pv[:, 0], v, atol=1e-6)
    dm, dv = gp.predict_desired(Xs)
    np.testing.assert_allclose(dm[:, 0], xm, atol=1e-6)
    np.testing.assert_allclose(dv[:, 0], xv, atol=1e-6)


def test_online_equals_batch_and_closed_form_fitc(data):
    X, y, _Xs = data
    model = LatentSE(ell=[0.5, 0.5])
    U = make_local_grid((1, 1), ((-1, 1), (-1, 1)), (4, 4), ()).inducing[0]
    online = one_model(model, U, noise=0.02)
    for xi, yi in zip(X, y, strict=True):
        online.update(xi, [yi])
    batch = one_model(model, U, noise=0.02)
    batch.update_batch(X, y[:, None], chunk=7)
    np.testing.assert_allclose(online.a, batch.a, atol=1e-8)
    np.testing.assert_allclose(online.sigma, batch.sigma, atol=1e-8)
    # closed-form posterior of f_U under the FITC likelihood
    Kuu = model.cov(U, U)
    Q = np.linalg.inv(Kuu)
    Phi = model.cov(X, U) @ Q
    lam = 0.02 + model.diag(X) - np.einsum("ij,ij->i", model.cov(X, U), Phi)
    S = np.linalg.inv(Q + Phi.T @ (Phi / lam[:, None]))
    a = S @ Phi.T @ (y / lam)
    np.testing.assert_allclose(online.a[0, :, 0], a, atol=1e-6)
    np.testing.assert_allclose(online.sigma[0], S, atol=1e-6)


def test_sparse_approximates_exact_gp_with_dense_inducing(data):
    X, y, Xs = data
    model = LatentSE(ell=[0.5, 0.5])
    U = make_local_grid((1, 1), ((-1.3, 1.3), (-1.3, 1.3)), (9, 9), ()).inducing[0]
    gp = one_model(model, U, noise=0.01)
    gp.update_batch(X, y[:, None])
    m, v, _, _ = exact(model, X, y, Xs, 0.01)
    pm, pv = gp.predict(Xs)
    assert np.max(np.abs(pm[:, 0] - m)) < 0.02
    assert np.max(np.abs(pv[:, 0] - v)) < 0.02


def test_forgetting_returns_towards_prior(data):
    X, y, _ = data
    model = LatentSE(ell=[0.5, 0.5])
    gp = one_model(model, X[:10], noise=0.01, forgetting=0.5)
    gp.update(X[0], [y[0]])
    far = np.array([5.0, 5.0])
    for _ in range(40):  # uninformative far-away samples: only the forgetting acts
        gp.update(far, [0.0])
    np.testing.assert_allclose(gp.sigma[0], gp._kuu[0], atol=1e-6)
    assert np.max(np.abs(gp.a)) < 1e-5


def test_grid_layout():
    g = make_local_grid()
    assert g.centres.shape == (25, 2) and g.inducing.shape == (25, 81, 4)
    np.testing.assert_allclose(g.centres.min(0), [-0.12, -0.12])
    np.testing.assert_allclose(g.spacing, [0.06, 0.06])
    # union of inducing positions: a uniform 15 x 15 grid of spacing 0.02 m
    xs = np.unique(np.round(g.inducing[:, :, 0], 12))
    np.testing.assert_allclose(np.diff(xs), 0.02, atol=1e-12)
    assert xs.size == 15
    np.testing.assert_allclose(np.unique(g.inducing[:, :, 2]), [-0.12, 0.0, 0.12])


def test_local_models_weighting_and_locality():
    g = make_local_grid()
    model = LatentSE(ell=[0.03, 0.03, 0.3, 0.3], s2=1e-4, c=300.0)
    gp = LocalSparseGP(
        [model, model], g.centres, g.inducing, 1e-2, to_inputs=ident, weight_lengthscale=0.03
    )
    z = np.array([[0.0, 0.0, 0.0, 0.0], [0.03, 0.03, 0.0, 0.0]])
    w = gp.weights(z)
    assert np.count_nonzero(w[0]) == 1 and np.count_nonzero(w[1]) == 4
    gp.update(z[0], [1.0, -1.0])
    assert gp.n_updates.sum() == 1
    far = np.array([[0.12, 0.12, 0.0, 0.0]])
    pm, pv = gp.predict(far)
    np.testing.assert_allclose(pm, 0.0, atol=1e-12)  # untouched model: prior
    np.testing.assert_allclose(pv, model.diag(far)[0])
    pm, _ = gp.predict(z[:1])
    assert pm[0, 0] > 0.5 and pm[0, 1] < -0.5  # outputs share Σ but not the mean


def test_ill_conditioned_kuu_does_not_raise():
    K = np.ones((5, 5))
    Q = jittered_inverse(K)
    assert np.all(np.isfinite(Q))
    model = LatentSE(ell=[1e3, 1e3])
    U = np.zeros((9, 2))
    gp = one_model(model, U, noise=1e-2)
    gp.update(np.zeros(2), [1.0])
    pm, pv = gp.predict(np.zeros((1, 2)))
    assert np.all(np.isfinite(pm)) and np.all(pv > 0)


def test_update_is_fast():
    g = make_local_grid()
    model = LatentSE(ell=[0.03, 0.03, 0.3, 0.3], s2=1e-4, c=300.0)
    gp = LocalSparseGP([model, model], g.centres, g.inducing, 1e-2, to_inputs=ident)
    rng = np.random.default_rng(1)
    Z = np.column_stack([rng.uniform(-0.1, 0.1, (300, 2)), rng.uniform(-0.1, 0.1, (300, 2))])
    t0 = time.perf_counter()
    for z in Z:
        gp.update(z, [0.1, 0.2])
    per = (time.perf_counter() - t0) / len(Z)
    assert per < 1e-3  # generous bound for a loaded CI machine; the benchmark reports the figure


# ---------------------------------------------------------------- with the package's models
from impenv.estimators.gp.impedance import ImpedanceModel  # noqa: E402
from impenv.estimators.gp.inputs import GPInputs  # noqa: E402
from impenv.estimators.gp.kernels import SquaredExponential  # noqa: E402
from impenv.estimators.gp.regression import ExactGP  # noqa: E402


def state_inputs(z):
    return GPInputs(z[:, :2], z[:, 2:4])


def random_states(rng, n):
    return np.column_stack([rng.uniform(-0.05, 0.05, (n, 2)), rng.uniform(-0.12, 0.12, (n, 2))])


@pytest.mark.parametrize("mu_m", [0.0, 3.0])
@pytest.mark.parametrize("k_hat", [None, SquaredExponential(0.3, [0.02, 0.03, 0.1, 0.2])])
def test_fast_rows_match_impedance_model(mu_m, k_hat):
    model = ImpedanceModel(
        theta="state", zero_higher=True, mu_m=mu_m, mu_d=12.0, mu_k=250.0, k_hat=k_hat
    )
    fast = model.row_evaluator()
    assert fast is not None
    rng = np.random.default_rng(3)
    U, z = random_states(rng, 40), random_states(rng, 1)
    k, kzz, c = fast.rows(U, z[0])
    A, S = state_inputs(U), state_inputs(z)
    np.testing.assert_allclose(k, model.cov(A, S)[:, 0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(kzz, model.diag(S)[0], rtol=1e-9)
    np.testing.assert_allclose(c, model.cross_xd(A, S)[:, 0], rtol=1e-9, atol=1e-14)


def test_fast_rows_not_used_for_other_models():
    assert ImpedanceModel(theta="position").row_evaluator() is None
    assert ImpedanceModel(theta="state", zero_higher=False).row_evaluator() is None
    assert ImpedanceModel(theta="state", zero_higher=True, sigma_m2=0.1).row_evaluator() is None

    class OtherSE(SquaredExponential):  # a kernel change must leave the closed form
        pass

    other = ImpedanceModel(theta="state", zero_higher=True, k_xd=OtherSE(1e-4, [0.02] * 4))
    assert other.row_evaluator() is None


def _impedance_data(rng, n):
    """Forces of an impedance human on random states: u = k e + d ė with e = 5 mm sin(...)."""
    Z = random_states(rng, n)
    e = 0.005 * np.sin(40 * Z[:, :2])
    u = 300 * e + 15 * 0.005 * 40 * np.cos(40 * Z[:, :2]) * Z[:, 2:4]
    return Z, u + 0.05 * rng.standard_normal((n, 2))


@pytest.mark.parametrize("theta", ["state", "position"])
def test_sparse_impedance_at_training_inputs_equals_exact_gp(theta):
    rng = np.random.default_rng(4)
    Z, Y = _impedance_data(rng, 25)
    if theta == "position":  # the mass term needs ẍ: give the inputs an acceleration column
        Z = np.column_stack([Z, rng.uniform(-1, 1, (25, 2))])
    models = [
        ImpedanceModel(theta=theta, zero_higher=True, axis=i, noise_variance=0.01) for i in range(2)
    ]
    gp = LocalSparseGP(models, np.zeros((1, 2)), Z[None], threshold=0.0)
    assert (gp._fast is not None) == (theta == "state")
    for z, y in zip(Z, Y, strict=True):
        gp.update(z, y)
    Zs = Z[:7] + 0.003
    to_in = gp.to_inputs
    pm, pv = gp.predict(Zs)
    dm, dv = gp.predict_desired(Zs)
    d1m, d1v = gp.predict_desired(Zs[:1])  # single-row fast path
    for i, model in enumerate(models):
        ex = ExactGP(model).fit(to_in(Z), Y[:, i])
        m, s = ex.predict(to_in(Zs), return_std=True)
        np.testing.assert_allclose(pm[:, i], m, rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(pv[:, i], s**2, rtol=1e-5, atol=1e-9)
        xm, xs = ex.predict_desired(to_in(Zs))
        np.testing.assert_allclose(dm[:, i], xm, rtol=1e-7, atol=1e-10)
        np.testing.assert_allclose(dv[:, i], xs**2, rtol=1e-5, atol=1e-12)
        np.testing.assert_allclose(d1m[0, i], xm[0], rtol=1e-7, atol=1e-10)
        np.testing.assert_allclose(d1v[0, i], xs[0] ** 2, rtol=1e-5, atol=1e-12)


def test_cached_cross_rows_give_same_prediction():
    rng = np.random.default_rng(5)
    g = make_local_grid()
    models = [ImpedanceModel(theta="state", zero_higher=True, axis=i) for i in range(2)]
    gp = LocalSparseGP(models, g.centres, g.inducing)
    Z, Y = _impedance_data(rng, 50)
    for z, y in zip(Z, Y, strict=True):
        gp.update(z, y)
    cached = gp.predict_desired(Z[-1:])
    gp._cache = None
    fresh = gp.predict_desired(Z[-1:])
    batch = gp.predict_desired(np.vstack([Z[-1:], Z[:1]]))
    np.testing.assert_allclose(cached[0], fresh[0], rtol=1e-12)
    np.testing.assert_allclose(batch[0][0], fresh[0][0], rtol=1e-9)
    np.testing.assert_allclose(batch[1][0], fresh[1][0], rtol=1e-9)


def test_sparse_xd_posterior_is_calibrated_on_prior_samples():
    """Draw (x_d, u) jointly from the prior; the sparse posterior z-scores of x_d are N(0, 1)."""
    rng = np.random.default_rng(7)
    model = LatentSE(ell=[0.4, 0.4], s2=1.0, c=3.0)
    X = rng.uniform(-1, 1, size=(40, 2))
    Xs = rng.uniform(-1, 1, size=(15, 2))
    U = make_local_grid((1, 1), ((-1.2, 1.2), (-1.2, 1.2)), (7, 7), ()).inducing[0]
    allx = np.vstack([X, Xs])
    Kg = model.k(allx, allx) + 1e-9 * np.eye(len(allx))
    Lg = np.linalg.cholesky(Kg)
    noise = 0.1
    z = []
    for _ in range(60):
        g = Lg @ rng.standard_normal(len(allx))  # e = x_d − x on all inputs
        y = model.c * g[:40] + np.sqrt(noise) * rng.standard_normal(40)
        xd_true = allx[40:, 0] + g[40:]
        gp = one_model(model, U, noise=noise)
        gp.update_batch(X, y[:, None])
        m, v = gp.predict_desired(Xs)
        z.append((m[:, 0] - xd_true) / np.sqrt(v[:, 0]))
    z = np.concatenate(z)
    assert abs(np.mean(z)) < 0.15
    assert 0.8 < np.mean(z**2) < 1.25
    assert 0.9 < np.mean(np.abs(z) < 2) < 0.99


# ------------------------------------------------ the strict per-sample path (fused fast update)
class _GenericRows(ImpedanceModel):
    """The same impedance model without its closed-form rows: the generic cov/cross_xd path."""

    def row_evaluator(self):
        return None


def _pair(forgetting=1.0):
    g = make_local_grid()
    kw = {"theta": "state", "zero_higher": True, "mu_m": 2.5, "mu_d": 14.0, "mu_k": 260.0}
    fast = LocalSparseGP([ImpedanceModel(axis=i, **kw) for i in range(2)], g.centres,
                         g.inducing, forgetting=forgetting)  # fmt: skip
    slow = LocalSparseGP([_GenericRows(axis=i, **kw) for i in range(2)], g.centres,
                         g.inducing, forgetting=forgetting)  # fmt: skip
    assert fast._fast is not None and slow._fast is None
    return fast, slow


@pytest.mark.parametrize("forgetting", [1.0, 0.999])
def test_fused_update_and_kept_posterior_equal_generic_path(forgetting):
    """Per-sample update + x_d at the update's input (fused [Q; C][k, c], in-place dger, the
    kept posterior) against the generic kernels and the plain KRLS-T recursion, over a stream
    that touches 1-4 local models per sample: rtol 1e-9 on α, C and the x_d posterior."""
    fast, slow = _pair(forgetting)
    fast.record_innovations = slow.record_innovations = True
    rng = np.random.default_rng(11)
    Z, Y = _impedance_data(rng, 150)
    Z[:, :2] = np.cumsum(rng.normal(0, 0.004, (150, 2)), axis=0)  # wander over the grid
    for z, y in zip(Z, Y, strict=True):
        fast.update(z, y)
        slow.update(z, y)
        mf, vf = fast.predict_desired(z[None])
        assert fast._cache is not None  # served from the update's kept posterior
        ms, vs = slow.predict_desired(z[None])
        np.testing.assert_allclose(mf, ms, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(vf, vs, rtol=1e-9)
    scale = np.abs(slow.C).max()
    np.testing.assert_allclose(fast.C, slow.C, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(fast.alpha, slow.alpha, rtol=0, atol=1e-9 * np.abs(slow.alpha).max())
    np.testing.assert_allclose(fast.pop_innovations(), slow.pop_innovations(), rtol=1e-9)
    assert np.array_equal(fast.n_updates, slow.n_updates)


def test_kept_posterior_is_not_served_for_another_input_or_after_a_batch():
    fast, _ = _pair()
    rng = np.random.default_rng(12)
    Z, Y = _impedance_data(rng, 20)
    for z, y in zip(Z, Y, strict=True):
        fast.update(z, y)
    kept = fast.predict_desired(Z[-1:])
    fast._cache = None
    np.testing.assert_allclose(kept, fast.predict_desired(Z[-1:]), rtol=1e-10)
    fast.update(Z[0], Y[0])
    other = Z[-1:] + 1e-3
    fresh_other = fast.predict_desired(other)
    fast._cache = None
    np.testing.assert_allclose(fresh_other, fast.predict_desired(other), rtol=1e-12)
    fast.update(Z[1], Y[1])
    fast.update_batch(Z[2:5], Y[2:5])  # changes the state: the kept posterior is dropped
    assert fast._cache is None


def test_rank_one_update_of_a_stacked_block_is_in_place():
    """The fast update relies on BLAS dger updating the transposed block of C-ordered stacked
    storage [Q; C; αᵀ] in place (rows [C; αᵀ] of one model): the storage itself changes by
    exactly x yᵀ, the other model and the Q rows stay."""
    from scipy.linalg.blas import dger

    rng = np.random.default_rng(21)
    B, P = 4, 2
    S = rng.normal(size=(3, 2 * B + P, B))
    before = S.copy()
    x, y = rng.normal(size=B), rng.normal(size=B + P)
    dger(0.5, x, y, a=S[1, B:].T, overwrite_a=True)
    np.testing.assert_allclose(S[1, B:], before[1, B:] + 0.5 * np.outer(y, x), rtol=1e-14)
    assert np.array_equal(S[1, :B], before[1, :B])
    assert np.array_equal(S[[0, 2]], before[[0, 2]])


def test_row_log_keeps_the_latest_rows_like_vstack():
    from impenv.estimators.gp.stream import RowLog

    rng = np.random.default_rng(13)
    cap = 37
    log = RowLog((np.empty((0, 3)), np.empty(0, dtype=np.int64)), cap)
    ref = (np.empty((0, 3)), np.empty(0, dtype=np.int64))
    for n in rng.integers(0, 50, 80):
        a, b = rng.normal(size=(n, 3)), rng.integers(0, 9, n)
        log.append(a, b)
        ref = (np.vstack([ref[0], a])[-cap:], np.concatenate([ref[1], b])[-cap:])
        got = log.arrays()
        assert np.array_equal(got[0], ref[0]) and np.array_equal(got[1], ref[1])
    import pickle

    back = pickle.loads(pickle.dumps(log)).arrays()
    assert np.array_equal(back[0], ref[0]) and back[1].dtype == np.int64


def test_single_sample_stream_equals_batch_stream_with_identification():
    """The single-sample stream path (one screening comparison, identifier samples held until
    it is read) against update_batch on the same excited stream: the identified impedance,
    the rebuilds and x_d agree to rounding; a bad sample is skipped the same way."""
    from impenv.estimators.gp import IntentionEstimator

    rng = np.random.default_rng(14)
    n, dt = 3000, 1e-3
    t = np.arange(n) * dt
    E = np.column_stack([np.sin(2 * np.pi * 5 * t), np.cos(2 * np.pi * 7 * t)])
    X = 0.02 * np.column_stack([np.sin(2 * np.pi * 0.5 * t), np.cos(2 * np.pi * 0.5 * t)])
    X = X + 1e-4 * E
    V = np.gradient(X, dt, axis=0)
    A = np.gradient(V, dt, axis=0)
    U = 2.0 * A + 6.0 * V - E + 0.05 * rng.standard_normal((n, 2))
    X[1234] = np.nan  # skipped and counted by both paths
    kw = {"impedance": "identify", "identifier_kwargs": {"band": (2.0, 8.0)}, "gp_every": 5}
    one, batch = IntentionEstimator(**kw), IntentionEstimator(**kw)
    for k in range(n):
        one.update(X[k], V[k], A[k], U[k], excitation=E[k])
    for s in range(0, n, 100):
        sl = slice(s, s + 100)
        batch.update_batch(X[sl], V[sl], A[sl], U[sl], excitation=E[sl])
    assert one.n_skipped == batch.n_skipped == 1
    assert one.n_rebuilds == batch.n_rebuilds
    assert one.identifier.n_samples == batch.identifier.n_samples
    for a, b in zip(one.impedance_matrices, batch.impedance_matrices, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-9)
    x, v, _, _ = one.last_state
    xb, vb, _, _ = batch.last_state
    np.testing.assert_allclose(x, xb, rtol=1e-9, atol=1e-15)
    m1, v1 = one.predict_desired(x, v)
    m2, v2 = batch.predict_desired(xb, vb)
    np.testing.assert_allclose(m1, m2, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(v1, v2, rtol=1e-7)
    one.reset()  # held identifier samples from before a reset never reach the identifier
    one.update(X[0], V[0], A[0], U[0], excitation=E[0])
    assert one.identifier.n_samples <= 1


def _axis_gps(grid, mus, k_hat=None):
    """One LocalSparseGP per axis, each with its own impedance (as a non-isotropic ModelSet)."""
    return [
        LocalSparseGP(
            [ImpedanceModel(axis=i, theta="state", zero_higher=True, k_hat=k_hat, **mu)],
            grid.centres,
            grid.inducing,
            forgetting=0.999,
        )
        for i, mu in enumerate(mus)
    ]


_MUS = [
    {"mu_m": 2.5, "mu_d": 14.0, "mu_k": 260.0},
    {"mu_m": 1.1, "mu_d": 31.0, "mu_k": 90.0},
]


@pytest.mark.parametrize("with_khat", [False, True])
def test_stacked_rows_equal_each_evaluators_rows(with_khat):
    """One (n, 8) × (8, 2G) product against each evaluator's own closed form."""
    from impenv.estimators.gp.kernels import SquaredExponential

    kh = SquaredExponential(0.3, np.array([0.05, 0.05, 0.2, 0.2])) if with_khat else None
    g = make_local_grid()
    gps = _axis_gps(g, _MUS, kh)
    evs = [gp._fast for gp in gps]
    stacked = type(evs[0]).stack(evs)
    rng = np.random.default_rng(15)
    U = g.inducing[:3].reshape(-1, 4)
    for z1 in random_states(rng, 5):
        geom = evs[0].geometry(U, z1)
        kc, kzz = stacked.rows(geom, U, z1)
        for j, ev in enumerate(evs):
            k, kz, c = ev.rows(U, z1)
            np.testing.assert_allclose(kc[:, j, 0], k, rtol=1e-12, atol=1e-12 * np.abs(k).max())
            np.testing.assert_allclose(kc[:, j, 1], c, rtol=1e-12, atol=1e-12 * np.abs(c).max())
            np.testing.assert_allclose(kzz[j], kz, rtol=1e-12)


@pytest.mark.parametrize("mass", [0.0, 1.7])
def test_stacked_rows_from_prepared_features_equal_each_evaluators_rows(mass):
    """rows_of (massless: in place on the geometry, one product; else through geometry)
    against each evaluator's own closed form, with μ_m = 0 (the mass observer's models)."""
    g = make_local_grid()
    mus = [dict(mu, mu_m=mass) for mu in _MUS]
    evs = [gp._fast for gp in _axis_gps(g, mus)]
    stacked = type(evs[0]).stack(evs)
    assert stacked.massless == (mass == 0.0)
    rng = np.random.default_rng(22)
    U = g.inducing[[3, 4, 8]].reshape(-1, 4)
    pre = evs[0].prepared(U)
    for z1 in random_states(rng, 5):
        kc, kzz = stacked.rows_of(evs[0], U, z1, pre)
        for j, ev in enumerate(evs):
            k, kz, c = ev.rows(U, z1)
            np.testing.assert_allclose(kc[j, 0], k, rtol=1e-12, atol=1e-12 * np.abs(k).max())
            np.testing.assert_allclose(kc[j, 1], c, rtol=1e-12, atol=1e-12 * np.abs(c).max())
            np.testing.assert_allclose(kzz[j], kz, rtol=1e-12)


def test_fused_engine_equals_separate_gps():
    """FusedLocalGPs (one geometry, one row product per sample) against the same GPs updated
    one by one: α, C, innovations and x_d (kept and fresh) to rtol 1e-9; it declines GPs on
    different grids."""
    from impenv.estimators.gp.sparse import FusedLocalGPs

    g = make_local_grid()
    fused_gps, alone = _axis_gps(g, _MUS), _axis_gps(g, _MUS)
    for gp in fused_gps + alone:
        gp.record_innovations = True
    fused = FusedLocalGPs.of(fused_gps)
    assert fused is not None
    rng = np.random.default_rng(16)
    Z, Y = _impedance_data(rng, 150)
    Z[:, :2] = np.cumsum(rng.normal(0, 0.004, (150, 2)), axis=0)  # 1-4 local models a sample
    axes = [np.array([0]), np.array([1])]
    for z, y in zip(Z, Y, strict=True):
        fused.update(z, [y[:1], y[1:]])
        for i, gp in enumerate(alone):
            gp.update(z, y[i : i + 1])
        for q in (z[None], z[None] + 2e-3):  # kept posterior, then fresh rows
            mean, var = np.empty((1, 2)), np.empty((1, 2))
            fused.predict_desired_one(q, axes, mean, var)
            want = [gp.predict_desired(q) for gp in alone]
            np.testing.assert_allclose(mean[0], [w[0][0, 0] for w in want], rtol=1e-9, atol=1e-14)
            np.testing.assert_allclose(var[0], [w[1][0, 0] for w in want], rtol=1e-9)
    for a, b in zip(fused_gps, alone, strict=True):
        np.testing.assert_allclose(a.C, b.C, rtol=0, atol=1e-9 * np.abs(b.C).max())
        np.testing.assert_allclose(a.alpha, b.alpha, rtol=0, atol=1e-9 * np.abs(b.alpha).max())
        np.testing.assert_allclose(a.pop_innovations(), b.pop_innovations(), rtol=1e-9)
        assert np.array_equal(a.n_updates, b.n_updates)
    other = make_local_grid(n_centres=(4, 4))
    assert FusedLocalGPs.of([_axis_gps(g, _MUS)[0], _axis_gps(other, _MUS)[1]]) is None
    assert FusedLocalGPs.of(_axis_gps(g, _MUS)[:1]) is None


def test_fused_model_set_equals_per_gp_path_on_an_excited_identify_stream(monkeypatch):
    """The estimator with identification (a non-isotropic hand: one sparse GP per model axis,
    fused) against the per-GP path on the same excited stream: x̂_d mean and variance and the
    force posterior agree to rtol 1e-9 (relative to their magnitudes) at every check."""
    import pickle

    from simulated_human import multisine, simulate_human

    from impenv.estimators.gp import IntentionEstimator, modelset

    n = 6500
    m, d, k = np.array([1.5, 1.5]), np.array([10.0, 20.0]), np.array([120.0, 300.0])
    E = multisine(n, rms=1.0, seed=3)
    _, X, V, A, U, _ = simulate_human(
        m, d, k, periods=n * 1e-3 * 2.618 / (2 * np.pi), excitation=E, motor_noise=0.1, seed=2
    )
    kw = {"impedance": "identify"}

    def run():
        est = IntentionEstimator(**kw)
        out, groups, fused = [], 0, False
        for i in range(n):
            est.update(X[i], V[i], A[i], U[i], excitation=E[i])
            if i % 97 == 0 and i > 0:
                x, v, _, _ = est.last_state
                for q in (x, x + 3e-3):
                    out.append(
                        np.concatenate([*est.predict_desired(q, v), *est.predict_force(q, v)])
                    )
                groups = max(groups, len(est._set.groups))
                fused |= est._set._fused is not None
        return np.array(out), groups, fused, est

    with monkeypatch.context() as mp:
        mp.setattr(modelset.FusedLocalGPs, "of", classmethod(lambda cls, gps: None))
        ref, groups_ref, fused_ref, _ = run()
    got, groups, fused, est = run()
    assert groups == groups_ref == 2 and fused and not fused_ref
    back = pickle.loads(pickle.dumps(est))  # the fused engine survives a round trip
    for e_ in (est, back):
        e_.update(X[0], V[0], A[0], U[0], excitation=E[0])
    x, v, _, _ = est.last_state
    for a, b in zip(est.predict_desired(x, v), back.predict_desired(x, v), strict=True):
        np.testing.assert_array_equal(a, b)
    scale = np.abs(ref).max(axis=0)
    np.testing.assert_allclose(got / scale, ref / scale, rtol=0, atol=1e-9)


def test_geometry_from_prepared_features_equals_its_definition():
    """The exponent, α, α', γ as one product of precomputed features (r = u − z expanded)
    against their definitions with r formed directly, including a coincident point (e = 1)."""
    ev = ImpedanceModel(axis=0, theta="state", zero_higher=True).row_evaluator()
    g = make_local_grid()
    U = g.inducing[[5, 6, 10, 11]].reshape(-1, 4)
    w, wp = ev.w, ev.w[:2]
    rng = np.random.default_rng(18)
    for z in [*random_states(rng, 4), U[7].copy()]:
        r = U - z
        a, b = U[:, 2:], z[2:]
        want = (
            np.exp(-(r * r) @ w),
            -2 * (a * wp * r[:, :2]).sum(1),
            2 * (b * wp * r[:, :2]).sum(1),
            -2 * (a * a) @ wp,
            -2 * (b * b) @ wp,
            2 * (a * wp * b).sum(1),
            2 * (b * b) @ wp,
        )
        got = ev.geometry(U, z, ev.prepared(U))
        for x, y in zip(got, want, strict=True):
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12 * max(np.abs(y).max(), 1.0))
        assert got[0].max() <= 1.0


# ------------------------------------------------ x_d variance without the conditional's residual
def _fitc_and_projected(seed=11, n=60):
    rng = np.random.default_rng(seed)
    g = make_local_grid()
    kw = {"theta": "state", "zero_higher": True, "mu_m": 2.5, "mu_d": 14.0, "mu_k": 260.0}
    models = [ImpedanceModel(axis=i, **kw) for i in range(2)]
    gps = {
        mode: LocalSparseGP(models, g.centres, g.inducing, desired_variance=mode)
        for mode in ("fitc", "projected")
    }
    Z, Y = _impedance_data(rng, n)
    for gp in gps.values():
        for z, y in zip(Z, Y, strict=True):
            gp.update(z, y)
    return gps, Z, rng


def test_projected_xd_variance_is_the_rescaled_span_posterior_plus_the_spread():
    """Per local model, from the definitions (the model's own cross covariance, K_UU⁻¹ and
    the GP's C): fitc ``k_xd** − cᵀCc``; projected ``(cᵀQc − cᵀCc) k_xd** / cᵀQc`` (the span's
    posterior cᵀQΣQc rescaled to the prior without data) averaged, plus the spread of the
    local means; on the kept-posterior, single-row and batched paths; the means are equal."""
    gps, Z, rng = _fitc_and_projected()
    fitc, proj = gps["fitc"], gps["projected"]
    model = fitc.models[0]
    queries = np.vstack([Z[-1:], Z[::7], _impedance_data(rng, 5)[0]])
    for rows in (Z[-1:], queries[1:2], queries):  # kept posterior, one fresh row, a batch
        mf, vf = fitc.predict_desired(rows)
        mp, vp = proj.predict_desired(rows)
        np.testing.assert_allclose(mp, mf, rtol=1e-12, atol=1e-15)
        W = fitc.weights(rows)
        want_f, want_p = np.zeros(rows.shape[0]), np.zeros(rows.shape[0])
        for i, zr in enumerate(rows):
            zi = fitc.to_inputs(zr[None])
            pv = model.prior_var_xd(zi)[0]
            used = np.flatnonzero(W[i])
            w = W[i, used] / W[i, used].sum()
            local = []
            for l_, wl in zip(used, w, strict=True):
                Ul = fitc.to_inputs(fitc.inducing[l_])
                c = model.cross_xd(Ul, zi)[:, 0]
                kuu = model.cov(Ul, Ul)
                q = jittered_inverse(0.5 * (kuu + kuu.T), fitc.jitter)
                cqc, ccc = c @ q @ c, c @ fitc.C[l_] @ c
                assert 0 < cqc < pv  # the residual is there
                want_f[i] += wl * (pv - ccc)
                want_p[i] += wl * (cqc - ccc) * pv / cqc
                local.append(c @ fitc.alpha[l_])  # (P,) local means of x_d − prior mean
            local = np.array(local)
            want_p[i] += np.mean(w @ (local - w @ local) ** 2)
        np.testing.assert_allclose(vf[:, 0], want_f, rtol=1e-7, atol=1e-18)
        np.testing.assert_allclose(vp[:, 0], want_p, rtol=1e-7, atol=1e-18)
        assert np.all(vp < vf)


def test_projected_xd_variance_without_data_is_the_prior():
    """No data (Σ = K_UU): the rescaled span posterior is the prior, on every path (a model
    without data has no Q yet: the projected path must prepare it, not return 0)."""
    g = make_local_grid()
    m = [ImpedanceModel(theta="state", zero_higher=True, axis=i) for i in range(2)]
    gp = LocalSparseGP(m, g.centres, g.inducing, desired_variance="projected")
    z = np.array([[0.01, -0.005, 0.02, 0.0], [-0.04, 0.03, -0.05, 0.01]])
    pv = m[0].prior_var_xd(gp.to_inputs(z))
    _, v1 = gp.predict_desired(z[:1])
    _, v2 = gp.predict_desired(z)
    np.testing.assert_allclose(v1[:, 0], pv[:1], rtol=1e-9)
    np.testing.assert_allclose(v2[:, 0], pv, rtol=1e-9)


def test_desired_variance_is_validated():
    g = make_local_grid()
    m = [ImpedanceModel(theta="state", zero_higher=True, axis=0)]
    with pytest.raises(ValueError, match="desired_variance"):
        LocalSparseGP(m, g.centres, g.inducing, desired_variance="exact")


def test_kuu_inverse_is_the_inverse_of_the_inducing_covariance():
    g = make_local_grid()
    m = [ImpedanceModel(theta="state", zero_higher=True, axis=i) for i in range(2)]
    gp = LocalSparseGP(m, g.centres, g.inducing)
    q = gp.kuu_inverse(np.array([3, 7]))
    for j, l_ in enumerate((3, 7)):
        U = gp.to_inputs(gp.inducing[l_])
        kuu = m[0].cov(U, U)
        np.testing.assert_allclose(q[j] @ kuu, np.eye(kuu.shape[0]), atol=1e-6)
    q[0][...] = 0.0  # a copy: the GP's own Q is untouched
    assert np.any(gp.kuu_inverse(np.array([3])) != 0.0)
