"""rl-zoo3 both ways: the hyperparameter files mirror impenv-train, zoo scripts run on impenv ids,
and a zoo-trained model is scored with the project's metrics (only when its pickles are trusted)."""

import ast
import os
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import stable_baselines3 as sb3
import yaml
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

import impenv  # noqa: F401
from agents import evaluate, train, zoo
from agents.policies import WRAPPERS, PolicyError, build_policy

ROOT = Path(__file__).resolve().parents[2]
ZOO_ONLY = {"n_envs", "n_timesteps", "policy", "normalize", "env_wrapper"}
ENV_OF_WRAPPER = {"intention": "impenv/AdmittanceHandle-v0", "perception": "impenv/SurfaceForce-v0"}


def _dict_call(text: str) -> dict:
    """The zoo's ``"dict(net_arch=[64, 64], ...)"`` policy_kwargs, parsed without eval."""
    call = ast.parse(text, mode="eval").body
    assert isinstance(call, ast.Call) and call.func.id == "dict" and not call.args
    return {kw.arg: ast.literal_eval(kw.value) for kw in call.keywords}


@pytest.mark.parametrize("algo", train.ALGOS)
@pytest.mark.parametrize("wrapper", [None, *sorted(WRAPPERS)])
def test_hyperparameter_files_mirror_the_train_defaults(algo, wrapper):
    path = zoo.hyperparams_file(algo, wrapper)
    entries = yaml.safe_load(path.read_text())
    envs = sorted(entries) if wrapper is None else [ENV_OF_WRAPPER[wrapper]]
    assert sorted(entries) == envs
    for env_id in envs:
        entry = dict(entries[env_id])
        assert entry["n_envs"] == train.DEFAULT_N_ENVS
        assert entry["n_timesteps"] == train.DEFAULT_TIMESTEPS
        assert entry["policy"] == "MlpPolicy" and entry["normalize"] is True
        wrappers = zoo.zoo_wrappers(entry.get("env_wrapper"))
        assert [w["name"] for w in wrappers] == ([] if wrapper is None else [wrapper])
        params = {k: v for k, v in entry.items() if k not in ZOO_ONLY}
        params["policy_kwargs"] = _dict_call(params["policy_kwargs"])
        assert params == train.DEFAULT_HYPERPARAMS[algo], path.name


def test_zoo_front_rejects_unknown_commands(capsys):
    assert zoo.main(["fly"]) == 2
    assert "usage: python -m agents.zoo" in capsys.readouterr().err


def test_zoo_wrapper_entries_are_restricted_to_impenv_wrappers():
    assert zoo.zoo_wrappers(
        [{"impenv.wrappers.human_intention.HumanIntention": {"stride": 2}}]
    ) == [{"name": "intention", "kwargs": {"stride": 2}}]
    with pytest.raises(PolicyError, match="not an impenv wrapper"):
        zoo.zoo_wrappers("os.system")


def _run(args, cwd, timeout=300):
    env = {**os.environ, "SDL_VIDEODRIVER": "dummy", "MPLBACKEND": "Agg"}
    out = subprocess.run(
        [sys.executable, *args], capture_output=True, text=True, timeout=timeout, cwd=cwd, env=env
    )
    assert out.returncode == 0, (args, out.stdout[-1500:], out.stderr[-3000:])
    return out


@pytest.mark.slow
def test_zoo_trains_enjoys_records_and_is_scored(tmp_path):
    env_id, name = "impenv/AdmittanceHandle-v0", "impenv-AdmittanceHandle-v0"
    conf = zoo.hyperparams_file("ppo", "intention")
    _run(
        ["-m", "agents.zoo", "train", "--algo", "ppo", "--env", env_id, "--conf-file", str(conf),
         "-n", "256", "--eval-freq", "-1", "--save-freq", "128", "-f", "logs", "--seed", "0",
         "--hyperparams", "n_steps:64", "batch_size:64", "n_epochs:2"],
        tmp_path,
    )  # fmt: skip
    run = tmp_path / "logs" / "ppo" / f"{name}_1"
    assert (run / f"{name}.zip").is_file() and (run / name / "vecnormalize.pkl").is_file()

    # scored with the project's metrics, only when trusted
    with pytest.raises(PolicyError, match=r"pickle.*trust_pickle=True"):
        build_policy(f"zoo:{run}", gym.make(env_id))
    policy, env = build_policy(f"zoo:{run}", gym.make(env_id), trust_pickle=True)
    assert env.observation_space.shape == (14,)  # the zoo's env_wrapper: HumanIntention
    ep = evaluate.run_episode(env, policy, seed=2, max_steps=60)
    metrics = evaluate.episode_metrics(ep, env)
    assert np.isfinite(metrics["human_effort"]) and metrics["human_effort"] > 0

    # it acts as SB3's own loaders (model + VecNormalize) make the zoo model act
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = sb3.PPO.load(run / f"{name}.zip", device="cpu")
    venv = VecNormalize.load(str(run / name / "vecnormalize.pkl"), DummyVecEnv([lambda: env]))
    venv.training = False
    obs = np.array(ep.obs[:20], dtype=np.float32)
    want, _ = model.predict(venv.normalize_obs(obs), deterministic=True)
    np.testing.assert_array_equal(policy.predict(obs)[0], want)

    # a checkpoint has no statistics of its own in the zoo: refused, with the reason
    with pytest.raises(PolicyError, match="only the final model's statistics"):
        build_policy(f"zoo:{run / 'rl_model_128_steps.zip'}", gym.make(env_id), trust_pickle=True)

    # the zoo's own enjoy (with --gym-packages) and record_video through the front
    _run(
        ["-m", "rl_zoo3.enjoy", "--algo", "ppo", "--env", env_id, "--gym-packages", "impenv",
         "-f", "logs", "--exp-id", "1", "-n", "20", "--no-render"],
        tmp_path,
    )  # fmt: skip
    _run(
        ["-m", "agents.zoo", "record_video", "--algo", "ppo", "--env", env_id, "-f", "logs",
         "--exp-id", "1", "-n", "20", "-o", "videos"],
        tmp_path,
    )  # fmt: skip
    assert list((tmp_path / "videos").glob("*.mp4"))
