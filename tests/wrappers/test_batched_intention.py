"""BatchedHumanIntention: every sub-env's features equal the single HumanIntention's."""

import copy

import gymnasium as gym
import numpy as np
import pytest

import impenv  # noqa: F401
from impenv.contracts import observation_layout
from impenv.estimators.gp.calibration import LongRunVariance
from impenv.estimators.gp.estimator import IntentionEstimator
from impenv.estimators.gp.stream import RHO_REFRESH
from impenv.wrappers.batched import (
    BatchedHumanIntention,
    BatchedLocalSparseGP,
    BatchedModelErrorScale,
    _fast_groups,
)
from impenv.wrappers.human_intention import HumanIntention

ID = "impenv/AdmittanceHandle-v0"


def _vec(n, max_steps, autoreset_mode="NextStep", **kw):
    return gym.make_vec(
        ID,
        num_envs=n,
        vectorization_mode="vector_entry_point",
        max_episode_steps=max_steps,
        autoreset_mode=autoreset_mode,
        **kw,
    )


def _fresh(wrap_kw):
    """The wrapper arguments with an own copy of a given estimator (wrappers may train it)."""
    return {k: copy.deepcopy(v) if k == "estimator" else v for k, v in wrap_kw.items()}


def _compare(n, steps, max_steps, env_kw, wrap_kw, engine):
    actions = np.random.default_rng(4).uniform(-1, 1, (steps, n, 2)).astype(np.float32)
    venv = BatchedHumanIntention(_vec(n, max_steps, **env_kw), engine=engine, **_fresh(wrap_kw))
    obs, _ = venv.reset(seed=9)
    vec = [obs]
    for a in actions:
        vec.append(venv.step(a)[0])
    vec = np.array(vec)
    for i in range(n):
        env = HumanIntention(gym.make(ID, max_episode_steps=max_steps, **env_kw), **_fresh(wrap_kw))
        o, _ = env.reset(seed=9 + i)
        single, pending = [o], False
        for a in actions[:, i]:
            if pending:
                o, _ = env.reset()
                pending = False
            else:
                o, _, _, tr, _ = env.step(a)
                pending = tr
            single.append(o)
        single = np.array(single)
        assert single.shape == vec[:, i].shape
        np.testing.assert_allclose(vec[:, i], single, rtol=1e-5, atol=1e-7, err_msg=f"sub-env {i}")
    return venv, vec


@pytest.mark.parametrize(
    ("human", "wrap_kw"),
    [
        ("impedance", {}),
        ("two_link", {"mu_k": [[300.0, -120.0], [-120.0, 400.0]], "forgetting": 0.999}),
        ("impedance", {"update": "first_repetition", "until_time": 0.15, "stride": 3}),
    ],
)
def test_batched_engine_equals_single_wrapper(human, wrap_kw):
    venv, vec = _compare(3, 50, 20, {"human": human}, wrap_kw, "batched")
    assert venv.engine == "batched"
    feats = vec[:, :, 6:]
    assert np.abs(feats).max() > 0  # the estimates are not trivially zero
    assert venv.observation_layout.names[-4:] == (
        "intention_error",
        "intention_std",
        "force_prediction",
        "force_prediction_std",
    )
    assert observation_layout(venv).size == venv.single_observation_space.shape[0] == 14


def test_loop_engine_for_other_models_equals_single_wrapper():
    venv, _ = _compare(2, 25, 12, {}, {"model": "naive"}, "auto")
    assert venv.engine == "loop"
    venv, _ = _compare(2, 25, 12, {}, {}, "loop")
    assert venv.engine == "loop"


def _prefitted(seed=0):
    """An estimator fitted to a stiffness law with low-pass force noise (its ρ well above 1)."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-0.05, 0.05, (200, 2))
    v = rng.uniform(-0.1, 0.1, (200, 2))
    noise = np.zeros((200, 2))
    for i in range(1, 200):
        noise[i] = 0.9 * noise[i - 1] + rng.normal(0, 0.3, 2)
    return IntentionEstimator().fit(x, v, None, -300.0 * x + noise)


def test_frozen_prefitted_estimator_is_copied_to_every_sub_env():
    est = _prefitted()
    rho = est.model_error_scale
    assert np.all(rho > 2.0)
    venv, _ = _compare(2, 15, 30, {}, {"update": "frozen", "estimator": est}, "batched")
    np.testing.assert_allclose(venv._scale.scale(np.arange(2)), [rho, rho])


def test_calibrated_band_is_what_the_batched_engine_matches():
    """The sub-envs' ρ leave 1 within the episode (the x_d std differs from the uncalibrated
    GP's), and the batched engine follows either setting."""
    venv, cal = _compare(2, 40, 40, {}, {}, "batched")
    rho = venv._scale.scale(np.arange(2))
    assert np.all(np.abs(rho - 1.0) > 0.05)
    venv, raw = _compare(2, 40, 40, {}, {"calibrate": False}, "batched")
    assert venv.engine == "batched" and venv._scale is None
    std = observation_layout(venv).slice("intention_std")
    assert not np.allclose(cal[-1][:, std], raw[-1][:, std], rtol=0.02)


def test_prefitted_estimator_learning_on_without_reset_uses_the_loop():
    """ρ's batch-means history of a pre-fitted estimator is not public: per-sub-env wrappers."""
    kw = {"estimator": _prefitted(), "reset_estimator": False}
    venv, _ = _compare(2, 15, 30, {}, kw, "auto")
    assert venv.engine == "loop"
    with pytest.raises(ValueError, match="engine='batched'"):
        BatchedHumanIntention(_vec(2, 10), engine="batched", **kw)
    kw["reset_estimator"] = True  # the history is forgotten at the first reset
    venv, _ = _compare(2, 15, 30, {}, kw, "batched")


def test_same_step_final_obs_carry_the_final_features():
    n, max_steps = 2, 6
    venv = BatchedHumanIntention(_vec(n, max_steps, "SameStep"))
    env = HumanIntention(gym.make(ID, max_episode_steps=max_steps))
    venv.reset(seed=0)
    env.reset(seed=1)
    a = np.full((n, 2), -0.4, dtype=np.float32)
    for _ in range(max_steps):
        obs, _, _, tr, info = venv.step(a)
        o1, *_ = env.step(a[1])
    assert tr.all()
    np.testing.assert_allclose(info["final_obs"][1], o1, rtol=1e-5, atol=1e-7)
    o_reset, _ = env.reset()
    np.testing.assert_allclose(obs[1], o_reset, rtol=1e-5, atol=1e-7)


def test_batched_rows_equal_the_models_kernel():
    """The batched closed form against the model's own covariance (generic kernel code)."""
    est = IntentionEstimator()
    _, sp = _fast_groups(est)[0]
    bgp = BatchedLocalSparseGP(sp, 4, est.weight_lengthscale)
    rng = np.random.default_rng(3)
    Z = np.concatenate([rng.uniform(-0.1, 0.1, (6, 2)), rng.uniform(-0.2, 0.2, (6, 2))], 1)
    models = rng.integers(0, sp.centres.shape[0], 6)
    k, kzz, c = bgp._rows(models, Z)
    model = sp.models[0]
    for m in range(6):
        U = sp.to_inputs(sp.inducing[models[m]])
        z = sp.to_inputs(Z[m : m + 1])
        np.testing.assert_allclose(k[m], model.cov(U, z)[:, 0], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(kzz[m], model.diag(z)[0], rtol=1e-9)
        np.testing.assert_allclose(c[m], model.cross_xd(U, z)[:, 0], rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("desired_variance", ["fitc", "projected"])
def test_batched_gp_update_equals_one_gp_per_copy(desired_variance):
    """Copies updated together equal independent LocalSparseGPs updated one by one, for both
    x_d variance rules, at fresh inputs and at the last update's input (kept products); with
    the copies' innovations the model-error scale gives the calibrated estimator's x_d
    variance."""
    kw = {"desired_variance": desired_variance}
    est = IntentionEstimator(**kw)
    _, sp = _fast_groups(est)[0]
    n = 3
    bgp = BatchedLocalSparseGP(sp, n, est.weight_lengthscale)
    cal = est.model_error_estimator
    scale = BatchedModelErrorScale(n, 2, cal.horizons, cal.prior_blocks, RHO_REFRESH)
    singles = [IntentionEstimator(**kw) for _ in range(n)]
    raw = [IntentionEstimator(calibrate=False, **kw) for _ in range(n)]
    rng = np.random.default_rng(5)
    drift = np.zeros((n, 2))
    for _ in range(40):
        envs = np.flatnonzero(rng.random(n) < 0.7)
        x = rng.uniform(-0.08, 0.08, (envs.size, 2))
        v = rng.uniform(-0.1, 0.1, (envs.size, 2))
        drift[envs] += rng.normal(0, 1.5, (envs.size, 2))  # correlated force error: ρ > 1
        u = drift[envs] + rng.normal(0, 0.5, (envs.size, 2))
        scale.add(envs, bgp.update(envs, np.concatenate([x, v], 1), u))
        for j, e in enumerate(envs):
            singles[e].update(x[j], v[j], None, u[j])
            raw[e].update(x[j], v[j], None, u[j])
    xq = rng.uniform(-0.08, 0.08, (n, 2))
    vq = rng.uniform(-0.1, 0.1, (n, 2))
    fm, fv, dm, dv = bgp.predict(np.arange(n), np.concatenate([xq, vq], 1))
    rho = scale.scale(np.arange(n))
    assert np.all(rho > 1.5)  # the calibration matters here
    for e in range(n):
        m1, v1 = singles[e].predict_force(xq[e : e + 1], vq[e : e + 1])
        m2, v2 = singles[e].predict_desired(xq[e : e + 1], vq[e : e + 1])
        _, v_raw = raw[e].predict_desired(xq[e : e + 1], vq[e : e + 1])
        np.testing.assert_allclose(fm[e], m1[0], rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(fv[e], v1[0], rtol=1e-8)
        np.testing.assert_allclose(dm[e], m2[0], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(dv[e], v_raw[0], rtol=1e-8)  # the GP's own variance
        np.testing.assert_allclose(rho[e], singles[e].model_error_scale, rtol=1e-10)
        np.testing.assert_allclose(dv[e] * rho[e], v2[0], rtol=1e-8)
        assert not np.allclose(dv[e], v2[0], rtol=0.1)  # the uncalibrated band is not it
    # at the last update's inputs (the kept products of that update)
    _, _, dm, dv = bgp.predict(envs, np.concatenate([x, v], 1))
    for j, e in enumerate(envs):
        m2, v_raw = raw[e].predict_desired(x[j : j + 1], v[j : j + 1])
        np.testing.assert_allclose(dm[j], m2[0], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(dv[j], v_raw[0], rtol=1e-8)


def test_model_error_scale_equals_long_run_variance_with_lazy_refresh():
    """Running block sums = LongRunVariance's deferred batches; ρ refreshes on the first
    read after a reset and after ``refresh`` new innovations, as the estimator's does."""
    horizons, refresh, n = (1, 2, 4, 8, 12), 5, 3
    scale = BatchedModelErrorScale(n, 2, horizons, 4.0, refresh)
    refs = [LongRunVariance(2, horizons) for _ in range(n)]
    pending, rho_ref = np.zeros(n, int), [None] * n
    rng = np.random.default_rng(1)
    walk = np.zeros((n, 2))
    for step in range(120):
        if step == 70:  # copy 1 restarts
            scale.reset(np.array([1]))
            refs[1].reset()
            pending[1], rho_ref[1] = 0, None
        envs = np.flatnonzero(rng.random(n) < 0.8)
        walk[envs] = 0.8 * walk[envs] + rng.normal(0, 1, (envs.size, 2))  # AR(1): ρ ≈ 9
        z = walk[envs].copy()
        if step == 30:
            z[0, 1] = np.nan  # a non-finite row is counted but not used
        scale.add(envs, z)
        for j, e in enumerate(envs):
            refs[e].add(z[j])
            pending[e] += 1
        if step % 3 == 0:
            got = scale.scale(np.arange(n))
            for e in range(n):
                if rho_ref[e] is None or pending[e] >= refresh:
                    rho_ref[e], pending[e] = refs[e].ratio(), 0
                np.testing.assert_allclose(got[e], rho_ref[e], rtol=1e-12)
    assert np.all(got > 2.0)


def test_bad_arguments():
    with pytest.raises(ValueError, match="engine"):
        BatchedHumanIntention(_vec(2, 10), engine="gpu")
    with pytest.raises(ValueError, match="engine='batched'"):
        BatchedHumanIntention(_vec(2, 10), engine="batched", model="naive")
    with pytest.raises(ValueError, match="update"):
        BatchedHumanIntention(_vec(2, 10), update="sometimes")
