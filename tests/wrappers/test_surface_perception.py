"""SurfacePerception wrapper on SlidingProbe: checkers, observation layout, events, validity."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import impenv  # noqa: F401  (registers the envs)
from impenv.envs.sliding_probe import SlidingProbeEnv
from impenv.wrappers.surface_perception import SurfacePerception


def test_env_checkers_pass_without_warnings() -> None:
    env = SurfacePerception(gym.make("impenv/SlidingProbe-v0"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # the one warning gymnasium emits for ANY wrapper (it recommends checking env.unwrapped)
        warnings.filterwarnings("ignore", message=".*different from the unwrapped version.*")
        check_env(env)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(env, warn=True)
    env.close()


def test_observation_layout_and_space() -> None:
    base = SlidingProbeEnv()
    env = SurfacePerception(SlidingProbeEnv())
    assert env.observation_space.shape == (base.observation_space.shape[0] + 2 + 6,)
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and env.observation_space.contains(obs)
    assert obs[-1] == 0.0 and np.all(obs[8:14] == 0.0)  # nothing valid at t = 0
    seen_valid = False
    for _ in range(300):
        obs, _, _, _, info = env.step(np.zeros(2))
        assert env.observation_space.contains(obs)
        est = info["surface_estimate"]
        assert bool(obs[-1]) == est["valid"] and bool(obs[-2]) == est["in_contact"]
        if est["valid"]:
            seen_valid = True
            assert est["in_contact"]
            np.testing.assert_allclose(obs[8:10], est["normal"], rtol=1e-6)
            assert obs[10] == pytest.approx(est["stiffness"], rel=1e-6)
        else:
            assert np.all(obs[8:14] == 0.0)
    assert seen_valid


@pytest.mark.parametrize(("surface", "angle"), [("acrylic", 0.0), ("sponge", 30.0)])
def test_events_and_validity_on_sliding_probe(surface: str, angle: float) -> None:
    env = SurfacePerception(SlidingProbeEnv(surface=surface, angle=angle))
    _, info = env.reset(seed=1)
    true_events, detected, normal_dot, kappa = [], [], [], []
    for _ in range(500):
        _, _, _, _, info = env.step(np.zeros(2))
        true_events += info["events"]
        detected += info["detected_events"]
        est = info["surface_estimate"]
        if est["valid"]:
            assert info["in_contact"], "an estimate is valid while the probe is out of contact"
            # signed: the estimate must be the OUTWARD normal (toward the probe), as is the truth
            normal_dot.append(float(est["normal"] @ info["surface_normal"]))
            kappa.append(est["stiffness"] / info["stiffness"])
    assert detected, "no event detected"
    for t, _ in detected:  # every detection lies within 30 ms after a true event
        assert any(0.0 <= t - te <= 0.03 for te, _ in true_events), (detected, true_events)
    first_contact = min(te for te, k in true_events if k == "contact")
    last_separation = max(te for te, k in true_events if k == "separation")
    assert any(0.0 <= t - first_contact <= 0.03 and k == "contact" for t, k in detected)
    assert any(0.0 <= t - last_separation <= 0.03 for t, _ in detected)
    assert len(normal_dot) > 40
    assert np.median(normal_dot) > np.cos(np.radians(2.0))
    # every valid estimate points outward; transients after touchdown stay within ≈ 10°
    assert min(normal_dot) > np.cos(np.radians(15.0))
    assert np.median(kappa) == pytest.approx(1.0, abs=0.1)


def test_dimension_mismatch_raises() -> None:
    env = SurfacePerception(SlidingProbeEnv(), dim=3)
    with pytest.raises(ValueError, match="axes"):
        env.reset(seed=0)
