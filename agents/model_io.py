"""Safe model files: SB3 policies as safetensors + JSON, normalisation statistics as arrays.

A *policy directory* holds everything needed to rebuild and run a trained policy without
executing anything from the files:

=============================  ===============================================================
``policy.json``                format tag, algorithm, policy class alias and constructor
                               keyword arguments, observation/action spaces, observation
                               layout, env id/kwargs, wrappers, normalisation settings,
                               training step count
``policy.safetensors``         the SB3 policy's ``state_dict`` (tensors only)
``vecnormalize.safetensors``   ``VecNormalize`` statistics (only when trained normalised):
                               ``obs_mean``, ``obs_var``, ``obs_count``, ``ret_mean``,
                               ``ret_var``, ``ret_count``; the scalar settings (clip_obs,
                               clip_reward, epsilon, gamma, norm_obs, norm_reward) are in
                               ``policy.json``
=============================  ===============================================================

Loading (:func:`load_policy_dir`) reads JSON and safetensors only and rebuilds the policy from a
whitelist (algorithm -> SB3 policy alias, activation names -> torch classes); names outside the
whitelist are refused. SB3 ``.zip`` files (whose ``data`` entry may hold cloudpickle payloads)
and ``vecnormalize.pkl`` files are pickles: :func:`load_sb3_zip` and :func:`load_vecnormalize_pkl`
open them only with ``trust_pickle=True``.

``python -m agents.model_io convert SRC DST --trust-pickle`` rewrites a pickled SB3 model (and its
``vecnormalize.pkl``) in the safe format, once, for a file you trust.
"""

from __future__ import annotations

import argparse
import json
import math
import pickle
import sys
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

FORMAT = "impenv-policy/1"
POLICY_JSON = "policy.json"
WEIGHTS = "policy.safetensors"
STATS = "vecnormalize.safetensors"
ALGOS = ("ppo", "sac")

#: activation names accepted in ``policy_kwargs`` (JSON) -> ``torch.nn`` class names
ACTIVATIONS = ("Tanh", "ReLU", "ELU", "LeakyReLU", "SiLU", "GELU")
#: constructor arguments that are not needed (or not serialisable) for inference
_DROPPED = ("observation_space", "action_space", "lr_schedule", "optimizer_class")


class ModelFileError(ValueError):
    """A model file that cannot be loaded safely or is inconsistent."""


class PickleRefused(ModelFileError):
    """A pickled artefact was about to be read without ``trust_pickle=True``."""


def refuse_pickle(path: Path, what: str) -> PickleRefused:
    """The error for a pickled artefact opened without trust (the message says how to proceed)."""
    return PickleRefused(
        f"{path} is {what}, a pickle that can run code when loaded; refusing it. Load it only "
        "if you trust its source: build_policy(..., trust_pickle=True) / impenv-eval "
        "--trust-pickle, or convert it once with `python -m agents.model_io convert SRC DST "
        "--trust-pickle`"
    )


# ---------------------------------------------------------------------------------- JSON helpers
def _encode_floats(values: Any) -> Any:
    """Float array -> nested list with non-finite values as the strings "inf"/"-inf"/"nan"."""

    def enc(v: Any) -> Any:
        return [enc(x) for x in v] if isinstance(v, list) else (v if math.isfinite(v) else str(v))

    return enc(np.asarray(values, dtype=np.float64).tolist())


def _decode_floats(values: Any, dtype: str) -> np.ndarray:
    def conv(v: Any) -> Any:
        return [conv(x) for x in v] if isinstance(v, list) else float(v)

    return np.asarray(conv(values), dtype=dtype)


def space_to_json(space: spaces.Space) -> dict:
    """A ``Box`` as JSON (shape, dtype, low, high); other spaces are refused."""
    if not isinstance(space, spaces.Box):
        raise ModelFileError(f"only Box spaces can be saved, got {space!r}")
    return {
        "type": "Box",
        "shape": list(space.shape),
        "dtype": str(space.dtype),
        "low": _encode_floats(space.low),
        "high": _encode_floats(space.high),
    }


def space_from_json(data: Mapping[str, Any]) -> spaces.Box:
    """Inverse of :func:`space_to_json`."""
    if data.get("type") != "Box":
        raise ModelFileError(f"unsupported space type {data.get('type')!r} in {POLICY_JSON}")
    dtype = str(data["dtype"])
    if dtype not in ("float32", "float64"):
        raise ModelFileError(f"unsupported space dtype {dtype!r}")
    low, high = _decode_floats(data["low"], dtype), _decode_floats(data["high"], dtype)
    shape = tuple(int(s) for s in data["shape"])
    if low.shape != shape or high.shape != shape:
        raise ModelFileError(f"space bounds do not match its shape {shape}")
    return spaces.Box(low, high, shape=shape, dtype=dtype)


def _is_json_plain(value: Any) -> bool:
    if value is None or isinstance(value, bool | int | str):
        return True
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, list | tuple):
        return all(_is_json_plain(v) for v in value)
    if isinstance(value, dict):
        return all(isinstance(k, str) and _is_json_plain(v) for k, v in value.items())
    return False


# ------------------------------------------------------------------------- policy kwargs (JSON)
def resolve_policy_kwargs(kwargs: Mapping[str, Any]) -> dict:
    """JSON policy kwargs -> SB3 policy kwargs: ``activation_fn`` name -> ``torch.nn`` class.

    ``features_extractor_class`` may only be ``"FlattenExtractor"`` (the default); any other
    class-valued argument is refused, so that a file can never name code to import.
    """
    import torch.nn as nn
    from stable_baselines3.common.torch_layers import FlattenExtractor

    out = dict(kwargs)
    act = out.get("activation_fn")
    if act is not None:
        if not isinstance(act, str) or act not in ACTIVATIONS:
            raise ModelFileError(
                f"policy_kwargs.activation_fn must be one of {list(ACTIVATIONS)}, got {act!r}"
            )
        out["activation_fn"] = getattr(nn, act)
    fe = out.get("features_extractor_class")
    if fe is not None:
        if fe != "FlattenExtractor":
            raise ModelFileError(
                f"policy_kwargs.features_extractor_class must be 'FlattenExtractor', got {fe!r}"
            )
        out["features_extractor_class"] = FlattenExtractor
    bad = sorted(k for k, v in out.items() if k not in ("activation_fn", "features_extractor_class")
                 and not _is_json_plain(v))  # fmt: skip
    if bad:
        raise ModelFileError(f"policy_kwargs {bad} must be plain JSON values (numbers, lists, ...)")
    return out


def policy_kwargs_to_json(policy: Any) -> dict:
    """The constructor arguments of an SB3 policy as plain JSON (classes by whitelisted name)."""
    import torch.nn as nn
    from stable_baselines3.common.torch_layers import FlattenExtractor

    params = dict(policy._get_constructor_parameters())
    out: dict[str, Any] = {}
    for key, value in params.items():
        if key in _DROPPED:
            continue
        if key == "optimizer_kwargs":
            continue  # optimiser settings: training only
        if key == "activation_fn":
            name = value.__name__
            if name not in ACTIVATIONS or getattr(nn, name) is not value:
                raise ModelFileError(f"activation {value!r} cannot be saved safely")
            out[key] = name
        elif key == "features_extractor_class":
            if value is not FlattenExtractor:
                raise ModelFileError(f"features extractor {value!r} cannot be saved safely")
            out[key] = "FlattenExtractor"
        elif _is_json_plain(value):
            out[key] = list(value) if isinstance(value, tuple) else value
        else:
            raise ModelFileError(f"policy argument {key}={value!r} cannot be saved as JSON")
    return out


def policy_class(algo: str, alias: str) -> type:
    """The SB3 policy class for ``algo`` and a policy alias (e.g. ``"MlpPolicy"``)."""
    import stable_baselines3 as sb3

    if algo not in ALGOS:
        raise ModelFileError(f"algo must be one of {ALGOS}, got {algo!r}")
    aliases = getattr(sb3, algo.upper()).policy_aliases
    if alias not in aliases:
        raise ModelFileError(f"policy class {alias!r} unknown for {algo}; allowed {list(aliases)}")
    return aliases[alias]


# --------------------------------------------------------------------- normalisation statistics
@dataclass
class NormalizationStats:
    """``VecNormalize`` statistics and settings as arrays (SB3's semantics, test mode).

    Observations are normalised as ``clip((obs - obs_mean) / sqrt(obs_var + epsilon),
    -clip_obs, clip_obs)`` when ``norm_obs``; the return statistics are kept for completeness.
    """

    obs_mean: np.ndarray
    obs_var: np.ndarray
    obs_count: float
    ret_mean: np.ndarray
    ret_var: np.ndarray
    ret_count: float
    clip_obs: float
    clip_reward: float
    epsilon: float
    gamma: float
    norm_obs: bool
    norm_reward: bool

    SETTINGS = ("clip_obs", "clip_reward", "epsilon", "gamma", "norm_obs", "norm_reward")
    ARRAYS = ("obs_mean", "obs_var", "obs_count", "ret_mean", "ret_var", "ret_count")

    def __post_init__(self) -> None:
        self.obs_mean = np.asarray(self.obs_mean, dtype=np.float64)
        self.obs_var = np.asarray(self.obs_var, dtype=np.float64)
        self.ret_mean = np.asarray(self.ret_mean, dtype=np.float64)
        self.ret_var = np.asarray(self.ret_var, dtype=np.float64)
        if self.obs_mean.shape != self.obs_var.shape or self.obs_mean.ndim != 1:
            raise ModelFileError(
                f"obs_mean/obs_var must be equal 1-D shapes, got {self.obs_mean.shape} and "
                f"{self.obs_var.shape}"
            )
        arrays = (self.obs_mean, self.obs_var, self.ret_mean, self.ret_var)
        if not all(np.all(np.isfinite(a)) for a in arrays) or np.any(self.obs_var < 0):
            raise ModelFileError("normalisation statistics must be finite, variances >= 0")
        if not (self.epsilon > 0 and self.clip_obs > 0):
            raise ModelFileError("normalisation epsilon and clip_obs must be > 0")

    @classmethod
    def from_vecnormalize(cls, venv: Any) -> NormalizationStats:
        """Copy the statistics of an SB3 ``VecNormalize`` (Box observations)."""
        if isinstance(venv.obs_rms, dict):
            raise ModelFileError("dict observation spaces are not supported")
        return cls(
            obs_mean=np.array(venv.obs_rms.mean, dtype=np.float64),
            obs_var=np.array(venv.obs_rms.var, dtype=np.float64),
            obs_count=float(venv.obs_rms.count),
            ret_mean=np.array(venv.ret_rms.mean, dtype=np.float64),
            ret_var=np.array(venv.ret_rms.var, dtype=np.float64),
            ret_count=float(venv.ret_rms.count),
            clip_obs=float(venv.clip_obs),
            clip_reward=float(venv.clip_reward),
            epsilon=float(venv.epsilon),
            gamma=float(venv.gamma),
            norm_obs=bool(venv.norm_obs),
            norm_reward=bool(venv.norm_reward),
        )

    def normalize_obs(self, obs: np.ndarray) -> np.ndarray:
        """Normalised observations (float32), as ``VecNormalize.normalize_obs`` in test mode."""
        obs = np.asarray(obs)
        if not self.norm_obs:
            return obs.astype(np.float32)
        if obs.shape[-1] != self.obs_mean.shape[0]:
            raise ValueError(
                f"observation has {obs.shape[-1]} entries, the statistics {self.obs_mean.shape[0]}"
            )
        z = (obs - self.obs_mean) / np.sqrt(self.obs_var + self.epsilon)
        return np.clip(z, -self.clip_obs, self.clip_obs).astype(np.float32)

    def settings(self) -> dict:
        return {k: getattr(self, k) for k in self.SETTINGS}

    def save(self, path: Path) -> None:
        """Arrays to ``path`` (safetensors); the settings go to the caller's JSON."""
        from safetensors.numpy import save_file

        arrays = {k: np.ascontiguousarray(np.asarray(getattr(self, k), np.float64))
                  for k in self.ARRAYS}  # fmt: skip
        save_file(arrays, str(path), metadata={"format": FORMAT})

    @classmethod
    def load(cls, path: Path, settings: Mapping[str, Any]) -> NormalizationStats:
        """Read ``path`` (safetensors) with the JSON ``settings``."""
        from safetensors.numpy import load_file

        try:
            arrays = load_file(str(path))
        except Exception as exc:  # safetensors raises its own error types
            raise ModelFileError(f"cannot read normalisation statistics {path}: {exc}") from None
        missing = sorted(set(cls.ARRAYS) - set(arrays))
        if missing:
            raise ModelFileError(f"{path} lacks the arrays {missing}")
        unknown = sorted(set(cls.SETTINGS) - set(settings))
        if unknown:
            raise ModelFileError(f"normalisation settings {unknown} missing in {POLICY_JSON}")
        return cls(
            obs_mean=arrays["obs_mean"],
            obs_var=arrays["obs_var"],
            obs_count=_scalar(arrays["obs_count"], "obs_count"),
            ret_mean=arrays["ret_mean"],
            ret_var=arrays["ret_var"],
            ret_count=_scalar(arrays["ret_count"], "ret_count"),
            clip_obs=float(settings["clip_obs"]),
            clip_reward=float(settings["clip_reward"]),
            epsilon=float(settings["epsilon"]),
            gamma=float(settings["gamma"]),
            norm_obs=bool(settings["norm_obs"]),
            norm_reward=bool(settings["norm_reward"]),
        )


def _scalar(arr: np.ndarray, name: str) -> float:
    """A one-element array as a float (safetensors stores scalars as shape (1,) or ())."""
    arr = np.asarray(arr, dtype=np.float64)
    if arr.size != 1:
        raise ModelFileError(f"{name} must hold one value, got shape {arr.shape}")
    return float(arr.reshape(-1)[0])


# ------------------------------------------------------------------------------ save / load
@dataclass
class LoadedPolicy:
    """A rebuilt SB3 policy (``predict`` like a model), its statistics and its saved config."""

    policy: Any  # stable_baselines3.common.policies.BasePolicy
    stats: NormalizationStats | None
    config: dict


def save_policy_dir(
    model: Any,
    directory: Path,
    algo: str,
    normalization: Any = None,
    meta: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``model``'s policy (and the ``VecNormalize`` ``normalization``, if given) to
    ``directory`` in the safe format; ``meta`` (JSON values: env id/kwargs, wrappers, layout,
    ...) is stored under ``"training"``. Returns ``directory``."""
    from safetensors.torch import save_model

    if algo not in ALGOS:
        raise ModelFileError(f"algo must be one of {ALGOS}, got {algo!r}")
    policy = model.policy
    alias = next((a for a, cls in type(model).policy_aliases.items() if cls is type(policy)), None)
    if alias is None:
        raise ModelFileError(f"policy class {type(policy).__name__} has no SB3 alias")
    directory.mkdir(parents=True, exist_ok=True)
    stats = None if normalization is None else NormalizationStats.from_vecnormalize(normalization)
    config = {
        "format": FORMAT,
        "algo": algo,
        "policy_class": alias,
        "policy_kwargs": policy_kwargs_to_json(policy),
        "observation_space": space_to_json(policy.observation_space),
        "action_space": space_to_json(policy.action_space),
        "num_timesteps": int(model.num_timesteps),
        "normalization": None if stats is None else stats.settings(),
        "training": dict(meta or {}),
    }
    if not _is_json_plain(config["training"]):
        raise ModelFileError("meta must hold plain JSON values")
    # write to temporary names first so a reader never sees weights and config of two saves
    tmp_w, tmp_s, tmp_j = (directory / f".{n}.tmp" for n in (WEIGHTS, STATS, POLICY_JSON))
    save_model(policy, str(tmp_w), metadata={"format": FORMAT})
    if stats is not None:
        stats.save(tmp_s)
    tmp_j.write_text(json.dumps(config, indent=2))
    tmp_w.replace(directory / WEIGHTS)
    if stats is not None:
        tmp_s.replace(directory / STATS)
    elif (directory / STATS).exists():
        (directory / STATS).unlink()
    tmp_j.replace(directory / POLICY_JSON)
    return directory


def read_policy_config(directory: Path) -> dict:
    """The validated ``policy.json`` of a policy directory."""
    path = directory / POLICY_JSON
    try:
        config = json.loads(path.read_text())
    except FileNotFoundError:
        raise ModelFileError(f"no {POLICY_JSON} in {directory}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModelFileError(f"invalid {path}: {exc}") from None
    if not isinstance(config, dict) or config.get("format") != FORMAT:
        raise ModelFileError(f"{path} is not an {FORMAT} file")
    for key in ("algo", "policy_class", "policy_kwargs", "observation_space", "action_space"):
        if key not in config:
            raise ModelFileError(f"{path} lacks {key!r}")
    return config


def load_policy_dir(directory: Path) -> LoadedPolicy:
    """Rebuild the policy saved by :func:`save_policy_dir` (JSON + safetensors only).

    A policy saved with normalisation settings but without ``vecnormalize.safetensors`` is
    refused: running it on raw observations would score a different policy.
    """
    from safetensors.torch import load_model

    config = read_policy_config(directory)
    cls = policy_class(config["algo"], config["policy_class"])
    kwargs = resolve_policy_kwargs(config["policy_kwargs"])
    obs_space = space_from_json(config["observation_space"])
    act_space = space_from_json(config["action_space"])
    try:
        policy = cls(obs_space, act_space, lambda _: 0.0, **kwargs)
    except TypeError as exc:
        msg = f"cannot rebuild the policy from {directory / POLICY_JSON}: {exc}"
        raise ModelFileError(msg) from None
    try:
        load_model(policy, str(directory / WEIGHTS), strict=True, device="cpu")
    except FileNotFoundError:
        raise ModelFileError(f"no {WEIGHTS} in {directory}") from None
    except Exception as exc:  # safetensors/torch raise various types for corrupt/mismatched data
        raise ModelFileError(f"cannot load {directory / WEIGHTS}: {exc}") from None
    policy.set_training_mode(False)
    stats = None
    settings = config.get("normalization")
    if settings is not None:
        if not (directory / STATS).is_file():
            raise ModelFileError(
                f"{directory} was trained with observation normalisation but has no {STATS}: "
                "its statistics are missing, so it cannot be scored faithfully"
            )
        stats = NormalizationStats.load(directory / STATS, settings)
        if stats.obs_mean.shape != obs_space.shape:
            raise ModelFileError(
                f"statistics of shape {stats.obs_mean.shape} do not match the observation "
                f"space {obs_space.shape}"
            )
    return LoadedPolicy(policy, stats, config)


# ----------------------------------------------------------------------- pickled artefacts
def is_sb3_zip(path: Path) -> bool:
    """Whether ``path`` is a zip with SB3's ``data`` entry (read without unpickling)."""
    try:
        with zipfile.ZipFile(path) as zf:
            return "data" in zf.namelist()
    except (zipfile.BadZipFile, OSError):
        return False


def load_sb3_zip(path: Path, algo: str, trust_pickle: bool = False) -> Any:
    """Load an SB3 zip (its ``data`` entry is JSON with cloudpickled values): trusted only."""
    if not trust_pickle:
        raise refuse_pickle(path, "a stable-baselines3 zip")
    import stable_baselines3 as sb3

    if algo not in ALGOS:
        raise ModelFileError(f"algo must be one of {ALGOS}, got {algo!r}")
    custom = {"learning_rate": 0.0, "lr_schedule": lambda _: 0.0, "clip_range": lambda _: 0.0}
    return getattr(sb3, algo.upper()).load(str(path), device="cpu", custom_objects=custom)


def load_vecnormalize_pkl(path: Path, trust_pickle: bool = False) -> NormalizationStats:
    """Statistics from an SB3 ``vecnormalize.pkl`` (a pickle): trusted only."""
    if not trust_pickle:
        raise refuse_pickle(path, "a pickled VecNormalize")
    with path.open("rb") as fh:
        venv = pickle.load(fh)  # trusted by the caller (trust_pickle=True)
    return NormalizationStats.from_vecnormalize(venv)


# --------------------------------------------------------------------------------- convert CLI
def convert(
    src: Path,
    dst: Path,
    algo: str | None = None,
    vecnormalize: Path | None = None,
    trust_pickle: bool = False,
) -> Path:
    """Rewrite the SB3 zip ``src`` (and ``vecnormalize``) as a safe policy directory ``dst``.

    A legacy ``impenv-train`` ``config.json`` beside (or above) ``src`` supplies the algorithm,
    env id/kwargs and wrappers; otherwise ``algo`` is required.
    """
    if not trust_pickle:
        raise refuse_pickle(src, "a stable-baselines3 zip")
    cfg: dict = {}
    for d in (src.parent, src.parent.parent):
        if (d / "config.json").is_file():
            cfg = json.loads((d / "config.json").read_text())
            break
    algo = algo or cfg.get("algo")
    if algo is None:
        raise ModelFileError(f"cannot tell the algorithm of {src}; pass --algo")
    if cfg.get("normalize") and vecnormalize is None:
        raise ModelFileError(f"{src} was trained with normalisation: pass --vecnormalize PKL")
    keys = ("env_id", "env_kwargs", "wrappers", "max_episode_steps", "normalize", "seed")
    meta = {k: cfg[k] for k in keys if k in cfg}
    model = load_sb3_zip(src, algo, trust_pickle=True)
    norm = None
    if vecnormalize is not None:
        norm = _StatsView(load_vecnormalize_pkl(vecnormalize, trust_pickle=True))
    return save_policy_dir(model, dst, algo, norm, meta)


class _StatsView:
    """Duck-typed ``VecNormalize`` view of :class:`NormalizationStats` (for saving)."""

    def __init__(self, s: NormalizationStats) -> None:
        from stable_baselines3.common.running_mean_std import RunningMeanStd

        self.obs_rms = RunningMeanStd(shape=s.obs_mean.shape)
        self.obs_rms.mean, self.obs_rms.var, self.obs_rms.count = s.obs_mean, s.obs_var, s.obs_count
        self.ret_rms = RunningMeanStd(shape=s.ret_mean.shape)
        self.ret_rms.mean, self.ret_rms.var, self.ret_rms.count = s.ret_mean, s.ret_var, s.ret_count
        for k in NormalizationStats.SETTINGS:
            setattr(self, k, getattr(s, k))


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m agents.model_io convert SRC DST [--vecnormalize PKL] --trust-pickle``."""
    p = argparse.ArgumentParser(
        prog="python -m agents.model_io", description=__doc__.split("\n")[0]
    )
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("convert", help="rewrite a pickled SB3 zip as a safe policy directory")
    c.add_argument("src", type=Path, help="SB3 model zip (a pickle: only one you trust)")
    c.add_argument("dst", type=Path, help="policy directory to write")
    c.add_argument(
        "--algo", choices=ALGOS, default=None, help="default: from a config.json beside SRC"
    )
    c.add_argument("--vecnormalize", type=Path, default=None, help="its vecnormalize.pkl")
    c.add_argument("--trust-pickle", action="store_true", help="required: the inputs are pickles")
    args = p.parse_args(argv)
    try:
        path = convert(args.src, args.dst, args.algo, args.vecnormalize, args.trust_pickle)
    except (ValueError, OSError) as exc:
        print(f"agents.model_io: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
