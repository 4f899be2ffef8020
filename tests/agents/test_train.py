"""impenv-train: a short smoke run that saves, reloads and evaluates; bad input handling."""

import json

import gymnasium as gym
import numpy as np
import pytest

import impenv  # noqa: F401
from agents import evaluate, train
from agents.policies import PolicyError, build_policy, source_digest


@pytest.mark.slow
def test_train_save_reload_evaluate(tmp_path, capsys):
    out = tmp_path / "run"
    rc = train.main(
        [
            "--env",
            "impenv/AdmittanceHandle-v0",
            "--env-kwargs",
            '{"human": "impedance"}',
            "--algo",
            "ppo",
            "--timesteps",
            "2048",
            "--n-envs",
            "2",
            "--seed",
            "1",
            "--max-episode-steps",
            "200",
            "--eval-freq",
            "1024",
            "--eval-episodes",
            "1",
            "--checkpoint-freq",
            "1024",
            "--hyperparams",
            '{"n_steps": 512, "batch_size": 128}',
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    assert rc == 0
    for name in (
        "model.zip",
        "config.json",
        "vecnormalize.pkl",
        "best/best_model.zip",
        "eval/evaluations.npz",
    ):
        assert (out / name).is_file(), name
    assert list((out / "checkpoints").glob("model_*_steps.zip"))
    assert list((out / "tb").rglob("events.out.tfevents.*"))
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["algo"] == "ppo" and cfg["trained_timesteps"] >= 2048
    assert cfg["source_digest"] == source_digest()
    assert cfg["env_kwargs"] == {"human": "impedance"} and cfg["hyperparams"]["n_steps"] == 512

    # reload through the registry: same env stack, deterministic actions inside the space
    env = gym.make("impenv/AdmittanceHandle-v0", human="impedance")
    policy, env = build_policy(f"sb3:{out}", env)
    obs, _ = env.reset(seed=0)
    a1, _ = policy.predict(obs)
    a2, _ = policy.predict(obs)
    np.testing.assert_array_equal(a1, a2)
    assert env.action_space.contains(np.asarray(a1, dtype=np.float32))

    # a model trained on other impenv source (other observations) loads with a warning
    cfg["source_digest"] = "0" * 64
    (out / "config.json").write_text(json.dumps(cfg))
    with pytest.warns(UserWarning, match="source changed"):
        build_policy(f"sb3:{out}", gym.make("impenv/AdmittanceHandle-v0", human="impedance"))
    cfg["source_digest"] = source_digest()
    (out / "config.json").write_text(json.dumps(cfg))

    capsys.readouterr()
    rc = evaluate.main(
        [
            "--policy",
            f"sb3:{out / 'model.zip'}",
            "--max-steps",
            "50",
            "--env-kwargs",
            '{"human": "impedance"}',
            "--out",
            str(tmp_path / "ev"),
        ]
    )
    assert rc == 0
    summary = json.loads((tmp_path / "ev" / "metrics.json").read_text())["summary"]
    assert np.isfinite(summary["human_effort"]) and np.isfinite(summary["deviation"])


@pytest.mark.slow
def test_wrapped_training_records_the_wrapper(tmp_path):
    out = tmp_path / "wrapped"
    rc = train.main(
        [
            "--wrappers",
            "intention",
            "--algo",
            "sac",
            "--timesteps",
            "300",
            "--n-envs",
            "1",
            "--max-episode-steps",
            "100",
            "--eval-freq",
            "300",
            "--eval-episodes",
            "1",
            "--hyperparams",
            '{"learning_starts": 100, "buffer_size": 1000}',
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    assert rc == 0
    cfg = json.loads((out / "config.json").read_text())
    assert [w["name"] for w in cfg["wrappers"]] == ["intention"]
    _policy, env = build_policy(f"sb3:{out}", gym.make("impenv/AdmittanceHandle-v0"))
    assert env.observation_space.shape == (14,)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--env", "impenv/Nope-v0"], "Nope"),
        (["--wrappers", "magic"], "unknown or unused wrapper"),
        (["--wrapper-kwargs", "{bad"], "not valid JSON"),
        (["--timesteps", "0"], "timesteps must be >= 1"),
        (["--eval-episodes", "0"], "eval_episodes must be >= 1"),
        (["--max-episode-steps", "0"], "max_episode_steps must be >= 1"),
    ],
)
def test_bad_train_input_exits_with_one_line(args, message, capsys, tmp_path):
    assert train.main([*args, "--out", str(tmp_path / "x"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("impenv-train: error:") and message in err
    assert len(err.splitlines()) == 1


def test_sb3_model_without_config_is_rejected(tmp_path):
    (tmp_path / "model.zip").write_bytes(b"not a model")
    with pytest.raises(PolicyError, match=r"config\.json"):
        build_policy(f"sb3:{tmp_path}", gym.make("impenv/AdmittanceHandle-v0"))
