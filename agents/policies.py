"""Policy registry: a name -> a controller and the observation wrappers it needs.

``build_policy(spec, env)`` returns ``(policy, wrapped_env)``; ``spec`` is one of

=================  ===========================================================================
``passive``        no assistance (AdmittanceHandle) / zero action (any env); no wrapper
``intention``      :class:`~agents.controllers.IntentionController`; wraps ``HumanIntention``
``oracle``         :class:`~agents.controllers.OracleController`; no wrapper, reads the truth
                   through ``observe_info`` (called by :func:`agents.evaluate.run_episode`)
``surface_force``  :class:`~agents.controllers.SurfaceForceController`; wraps
                   ``SurfacePerception``
``sb3:PATH``       a stable-baselines3 model saved by ``impenv-train``: PATH is the model zip or
                   its directory; the ``config.json`` beside it names the algorithm and the
                   wrappers to apply, ``vecnormalize.pkl`` (if present) the observation scaling
=================  ===========================================================================

Wrapper names (``impenv-train --wrappers``): ``intention`` (HumanIntention) and ``perception``
(SurfacePerception); their keyword arguments are passed through unchanged.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import pickle
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents.controllers import (
    ORACLE_GAINS,
    AssistGains,
    Controller,
    HandleModel,
    IntentionController,
    OracleController,
    PassiveController,
    SurfaceForceController,
    SurfaceForceGains,
    env_config,
)

#: Wrapper name -> (module, class).
WRAPPERS: dict[str, tuple[str, str]] = {
    "intention": ("impenv.wrappers.human_intention", "HumanIntention"),
    "perception": ("impenv.wrappers.surface_perception", "SurfacePerception"),
}
SCRIPTED = ("passive", "intention", "oracle", "surface_force")
ALGOS = ("ppo", "sac")
CONFIG_NAME = "config.json"
VECNORM_NAME = "vecnormalize.pkl"


def source_digest() -> str:
    """SHA-256 over the source of the ``impenv`` package (envs, estimators, wrappers).

    Saved with every trained model: a policy is only valid for the observations it was trained
    on, and the estimator wrappers define those observations.
    """
    import impenv

    root = Path(impenv.__file__).parent
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(f.relative_to(root).as_posix().encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def json_object_arg(text: str | None, name: str) -> dict:
    """Parse a CLI argument that holds a JSON object (``None`` gives ``{}``); ``ValueError``
    naming the option otherwise."""
    if text is None:
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"{name} is not valid JSON ({exc.msg} at position {exc.pos})") from None
    if not isinstance(value, dict):
        raise ValueError(f"{name} must be a JSON object, got {type(value).__name__}")
    return value


class PolicyError(ValueError):
    """A policy spec that cannot be built (unknown name, missing model, bad configuration)."""


def apply_wrappers(env: gym.Env, wrappers: Sequence[Mapping[str, Any]]) -> gym.Env:
    """Wrap ``env`` in order; each item is ``{"name": <WRAPPERS key>, "kwargs": {...}}``."""
    for spec in wrappers:
        name = spec["name"]
        if name not in WRAPPERS:
            raise PolicyError(f"unknown wrapper {name!r}; choose from {sorted(WRAPPERS)}")
        module, cls = WRAPPERS[name]
        env = getattr(importlib.import_module(module), cls)(env, **dict(spec.get("kwargs", {})))
    return env


def parse_wrappers(names: Sequence[str], kwargs: Mapping[str, Any] | None = None) -> list[dict]:
    """``["intention"]`` + ``{"intention": {...}}`` -> the list :func:`apply_wrappers` takes."""
    kwargs = dict(kwargs or {})
    unknown = sorted(set(names) - set(WRAPPERS)) + sorted(set(kwargs) - set(names))
    if unknown:
        raise PolicyError(f"unknown or unused wrapper(s) {unknown}; choose from {sorted(WRAPPERS)}")
    return [{"name": n, "kwargs": dict(kwargs.get(n, {}))} for n in names]


def _gains(base: Any, kwargs: Mapping[str, Any], what: str) -> Any:
    """``base`` (a gains dataclass) with ``kwargs`` replaced; unknown names raise."""
    names = {f.name for f in fields(base)}
    unknown = sorted(set(kwargs) - names)
    if unknown:
        raise PolicyError(f"unknown {what} gain(s) {unknown}; allowed: {sorted(names)}")
    return replace(base, **kwargs)


class SB3Policy(Controller):
    """A loaded SB3 model behind the common ``predict`` interface (optional obs normalisation)."""

    def __init__(self, model: Any, obs_normalizer: Any = None) -> None:
        self.model = model
        self.obs_normalizer = obs_normalizer

    def predict(
        self,
        obs: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """Normalise ``obs`` as in training and defer to ``model.predict``."""
        obs = np.asarray(obs, dtype=np.float32)
        if self.obs_normalizer is not None:
            obs = self.obs_normalizer.normalize_obs(obs).astype(np.float32)
        return self.model.predict(
            obs, state=state, episode_start=episode_start, deterministic=deterministic
        )


def resolve_model_path(path: str) -> Path:
    """The model zip for ``path`` (a zip, a path without ``.zip``, or a training directory)."""
    p = Path(path)
    candidates = [p / "model.zip", p] if p.is_dir() else [p, p.with_name(p.name + ".zip")]
    for c in candidates:
        if c.is_file():
            return c
    raise PolicyError(f"model file not found: {path}")


def load_training_config(model_path: Path) -> dict:
    """The ``config.json`` saved by ``impenv-train`` beside (or one level above) the model."""
    for d in (model_path.parent, model_path.parent.parent):
        cfg = d / CONFIG_NAME
        if cfg.is_file():
            try:
                return json.loads(cfg.read_text())
            except json.JSONDecodeError as exc:
                raise PolicyError(f"invalid training config {cfg}: {exc}") from exc
    raise PolicyError(f"no {CONFIG_NAME} beside the model {model_path}")


def load_sb3(path: str, env: gym.Env) -> tuple[SB3Policy, gym.Env]:
    """Load an ``impenv-train`` model and wrap ``env`` as it was wrapped in training."""
    model_path = resolve_model_path(path)
    cfg = load_training_config(model_path)
    algo = cfg.get("algo")
    if algo not in ALGOS:
        raise PolicyError(f"training config names algo {algo!r}; expected one of {ALGOS}")
    import stable_baselines3 as sb3

    env = apply_wrappers(env, cfg.get("wrappers", []))
    model = getattr(sb3, algo.upper()).load(str(model_path), device="cpu")
    if model.observation_space.shape != env.observation_space.shape:
        raise PolicyError(
            f"model expects observations of shape {model.observation_space.shape}, the wrapped "
            f"env gives {env.observation_space.shape} (trained on {cfg.get('env_id')})"
        )
    if cfg.get("source_digest") not in (None, source_digest()):
        warnings.warn(
            f"impenv's source changed since {model_path} was trained: its observations (env, "
            "estimator wrappers) may differ from the training ones",
            stacklevel=2,
        )
    normalizer = None
    vecnorm = model_path.parent / VECNORM_NAME
    if cfg.get("normalize") and vecnorm.is_file():
        with vecnorm.open("rb") as fh:
            normalizer = pickle.load(fh)
    return SB3Policy(model, normalizer), env


def _check_env(spec: str, env: gym.Env) -> None:
    """Reject a scripted controller on an env whose observation or action it does not fit."""
    shape = env.observation_space.shape
    if spec in ("intention", "oracle") and shape != (6,):
        raise PolicyError(
            f"policy {spec!r} needs the AdmittanceHandle observation (6 values), got shape {shape}"
        )
    if spec == "surface_force" and (shape != (8,) or "target_speed" not in env_config(env)):
        raise PolicyError(
            "policy 'surface_force' needs impenv/SurfaceForce-v0 (target-velocity actions), got "
            f"{env.spec.id if env.spec else type(env.unwrapped).__name__}"
        )


def build_policy(
    spec: str,
    env: gym.Env,
    policy_kwargs: Mapping[str, Any] | None = None,
    wrapper_kwargs: Mapping[str, Any] | None = None,
) -> tuple[Controller, gym.Env]:
    """Build the policy named by ``spec`` for ``env``; return it and the env it must run on.

    ``policy_kwargs`` override the controller gains (:class:`AssistGains` for intention,
    :data:`ORACLE_GAINS` for oracle, :class:`SurfaceForceGains` for surface_force);
    ``wrapper_kwargs`` go to the wrapper the policy applies (HumanIntention / SurfacePerception).
    """
    policy_kwargs = dict(policy_kwargs or {})
    wrapper_kwargs = dict(wrapper_kwargs or {})
    if spec.startswith("sb3:"):
        if policy_kwargs or wrapper_kwargs:
            raise PolicyError("sb3 policies take their wrappers from the saved config")
        return load_sb3(spec[4:], env)
    if spec not in SCRIPTED:
        raise PolicyError(f"unknown policy {spec!r}; choose from {[*SCRIPTED, 'sb3:PATH']}")
    if spec == "passive":
        if policy_kwargs or wrapper_kwargs:
            raise PolicyError("the passive policy takes no gains and no wrapper")
        return PassiveController(int(np.prod(env.action_space.shape))), env
    _check_env(spec, env)
    if spec == "surface_force":
        gains = _gains(SurfaceForceGains(), policy_kwargs, "surface_force")
        env = apply_wrappers(env, [{"name": "perception", "kwargs": wrapper_kwargs}])
        return SurfaceForceController.from_env(env, gains), env
    gains = _gains(ORACLE_GAINS if spec == "oracle" else AssistGains(), policy_kwargs, spec)
    handle = HandleModel.from_env(env)
    if spec == "oracle":
        if wrapper_kwargs:
            raise PolicyError("the oracle policy uses no wrapper")
        return OracleController(handle, gains), env
    env = apply_wrappers(env, [{"name": "intention", "kwargs": wrapper_kwargs}])
    return IntentionController(handle, gains), env
