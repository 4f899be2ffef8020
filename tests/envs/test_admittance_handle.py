"""AdmittanceHandle env: Gymnasium/SB3 conformance, determinism, physics against closed forms."""

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import impenv  # noqa: F401  (registers the envs)
from impenv.contracts import HandleTruth, SensorBatch
from impenv.envs.admittance_handle import AdmittanceHandleEnv

ENV_ID = "impenv/AdmittanceHandle-v0"
HUMANS = ["impedance", "two_link"]


@pytest.mark.parametrize("human", HUMANS)
@pytest.mark.parametrize("render_mode", [None, "rgb_array", "human"])
def test_check_env_without_warnings(human, render_mode):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gym.make(ENV_ID, render_mode=render_mode, human=human).unwrapped
        gym_check_env(env)  # made via gym.make so alternative render modes are checked too
        env.close()
        env = AdmittanceHandleEnv(render_mode=render_mode, human=human)
        sb3_check_env(env, warn=True)
        env.close()


def _rollout(env, seed, actions):
    obs, info = env.reset(seed=seed)
    out = [obs]
    forces = [SensorBatch.of(info).force]
    for a in actions:
        obs, _r, *_, info = env.step(a)
        out.append(obs)
        forces.append(SensorBatch.of(info).force)
    return np.concatenate([np.ravel(o) for o in out + forces])


@pytest.mark.parametrize("human", HUMANS)
def test_bit_identical_replay_and_pickle(human):
    actions = np.random.default_rng(0).uniform(-1, 1, size=(60, 2))
    env = AdmittanceHandleEnv(human=human, preset="high")
    a = _rollout(env, 7, actions)
    b = _rollout(env, 7, actions)
    assert np.array_equal(a, b)
    c = _rollout(env, 8, actions)
    assert not np.array_equal(a, c)
    env2 = pickle.loads(pickle.dumps(env))
    assert np.array_equal(_rollout(env2, 7, actions), a)


@pytest.mark.parametrize("human", HUMANS)
def test_make_vec_async(human):
    envs = gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="async", human=human)
    try:
        obs, _ = envs.reset(seed=0)
        assert obs.shape == (2, 6)
        for _ in range(3):
            obs, _rew, _term, _trunc, _info = envs.step(np.zeros((2, 2), dtype=np.float32))
        assert obs.shape == (2, 6) and np.all(np.isfinite(obs))
        assert not np.array_equal(obs[0], obs[1])  # different seeds per sub-env
    finally:
        envs.close()


def test_registration():
    env = gym.make(ENV_ID, human="two_link", preset="high")
    assert env.spec.max_episode_steps == 2880
    _, info = env.reset(seed=0)
    assert round(3 * info["path_duration"] / 0.01) == env.spec.max_episode_steps
    env.close()


def test_rgb_array_frames_change_with_handle():
    env = AdmittanceHandleEnv(render_mode="rgb_array", human="none", path="circle")
    env.reset(seed=0)
    f0 = env.render()
    assert f0.dtype == np.uint8 and f0.ndim == 3 and f0.shape[2] == 3
    for _ in range(20):
        env.step(np.array([1.0, 0.0]))
    f1 = env.render()
    assert f1.shape == f0.shape
    assert np.mean(np.any(f0 != f1, axis=2)) > 1e-3
    env.close()


def test_sensor_contract():
    env = AdmittanceHandleEnv(human="impedance")
    _, info = env.reset(seed=0)
    s = SensorBatch.of(info)
    assert s.t.shape == (1,) and s.t[0] == 0.0
    for key in ("position", "velocity", "acceleration", "force"):
        assert getattr(s, key).shape == (1, 2) and getattr(s, key).dtype == np.float64
    *_, info = env.step(np.zeros(2))
    *_, info = env.step(np.zeros(2))
    s = SensorBatch.of(info)
    np.testing.assert_allclose(s.t, 0.01 + 0.001 * np.arange(1, 11))
    assert all(
        getattr(s, k).shape == (10, 2) for k in ("position", "velocity", "acceleration", "force")
    )
    assert all(
        getattr(HandleTruth.of(info), k).shape == (10, 2) for k in ("x_d", "xdot_d", "force_true")
    )
    np.testing.assert_array_equal(info["x_d"], HandleTruth.of(info).x_d[-1])
    assert info["path_phase"] == pytest.approx(0.02 / info["path_duration"])
    terms = info["reward_terms"]
    assert set(terms) == {"effort", "deviation", "action"}


@pytest.mark.parametrize("mass,damping", [(2.0, 6.0), (3.0, 4.0)])
def test_free_admittance_velocity_decay(mass, damping):
    """No human, no action: v(t) = v0 exp(-t D_r / M_r)."""
    env = AdmittanceHandleEnv(
        human="none",
        path="circle",
        config={"robot_mass": mass, "robot_damping": damping, "force_noise_std": 0.0},
    )
    env.reset(seed=0)
    for _ in range(3):  # push, building up a velocity
        env.step(np.array([1.0, -0.5]))
    t, v = [], []
    for _ in range(60):
        *_, info = env.step(np.zeros(2))
        t.append(SensorBatch.of(info).t)
        v.append(SensorBatch.of(info).velocity)
    t, v = np.concatenate(t), np.concatenate(v)
    speed = np.linalg.norm(v, axis=1)
    tau_fit = -1.0 / np.polyfit(t - t[0], np.log(speed), 1)[0]
    assert tau_fit == pytest.approx(mass / damping, rel=0.02)
    analytic = speed[0] * np.exp(-(t - t[0]) * damping / mass)
    np.testing.assert_allclose(speed, analytic, rtol=0.02)
    np.testing.assert_array_equal(info["force_true"], 0.0)


@pytest.mark.parametrize("human", HUMANS)
def test_measured_force_obeys_admittance_law(human):
    """u_meas = M_r ẍ + D_r ẋ - u_assist with ẍ from finite differences of the velocity."""
    sigma = 0.05
    env = AdmittanceHandleEnv(human=human, config={"force_noise_std": sigma})
    env.reset(seed=1)
    rng = np.random.default_rng(0)
    t, v, f, u = [], [], [], []
    for _ in range(200):
        a = rng.uniform(-0.2, 0.2, 2)
        *_, info = env.step(a)
        t.append(SensorBatch.of(info).t)
        v.append(SensorBatch.of(info).velocity)
        f.append(SensorBatch.of(info).force)
        u.append(np.repeat(info["u_assist"][None], 10, axis=0))
    t, v, f, u = (np.concatenate(x) for x in (t, v, f, u))
    acc = np.diff(v, axis=0) / np.diff(t)[:, None]  # acceleration acting from t_k to t_k+1
    resid = f[:-1] - (2.0 * acc + 6.0 * v[:-1] - u[1:])
    assert abs(np.mean(resid)) < 4 * sigma / np.sqrt(resid.size)
    assert np.std(resid) == pytest.approx(sigma, rel=0.1)
    assert np.max(np.abs(resid)) < 6 * sigma


@pytest.mark.parametrize("human", HUMANS)
def test_stiff_human_tracks_path(human):
    env = gym.make(ENV_ID, human=human, preset="high")
    env.reset(seed=0)
    err = []
    for _ in range(960):
        *_, info = env.step(np.zeros(2, dtype=np.float32))
        err.append(SensorBatch.of(info).position - HandleTruth.of(info).x_d)
    rms = np.sqrt(np.mean(np.sum(np.concatenate(err) ** 2, axis=1)))
    assert rms < 5e-3
    env.close()


def test_low_stiffness_human_deviates_more():
    def rms(preset):
        env = AdmittanceHandleEnv(human="impedance", preset=preset)
        env.reset(seed=0)
        e = [SensorBatch.of(env.step(np.zeros(2))[4]).position for _ in range(300)]
        x = np.concatenate(e)
        env.reset(seed=0)
        d = np.concatenate([HandleTruth.of(env.step(np.zeros(2))[4]).x_d for _ in range(300)])
        return np.sqrt(np.mean((x - d) ** 2))

    assert rms("low") > 2 * rms("high")


def test_actions_clipped_and_non_finite_rejected():
    env = AdmittanceHandleEnv(human="impedance")
    env.reset(seed=0)
    o1, *_ = env.step(np.array([5.0, -3.0]))
    env.reset(seed=0)
    o2, *_, info = env.step(np.array([1.0, -1.0]))
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_allclose(info["u_assist"], [20.0, -20.0])
    for bad in (np.array([np.nan, 0.0]), np.array([0.0, np.inf])):
        with pytest.raises(ValueError, match="finite"):
            env.step(bad)


def test_workspace_hard_limits():
    env = AdmittanceHandleEnv(human="none", path="circle")
    env.reset(seed=0)
    for _ in range(200):
        obs, *_ = env.step(np.array([1.0, 1.0]))
        assert env.observation_space.contains(obs)
    np.testing.assert_allclose(obs[:2], [0.15, 0.15], atol=1e-7)
    np.testing.assert_allclose(obs[2:4], 0.0, atol=1e-12)


def test_reward_terms_recomputed_from_samples():
    env = AdmittanceHandleEnv(human="impedance")
    cfg = env.config
    env.reset(seed=0)
    for _ in range(30):  # move off the start so the deviation term is not ~0
        env.step(np.zeros(2))
    action = np.array([0.3, -0.1])
    _, r, term, trunc, info = env.step(action)
    f = HandleTruth.of(info).force_true
    e = SensorBatch.of(info).position - HandleTruth.of(info).x_d
    assert f.shape == e.shape == (env._n_sub, 2)
    effort = cfg["w_effort"] * np.mean(np.sum(f**2, axis=1))
    deviation = cfg["w_deviation"] * np.mean(np.sum(e**2, axis=1))
    act = cfg["w_action"] * (0.3**2 + 0.1**2)
    assert effort > 1e-6 and deviation > 1e-9  # both terms are informative here
    terms = info["reward_terms"]
    assert terms["effort"] == pytest.approx(-effort, rel=1e-9)
    assert terms["deviation"] == pytest.approx(-deviation, rel=1e-9)
    assert terms["action"] == pytest.approx(-act, rel=1e-9)
    assert r == pytest.approx(-(effort + deviation + act), rel=1e-9)
    # out-of-range actions are clipped before the action term
    _, r, *_, info = env.step(np.array([3.0, 0.0]))
    assert info["reward_terms"]["action"] == pytest.approx(-cfg["w_action"], rel=1e-12)
    assert not term and not trunc


@pytest.mark.parametrize(
    "kwargs,name",
    [
        ({"human": "robot"}, "human"),
        ({"preset": "medium"}, "preset"),
        ({"path": "spiral"}, "path"),
        ({"render_mode": "ascii"}, "render_mode"),
        ({"config": {"robot_mass": -1.0}}, "robot_mass"),
        ({"config": {"robot_mass": (2.0, 0.0)}}, "robot_mass"),
        ({"config": {"physics_dt": 0.0}}, "physics_dt"),
        ({"config": {"agent_dt": -0.01}}, "agent_dt"),
        ({"config": {"agent_dt": 0.0105}}, "agent_dt"),
        ({"config": {"physics_dt": 0.01}}, "physics_dt"),
        ({"config": {"force_noise_std": -0.1}}, "force_noise_std"),
        ({"config": {"max_assist_force": 0.0}}, "max_assist_force"),
        ({"config": {"unknown_key": 1}}, "unknown_key"),
        ({"path": np.array([[0.0, 0.0], [0.2, 0.0], [0.0, 0.1]])}, "path"),
    ],
)
def test_invalid_configuration_raises(kwargs, name):
    with pytest.raises(ValueError, match=name):
        AdmittanceHandleEnv(**kwargs)


def test_other_rates_and_paths():
    env = AdmittanceHandleEnv(
        human="impedance", path="flower", config={"physics_dt": 5e-4, "agent_dt": 0.02}
    )
    _, info = env.reset(seed=0)
    *_, info = env.step(np.zeros(2))
    assert SensorBatch.of(info).t.shape == (40,)
    wp = np.array([[0.0, 0.0], [0.05, 0.0], [0.05, 0.05], [0.0, 0.05]])
    env = AdmittanceHandleEnv(human="two_link", path=wp)
    _, info = env.reset(seed=0)
    np.testing.assert_allclose(info["x_d"], wp[0], atol=1e-4)
