"""impenv-train: saved policies act exactly as the live model did; every bad input exits 2 first."""

import inspect
import json

import gymnasium as gym
import numpy as np
import pytest
import stable_baselines3
import torch
from safetensors.numpy import load_file as load_arrays
from safetensors.torch import load_model
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import ActorCriticPolicy

import impenv  # noqa: F401
from agents import evaluate, model_io, train
from agents.policies import PolicyError, build_policy, source_digest

ENV_ID = "impenv/AdmittanceHandle-v0"
PROBES = np.random.default_rng(0).uniform(-1, 1, (32, 6)).astype(np.float32) * np.array(
    [0.1, 0.1, 0.2, 0.2, 5.0, 5.0], dtype=np.float32
)


class LiveActions(BaseCallback):
    """Records, at every step, the live model's action on PROBES through the live statistics."""

    def __init__(self):
        super().__init__()
        self.actions, self.counts = {}, {}

    def _record(self, key):
        venv = self.model.get_vec_normalize_env()
        obs = venv.normalize_obs(PROBES)
        self.actions[key] = self.model.predict(obs, deterministic=True)[0]
        self.counts[key] = float(venv.obs_rms.count)

    def _on_step(self):
        self._record(self.num_timesteps)
        return True

    def _on_training_end(self):
        self._record("final")  # after the last update: same step count as the last checkpoint


def _by_hand(directory):
    """A policy built from the files without agents.model_io/policies: independent loader."""
    cfg = json.loads((directory / "policy.json").read_text())
    assert cfg["algo"] == "ppo" and cfg["policy_class"] == "MlpPolicy"
    env = gym.make(ENV_ID)
    policy = ActorCriticPolicy(
        env.observation_space,
        env.action_space,
        lambda _: 0.0,
        net_arch=cfg["policy_kwargs"]["net_arch"],
        log_std_init=cfg["policy_kwargs"]["log_std_init"],
        activation_fn=torch.nn.Tanh,
    )
    load_model(policy, str(directory / "policy.safetensors"))
    s = load_arrays(str(directory / "vecnormalize.safetensors"))
    eps, clip = cfg["normalization"]["epsilon"], cfg["normalization"]["clip_obs"]

    class Hand:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            z = np.clip((np.asarray(obs, np.float32) - s["obs_mean"]) / np.sqrt(s["obs_var"] + eps),
                        -clip, clip).astype(np.float32)  # fmt: skip
            return policy.predict(z, deterministic=True)

    return Hand(), s


def _effort(policy, env):
    ep = evaluate.run_episode(env, policy, seed=5, max_steps=120)
    return evaluate.episode_metrics(ep, env)["human_effort"]


@pytest.mark.slow
def test_checkpoint_best_and_final_act_as_saved_and_score_like_by_hand(tmp_path):
    out = tmp_path / "run"
    live = LiveActions()
    digest_before = source_digest()
    final = train.train(
        ENV_ID,
        "ppo",
        768,
        out,
        seed=1,
        n_envs=2,
        env_kwargs={"human": "impedance"},
        hyperparams={"n_steps": 128, "batch_size": 64, "n_epochs": 2},
        eval_freq=256,
        eval_episodes=1,
        checkpoint_freq=256,
        max_episode_steps=100,
        progress_bar=False,
        callback=live,
    )
    assert final == out / "model"
    # no pickles anywhere: JSON, safetensors, npz and TensorBoard events only
    suffixes = {p.suffix for p in out.rglob("*") if p.is_file()}
    assert suffixes <= {".json", ".safetensors", ".npz", ""} | {
        p.suffix for p in (out / "tb").rglob("*") if p.is_file()
    }
    assert not list(out.rglob("*.pkl")) and not list(out.rglob("*.zip"))
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["completed"] and cfg["trained_timesteps"] >= 768
    # the digest of the source at the start (the repository may be edited while it trains)
    assert cfg["source_digest"] in (digest_before, source_digest())
    assert cfg["hyperparams"]["n_steps"] == 128

    checkpoints = sorted(out.glob("checkpoints/step_*"), key=lambda p: int(p.name[5:]))
    assert [int(p.name[5:]) for p in checkpoints] == [256, 512, 768]
    dirs = [*checkpoints, out / "best", out / "model"]
    for d in dirs:
        n = (
            "final"
            if d.name == "model"
            else json.loads((d / "policy.json").read_text())["num_timesteps"]
        )
        policy, env = build_policy(f"sb3:{d}", gym.make(ENV_ID, human="impedance"))
        got, _ = policy.predict(PROBES)
        np.testing.assert_array_equal(got, live.actions[n], err_msg=str(d))
        # its own statistics: the observation count of that moment, not the final one
        assert policy.obs_normalizer.obs_count == live.counts[n]
        hand, _ = _by_hand(d)
        assert _effort(policy, env) == _effort(hand, gym.make(ENV_ID, human="impedance"))
    first = build_policy(f"sb3:{checkpoints[0]}", gym.make(ENV_ID))[0].obs_normalizer
    last = build_policy(f"sb3:{out}", gym.make(ENV_ID))[0].obs_normalizer
    assert first.obs_count < last.obs_count and not np.allclose(first.obs_mean, last.obs_mean)

    # the pitfall of issue 10: the checkpoint's weights with the final statistics act otherwise
    policy, _ = build_policy(f"sb3:{checkpoints[0]}", gym.make(ENV_ID))
    wrong = policy.model.predict(last.normalize_obs(PROBES), deterministic=True)[0]
    assert not np.allclose(wrong, live.actions[256])

    # the source digest guards against scoring on other observations
    mcfg = json.loads((out / "model" / "policy.json").read_text())
    mcfg["training"]["source_digest"] = "0" * 64
    (out / "model" / "policy.json").write_text(json.dumps(mcfg))
    with pytest.warns(UserWarning, match="source changed"):
        build_policy(f"sb3:{out}", gym.make(ENV_ID))


@pytest.mark.slow
def test_cli_trains_a_wrapped_sac_and_eval_scores_it(tmp_path, capsys):
    out = tmp_path / "wrapped"
    rc = train.main(
        [
            "--wrappers", "intention", "--algo", "sac", "--timesteps", "300", "--n-envs", "1",
            "--max-episode-steps", "100", "--eval-freq", "300", "--eval-episodes", "1",
            "--hyperparams", '{"learning_starts": 100, "buffer_size": 1000}',
            "--out", str(out), "--no-progress",
        ]
    )  # fmt: skip
    assert rc == 0
    cfg = json.loads((out / "config.json").read_text())
    assert [w["name"] for w in cfg["wrappers"]] == ["intention"]
    layout = json.loads((out / "model" / "policy.json").read_text())["training"]
    assert [b[0] for b in layout["observation_layout"]][-4:] == [
        "intention_error", "intention_std", "force_prediction", "force_prediction_std"
    ]  # fmt: skip
    _policy, env = build_policy(f"sb3:{out}", gym.make(ENV_ID))
    assert env.observation_space.shape == (14,)
    capsys.readouterr()
    rc = evaluate.main(
        ["--policy", f"sb3:{out}", "--max-steps", "30", "--out", str(tmp_path / "e")]
    )
    assert rc == 0
    summary = json.loads((tmp_path / "e" / "metrics.json").read_text())["summary"]
    assert np.isfinite(summary["human_effort"])


def _bad_inputs(tmp_path):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    return [
        (["--out", str(a_file)], "is a file"),
        (["--out", str(a_file / "sub")], "is a file"),
        (["--hyperparams", '{"learning_rate": "fast"}'], "learning_rate must be a number"),
        (["--hyperparams", '{"learning_rate": -1}'], "learning_rate must be a number > 0.0"),
        (["--hyperparams", '{"n_step": 5}'], "unknown ppo key(s) ['n_step']"),
        (["--hyperparams", '{"batch_size": 1}'], "batch_size must be an integer >= 2"),
        (["--hyperparams", '{"batch_size": 3.5}'], "batch_size must be an integer"),
        (["--hyperparams", '{"policy_kwargs": {"activation_fn": "os.system"}}'], "one of"),
        (["--hyperparams", '{"policy_kwargs": {"net_arch": "big"}}'], "list of layer sizes"),
        (["--hyperparams", "[1]"], "must be a JSON object"),
        (["--algo", "sac", "--hyperparams", '{"ent_coef": "lots"}'], "ent_coef must be"),
        (["--env", "CartPole-v1"], "not an impenv environment"),
        (["--env", "impenv/Nope-v0"], "Nope"),
        (["--env-kwargs", '{"human": "robot"}'], "human"),
        (["--algo", "dqn"], "invalid choice"),
        (["--vector", "warp"], "invalid choice"),
        (["--timesteps", "0"], "timesteps must be an integer >= 1"),
        (["--timesteps", "many"], "invalid int value"),
        (["--seed", "-1"], "seed must be an integer in [0, 2**32)"),
        (["--n-envs", "0"], "n_envs must be an integer >= 1"),
        (["--n-envs", "100000"], "n_envs must be <= 256"),
        (["--eval-episodes", "0"], "eval_episodes must be an integer >= 1"),
        (["--max-episode-steps", "0"], "max_episode_steps must be >= 1"),
        *(
            (["--time-budget", v], "time_budget must be a finite number of seconds > 0")
            for v in ("0", "-5", "nan", "inf")
        ),
        (["--time-budget", "soon"], "invalid float value"),
        (["--wrappers", "magic"], "unknown or unused wrapper"),
        (["--wrapper-kwargs", "{bad"], "not valid JSON"),
        (["--wrappers", "intention", "--wrapper-kwargs", '{"intention": {"stride": 0}}'], "stride"),
    ]


def test_every_bad_input_exits_2_with_one_line_before_any_work(tmp_path, capsys):
    for args, message in _bad_inputs(tmp_path):
        out = tmp_path / "never"
        argv = [*args] if "--out" in args else [*args, "--out", str(out)]
        rc = train.main([*argv, "--no-progress"])
        err = capsys.readouterr().err.strip()
        assert rc == 2, (args, err)
        assert err.startswith("impenv-train: error:") and message in err, (args, err)
        assert len(err.splitlines()) == 1 and "Traceback" not in err, (args, err)
        assert not out.exists(), args  # nothing was created: the checks come first


def test_unwritable_out_is_refused(tmp_path, monkeypatch, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    monkeypatch.setattr(train.os, "access", lambda path, mode: str(path) != str(ro))
    assert train.main(["--out", str(ro / "run"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "not writable" in err and "choose another path" in err


def test_help_documents_every_option_its_default_and_the_output_layout():
    parser = train.build_parser()
    text = parser.format_help()
    formatter = parser._get_formatter()
    for action in parser._actions:
        if action.dest == "help":
            continue
        assert action.help, action.dest
        assert "(default: " in formatter._expand_help(action), action.dest
    for option in ("--env", "--algo", "--timesteps", "--seed", "--n-envs", "--out", "--vector"):
        assert option in text
    for item in ("config.json", "policy.safetensors", "vecnormalize.safetensors", "best/",
                 "checkpoints/step_<N>/", "evaluations.npz", "tb/", "sb3:DIR"):  # fmt: skip
        assert item in text, item


def test_hyperparameter_schema_covers_the_defaults_and_sb3_accepts_them():
    for algo in train.ALGOS:
        assert train.check_hyperparams(algo, None) == train.DEFAULT_HYPERPARAMS[algo]
        accepted = inspect.signature(getattr(stable_baselines3, algo.upper())).parameters
        assert set(train.HYPERPARAM_SCHEMA[algo]) <= set(accepted)


def test_sb3_legacy_zip_needs_trust_and_its_statistics(tmp_path):
    (tmp_path / "model.zip").write_bytes(b"not a model")
    (tmp_path / "config.json").write_text(json.dumps({"algo": "ppo", "normalize": True}))
    with pytest.raises(PolicyError, match="trust_pickle=True"):
        build_policy(f"sb3:{tmp_path}", gym.make(ENV_ID))
    with pytest.raises(PolicyError, match="model file not found"):
        build_policy(f"sb3:{tmp_path / 'nothing'}", gym.make(ENV_ID))


def test_batched_vector_checks_its_env_before_any_work(tmp_path, capsys):
    args = ["--vector", "batched", "--env", "impenv/SlidingProbe-v0", "--out", str(tmp_path / "x")]
    assert train.main([*args, "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("impenv-train: error:") and len(err.splitlines()) == 1
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_batched_vector_trains_and_saves(tmp_path):
    out = tmp_path / "batched"
    train.train(
        ENV_ID,
        "ppo",
        256,
        out,
        n_envs=4,
        hyperparams={"n_steps": 64, "batch_size": 64, "n_epochs": 1},
        eval_freq=256,
        eval_episodes=1,
        max_episode_steps=50,
        progress_bar=False,
        vector="batched",
        wrappers=[{"name": "intention", "kwargs": {}}],
    )
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["vector"] == "batched" and cfg["trained_timesteps"] >= 256
    # trained on the batched wrapper, scored on the single-env HumanIntention: same layout
    policy, env = build_policy(f"sb3:{out}", gym.make(ENV_ID))
    assert env.observation_space.shape == (14,)
    assert env.action_space.contains(policy.predict(env.reset(seed=0)[0])[0])
    assert model_io.read_policy_config(out / "model")["num_timesteps"] >= 256


class _TickingBudget(train.TimeBudgetCallback):
    """The budget callback on a fake clock that advances 1 s per reading."""

    def __init__(self, seconds):
        ticks = iter(range(10**9))
        super().__init__(seconds, clock=lambda: float(next(ticks)))


def test_time_budget_stops_training_saves_the_model_and_records_steps(tmp_path, monkeypatch):
    monkeypatch.setattr(train, "TimeBudgetCallback", _TickingBudget)
    common = ["--n-envs", "1", "--no-progress", "--eval-freq", "100000", "--checkpoint-freq",
              "100000", "--max-episode-steps", "50", "--hyperparams",
              '{"n_steps": 16, "batch_size": 16, "n_epochs": 1}']  # fmt: skip
    # clock 0 at the start, 1 s per step: the 7th step reads 7 s >= 7 s and stops learn
    out = tmp_path / "budget"
    assert (
        train.main([*common, "--timesteps", "100000", "--time-budget", "7", "--out", str(out)]) == 0
    )
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["trained_timesteps"] == 7 and cfg["timesteps"] == 100000
    assert cfg["stopped_by"] == "time_budget" and cfg["completed"] is True
    assert cfg["time_budget_s"] == 7.0 and cfg["wall_time_s"] >= 0
    assert model_io.read_policy_config(out / "model")["num_timesteps"] == 7
    policy, env = build_policy(f"sb3:{out}", gym.make(ENV_ID))  # the final model is usable
    assert env.action_space.contains(policy.predict(env.reset(seed=0)[0])[0])
    # a budget larger than the run: the step count ends it, the budget is only recorded
    out = tmp_path / "steps"
    assert (
        train.main([*common, "--timesteps", "32", "--time-budget", "1000", "--out", str(out)]) == 0
    )
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["trained_timesteps"] == 32 and cfg["stopped_by"] == "timesteps"
    assert cfg["time_budget_s"] == 1000.0


def test_time_budget_on_the_real_clock_ends_a_run_too_long_to_finish(tmp_path):
    out = tmp_path / "real"
    train.train(ENV_ID, "ppo", 10**7, out, n_envs=1, eval_freq=10**6, checkpoint_freq=10**6,
                hyperparams={"n_steps": 64, "batch_size": 64, "n_epochs": 1},
                progress_bar=False, time_budget=1.5)  # fmt: skip
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["stopped_by"] == "time_budget" and 0 < cfg["trained_timesteps"] < 10**7
    assert cfg["wall_time_s"] >= 1.5
    with pytest.raises(ValueError, match="time_budget must be"):
        train.TimeBudgetCallback(float("nan"))
