"""SB3 on the batched AdmittanceHandle: the VecEnv adapter and make_training_vec_env."""

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO

import impenv  # noqa: F401
from agents.policies import PolicyError
from agents.vector import SB3VecEnv, make_batched_vec_env, make_training_vec_env
from impenv.wrappers.human_intention import HumanIntention

ID = "impenv/AdmittanceHandle-v0"
INTENTION = [{"name": "intention", "kwargs": {}}]


def test_ppo_trains_a_few_hundred_steps_with_the_batched_intention_wrapper():
    vec = make_training_vec_env(ID, 4, 0, {"max_episode_steps": 40}, INTENTION)
    assert vec.num_envs == 4 and vec.observation_space.shape == (14,)
    model = PPO("MlpPolicy", vec, n_steps=64, batch_size=64, n_epochs=2, seed=0, device="cpu")
    model.learn(512)
    assert model.num_timesteps >= 512
    # VecMonitor saw the 40-step episodes end
    assert len(model.ep_info_buffer) >= 4
    assert all(ep["l"] == 40 for ep in model.ep_info_buffer)
    vec.close()


def test_adapter_reports_time_limits_and_terminal_observations_like_sb3():
    max_steps, seed = 5, 3
    vec = make_training_vec_env(ID, 2, seed, {"max_episode_steps": max_steps}, INTENTION)
    env = HumanIntention(gym.make(ID, max_episode_steps=max_steps))
    obs = vec.reset()
    o1, _ = env.reset(seed=seed + 1)  # sub-env i is seeded seed + i
    np.testing.assert_allclose(obs[1], o1, rtol=1e-6, atol=1e-7)
    a = np.full((2, 2), 0.2, dtype=np.float32)
    for k in range(max_steps):
        obs, rewards, dones, infos = vec.step(a)
        o1, r1, _, t1, _ = env.step(a[1])
        np.testing.assert_allclose(rewards[1], r1, rtol=1e-5)
        assert dones.tolist() == [k == max_steps - 1] * 2
    assert t1
    assert infos[1]["TimeLimit.truncated"] is True
    np.testing.assert_allclose(infos[1]["terminal_observation"], o1, rtol=1e-6, atol=1e-7)
    assert infos[1]["episode"]["l"] == max_steps  # VecMonitor
    o_reset, _ = env.reset()
    np.testing.assert_allclose(obs[1], o_reset, rtol=1e-6, atol=1e-7)


def test_errors_name_the_fix():
    with pytest.raises(PolicyError, match="subprocess"):
        make_training_vec_env("impenv/SlidingProbe-v0", 2, 0, {}, [])
    with pytest.raises(PolicyError, match="no batched version"):
        make_training_vec_env(ID, 2, 0, {}, [{"name": "perception", "kwargs": {}}])
    with pytest.raises(ValueError, match="n_envs"):
        make_training_vec_env(ID, 0, 0, {}, [])
    with pytest.raises(ValueError, match="SAME_STEP"):
        SB3VecEnv(make_batched_vec_env(ID, 2))


def test_attributes_and_images():
    vec = make_training_vec_env(ID, 3, 0, {"render_mode": "rgb_array"}, [])
    vec.reset()
    assert vec.get_attr("num_envs") == [3, 3, 3]
    assert vec.env_is_wrapped(gym.Wrapper) == [False] * 3
    images = vec.get_images()
    assert images[0].shape == (500, 500, 3) and images[1] is None
    with pytest.raises(AttributeError):
        vec.set_attr("num_envs", 4)
