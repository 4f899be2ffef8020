"""Safe model files: exact round trips, SB3's normalisation, and pickles refused unless trusted."""

import base64
import json
import pickle
import warnings
import zipfile

import gymnasium as gym
import numpy as np
import pytest
import stable_baselines3 as sb3
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

import impenv  # noqa: F401
from agents import model_io
from agents.policies import PolicyError, build_policy, layout_to_json
from impenv.contracts import observation_layout

ENV_ID = "impenv/AdmittanceHandle-v0"


def _model(algo: str, env: gym.Env):
    kwargs = {"n_steps": 64, "batch_size": 32} if algo == "ppo" else {"buffer_size": 100}
    policy_kwargs = {"net_arch": [16, 16]}
    if algo == "ppo":
        policy_kwargs["activation_fn"] = model_io.resolve_policy_kwargs({"activation_fn": "ReLU"})[
            "activation_fn"
        ]
    return getattr(sb3, algo.upper())(
        "MlpPolicy", env, seed=3, device="cpu", policy_kwargs=policy_kwargs, **kwargs
    )


def _meta(env: gym.Env, normalize: bool) -> dict:
    layout = layout_to_json(observation_layout(env))
    return {"env_id": ENV_ID, "wrappers": [], "normalize": normalize, "observation_layout": layout}


def _vecnormalize(env_fn, n_steps: int = 300) -> VecNormalize:
    """A VecNormalize whose statistics moved away from the defaults (random actions)."""
    venv = VecNormalize(DummyVecEnv([env_fn]), gamma=0.98, clip_obs=3.0)
    venv.seed(0)
    venv.reset()
    rng = np.random.default_rng(0)
    for _ in range(n_steps):
        venv.step(rng.uniform(-1, 1, (1, 2)).astype(np.float32))
    return venv


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_policy_round_trip_acts_exactly_like_the_model(algo, tmp_path):
    env = gym.make(ENV_ID)
    model = _model(algo, env)
    model_io.save_policy_dir(model, tmp_path / "p", algo, None, _meta(env, False))
    loaded = model_io.load_policy_dir(tmp_path / "p")
    assert loaded.stats is None
    obs = np.random.default_rng(1).uniform(-1, 1, (64, 6)).astype(np.float32)
    want, _ = model.predict(obs, deterministic=True)
    got, _ = loaded.policy.predict(obs, deterministic=True)
    np.testing.assert_array_equal(got, want)
    # the files are JSON and safetensors only
    names = sorted(p.name for p in (tmp_path / "p").iterdir())
    assert names == [model_io.POLICY_JSON, model_io.WEIGHTS]
    with (tmp_path / "p" / model_io.WEIGHTS).open("rb") as fh:
        header_len = int.from_bytes(fh.read(8), "little")
        json.loads(fh.read(header_len))  # safetensors: a JSON header, then raw tensor bytes


def test_statistics_normalise_like_sb3_vecnormalize(tmp_path):
    venv = _vecnormalize(lambda: gym.make(ENV_ID))
    stats = model_io.NormalizationStats.from_vecnormalize(venv)
    assert stats.obs_count > 300 and np.all(stats.obs_var > 0)
    # wide observations so that the clip at +-3 is exercised
    obs = np.random.default_rng(2).normal(0, 3, (200, 6)).astype(np.float32) * np.sqrt(
        stats.obs_var
    ).astype(np.float32) + stats.obs_mean.astype(np.float32)
    venv.training = False
    want = venv.normalize_obs(obs)
    assert np.any(np.abs(want) == 3.0)
    np.testing.assert_array_equal(stats.normalize_obs(obs), want)
    stats.save(tmp_path / "s.safetensors")
    back = model_io.NormalizationStats.load(tmp_path / "s.safetensors", stats.settings())
    for name in model_io.NormalizationStats.ARRAYS + model_io.NormalizationStats.SETTINGS:
        np.testing.assert_array_equal(getattr(back, name), getattr(stats, name))


def test_sb3_spec_uses_the_saved_statistics(tmp_path):
    env = gym.make(ENV_ID)
    model = _model("ppo", env)
    venv = _vecnormalize(lambda: gym.make(ENV_ID))
    model_io.save_policy_dir(model, tmp_path / "p", "ppo", venv, _meta(env, True))
    policy, wrapped = build_policy(f"sb3:{tmp_path / 'p'}", gym.make(ENV_ID))
    obs, _ = wrapped.reset(seed=0)
    venv.training = False
    want, _ = model.predict(venv.normalize_obs(obs[None]), deterministic=True)
    got, _ = policy.predict(obs)
    np.testing.assert_array_equal(got, want[0])
    raw, _ = model.predict(obs[None], deterministic=True)
    assert not np.allclose(raw[0], want[0])  # the statistics matter: a loader ignoring them fails

    # trained with normalisation, statistics missing: refused
    (tmp_path / "p" / model_io.STATS).unlink()
    with pytest.raises(PolicyError, match=r"normalisation.*statistics are missing"):
        build_policy(f"sb3:{tmp_path / 'p'}", gym.make(ENV_ID))


def test_layout_mismatch_is_refused(tmp_path):
    env = gym.make(ENV_ID)
    meta = _meta(env, False)
    meta["observation_layout"] = [["velocity", 2], ["position", 2], ["force", 2]]
    model_io.save_policy_dir(_model("ppo", env), tmp_path / "p", "ppo", None, meta)
    with pytest.raises(PolicyError, match="observation layout"):
        build_policy(f"sb3:{tmp_path / 'p'}", gym.make(ENV_ID))


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        ("activation_fn", "os.system", "activation_fn must be one of"),
        ("features_extractor_class", "builtins.eval", "FlattenExtractor"),
        ("net_arch", {"py/object": "os.system"}, None),
    ],
)
def test_policy_json_cannot_name_code(key, value, message, tmp_path):
    env = gym.make(ENV_ID)
    model_io.save_policy_dir(_model("ppo", env), tmp_path / "p", "ppo", None, _meta(env, False))
    path = tmp_path / "p" / model_io.POLICY_JSON
    cfg = json.loads(path.read_text())
    cfg["policy_kwargs"][key] = value
    path.write_text(json.dumps(cfg))
    with pytest.raises(PolicyError, match=message):
        build_policy(f"sb3:{tmp_path / 'p'}", gym.make(ENV_ID))


class _Payload:
    """Unpickling this writes a marker file: what a malicious model would do."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        code = f"with open({self.marker!r}, 'w') as f: f.write('executed')"
        return (exec, (code,))


def _malicious_zip(path, marker):
    """An SB3-style zip whose ``data`` entry holds a cloudpickled callable (SB3's format)."""
    blob = base64.b64encode(pickle.dumps(_Payload(marker))).decode()
    data = {
        "policy_class": {
            ":type:": "<class 'abc.ABCMeta'>",
            ":serialized:": blob,
            "__module__": "stable_baselines3.common.policies",
        },
        "lr_schedule": {":type:": "<class 'function'>", ":serialized:": blob},
    }
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("data", json.dumps(data))
        zf.writestr("_stable_baselines3_version", "2.9.2")
    return path


def test_malicious_zip_is_refused_and_never_executed(tmp_path):
    marker = tmp_path / "marker.txt"
    run = tmp_path / "run"
    run.mkdir()
    _malicious_zip(run / "model.zip", marker)
    (run / "config.json").write_text(json.dumps({"algo": "ppo", "normalize": True}))
    (run / "vecnormalize.pkl").write_bytes(pickle.dumps(_Payload(marker)))
    for spec in (f"sb3:{run}", f"sb3:{run / 'model.zip'}", f"sb3:{run / 'model'}"):
        with pytest.raises(PolicyError, match=r"pickle.*trust_pickle=True.*--trust-pickle"):
            build_policy(spec, gym.make(ENV_ID))
    with pytest.raises(model_io.PickleRefused, match="pickle"):
        model_io.load_vecnormalize_pkl(run / "vecnormalize.pkl")
    assert not marker.exists()

    # the payload is live: loading it as trusted runs it (so the refusal above is what saved us)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # SB3 warns about entries it cannot rebuild
        try:
            model_io.load_sb3_zip(run / "model.zip", "ppo", trust_pickle=True)
        except Exception:  # the fake zip has no weights; only the marker matters
            pass
    assert marker.read_text() == "executed"


def test_a_safe_directory_ignores_a_planted_pickle(tmp_path):
    marker = tmp_path / "marker.txt"
    env = gym.make(ENV_ID)
    model_io.save_policy_dir(_model("ppo", env), tmp_path / "p", "ppo", None, _meta(env, False))
    (tmp_path / "p" / "vecnormalize.pkl").write_bytes(pickle.dumps(_Payload(marker)))
    _malicious_zip(tmp_path / "p" / "model.zip", marker)
    build_policy(f"sb3:{tmp_path / 'p'}", gym.make(ENV_ID))
    assert not marker.exists()


def test_convert_rewrites_a_trusted_zip_in_the_safe_format(tmp_path):
    env = gym.make(ENV_ID)
    model = _model("ppo", env)
    model.save(tmp_path / "m.zip")
    venv = _vecnormalize(lambda: gym.make(ENV_ID))
    venv.save(str(tmp_path / "vn.pkl"))
    assert model_io.main(["convert", str(tmp_path / "m.zip"), str(tmp_path / "out")]) == 2
    rc = model_io.main(
        ["convert", str(tmp_path / "m.zip"), str(tmp_path / "out"), "--algo", "ppo",
         "--vecnormalize", str(tmp_path / "vn.pkl"), "--trust-pickle"]
    )  # fmt: skip
    assert rc == 0
    loaded = model_io.load_policy_dir(tmp_path / "out")
    obs = np.random.default_rng(4).uniform(-1, 1, (16, 6)).astype(np.float32)
    venv.training = False
    want, _ = model.predict(venv.normalize_obs(obs), deterministic=True)
    got, _ = loaded.policy.predict(loaded.stats.normalize_obs(obs), deterministic=True)
    np.testing.assert_array_equal(got, want)
