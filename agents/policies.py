"""Policy registry: a name -> a controller and the observation wrappers it needs.

``build_policy(spec, env)`` returns ``(policy, wrapped_env)``; ``spec`` is one of

=================  ===========================================================================
``passive``        no assistance (AdmittanceHandle) / zero action (any env); no wrapper
``intention``      :class:`~agents.controllers.IntentionController`; wraps ``HumanIntention``
                   (``policy_kwargs={"probe": true, ...}``: the ``probing`` policy)
``probing``        :class:`~agents.controllers.ProbingController`: switches the env's
                   excitation on for an identification phase (``set_excitation``), wraps
                   ``HumanIntention(impedance="identify")`` and assists with the identified
                   impedance
``oracle``         :class:`~agents.controllers.OracleController`; no wrapper, reads the truth
                   through ``observe_info`` (called by :func:`agents.evaluate.run_episode`)
``surface_force``  :class:`~agents.controllers.SurfaceForceController`; wraps
                   ``SurfacePerception``
``sb3:PATH``       a policy saved by ``impenv-train``: PATH is a policy directory
                   (``RUN/model``, ``RUN/best``, ``RUN/checkpoints/step_N``) or the run
                   directory ``RUN`` (its final ``model``). Read with JSON + safetensors only
                   (:mod:`agents.model_io`); its ``policy.json`` names the algorithm, the wrappers
                   to apply and the observation layout, ``vecnormalize.safetensors`` its own
                   observation statistics
``zoo:PATH``       a model trained by rl-zoo3 (:mod:`agents.zoo`): PATH is the run folder
                   (``logs/ppo/ENV_1``) or a zip in it; zoo models are pickles
=================  ===========================================================================

Pickled artefacts (SB3 ``.zip`` models, ``vecnormalize.pkl``: legacy ``impenv-train`` runs and
every ``zoo:`` model) can run code when loaded: :func:`build_policy` refuses them unless
``trust_pickle=True`` (``impenv-eval --trust-pickle``). A model trained with observation
normalisation is refused when its own statistics are missing.

Wrapper names (``impenv-train --wrappers``): ``intention`` (HumanIntention) and ``perception``
(SurfacePerception); their keyword arguments are passed through unchanged.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import re
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents import model_io
from agents.controllers import (
    ORACLE_GAINS,
    AssistGains,
    Controller,
    IntentionController,
    ObserverGains,
    OracleController,
    PassiveController,
    ProbeSettings,
    ProbingController,
    SurfaceForceController,
    SurfaceForceGains,
    env_constants,
)
from impenv.contracts import FeatureLayout, observation_layout

#: Wrapper name -> (module, class).
WRAPPERS: dict[str, tuple[str, str]] = {
    "intention": ("impenv.wrappers.human_intention", "HumanIntention"),
    "perception": ("impenv.wrappers.surface_perception", "SurfacePerception"),
}
SCRIPTED = ("passive", "intention", "probing", "oracle", "surface_force")
ALGOS = ("ppo", "sac")
CONFIG_NAME = "config.json"
VECNORM_NAME = "vecnormalize.pkl"  # legacy (pickled) statistics, read only with trust_pickle
#: the final policy directory inside an ``impenv-train`` run folder
MODEL_DIR = "model"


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


def layout_to_json(layout: FeatureLayout) -> list[list]:
    """A layout as a JSON list of ``[name, size]``."""
    return [[name, size] for name, size in layout.blocks]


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
    """A trained SB3 policy behind the common ``predict`` interface (optional obs normalisation).

    ``model`` is anything with SB3's ``predict`` (a model or a ``BasePolicy``);
    ``obs_normalizer`` has ``normalize_obs`` (:class:`agents.model_io.NormalizationStats`).
    """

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


def _policy_dir(path: Path) -> Path | None:
    """The safe policy directory ``path`` names (itself or its ``model``), else ``None``."""
    for d in (path, path / MODEL_DIR):
        if d.is_dir() and (d / model_io.POLICY_JSON).is_file():
            return d
    return None


def resolve_model_path(path: str) -> Path:
    """A pickled SB3 model zip for ``path`` (a zip, a path without ``.zip``, or a legacy
    ``impenv-train`` directory holding ``model.zip``)."""
    p = Path(path)
    candidates = [p / "model.zip", p] if p.is_dir() else [p, p.with_name(p.name + ".zip")]
    for c in candidates:
        if c.is_file():
            return c
    raise PolicyError(
        f"model file not found: {path} (expected an impenv-train run folder, a policy directory "
        f"with {model_io.POLICY_JSON}, or an SB3 .zip)"
    )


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


def _legacy_stats_path(model_path: Path) -> Path | None:
    """Where SB3/impenv saved the pickled statistics of ``model_path`` (None: nowhere)."""
    if model_path.name == "model.zip":
        return model_path.parent / VECNORM_NAME
    m = re.fullmatch(r"(.+)_(\d+)_steps\.zip", model_path.name)
    if m:  # CheckpointCallback(save_vecnormalize=True): PREFIX_vecnormalize_N_steps.pkl
        return model_path.parent / f"{m.group(1)}_vecnormalize_{m.group(2)}_steps.pkl"
    return None


def _load_legacy(
    path: str, trust_pickle: bool
) -> tuple[Any, model_io.NormalizationStats | None, dict, Path]:
    """A pickled ``impenv-train`` model (SB3 zip + vecnormalize pkl): trusted only."""
    model_path = resolve_model_path(path)
    if not trust_pickle:
        raise model_io.refuse_pickle(model_path, "a stable-baselines3 zip")
    cfg = load_training_config(model_path)
    algo = cfg.get("algo")
    if algo not in ALGOS:
        raise PolicyError(f"training config names algo {algo!r}; expected one of {ALGOS}")
    model = model_io.load_sb3_zip(model_path, algo, trust_pickle=True)
    stats = None
    if cfg.get("normalize"):
        stats_path = _legacy_stats_path(model_path)
        if stats_path is None or not stats_path.is_file():
            raise PolicyError(
                f"{model_path} was trained with observation normalisation but its own "
                "statistics were not saved with it; it cannot be scored faithfully (retrain "
                "with the current impenv-train, which saves every model with its statistics)"
            )
        stats = model_io.load_vecnormalize_pkl(stats_path, trust_pickle=True)
    return model, stats, cfg, model_path


def load_sb3(path: str, env: gym.Env, trust_pickle: bool = False) -> tuple[SB3Policy, gym.Env]:
    """Load an ``impenv-train`` policy and wrap ``env`` as it was wrapped in training.

    A safe policy directory is read with JSON + safetensors; a pickled SB3 zip (legacy runs)
    only with ``trust_pickle=True``. The wrapped env's observation layout must equal the one
    the policy was trained on.
    """
    directory = _policy_dir(Path(path))
    if directory is not None:
        try:
            loaded = model_io.load_policy_dir(directory)
        except model_io.ModelFileError as exc:
            raise PolicyError(str(exc)) from None
        training = loaded.config.get("training", {})
        model, stats, where = loaded.policy, loaded.stats, directory
        space = model.observation_space
    else:
        model, stats, training, where = _load_legacy(path, trust_pickle)
        space = model.observation_space
    env = apply_wrappers(env, training.get("wrappers", []))
    if space.shape != env.observation_space.shape:
        raise PolicyError(
            f"model expects observations of shape {space.shape}, the wrapped env gives "
            f"{env.observation_space.shape} (trained on {training.get('env_id')})"
        )
    saved_layout = training.get("observation_layout")
    if saved_layout is not None:
        layout = observation_layout(env, env.observation_space.shape[0])
        if layout_to_json(layout) != [list(b) for b in saved_layout]:
            raise PolicyError(
                f"model was trained on the observation layout {saved_layout}, the wrapped env "
                f"gives {layout_to_json(layout)}"
            )
    if training.get("source_digest") not in (None, source_digest()):
        warnings.warn(
            f"impenv's source changed since {where} was trained: its observations (env, "
            "estimator wrappers) may differ from the training ones",
            stacklevel=2,
        )
    return SB3Policy(model, stats), env


def _check_env(spec: str, env: gym.Env) -> None:
    """Reject a scripted controller on an env whose observation layout or config it does not fit
    (the controllers check the blocks they read again when built)."""
    layout = observation_layout(env, int(np.prod(env.observation_space.shape)))
    name = env.spec.id if env.spec else type(env.unwrapped).__name__
    cfg = env_constants(env)
    if spec in ("intention", "probing", "oracle"):
        missing = [b for b in ("position", "velocity") if b not in layout]
        if missing or "max_assist_force" not in cfg:
            raise PolicyError(
                f"policy {spec!r} needs an AdmittanceHandle env (observation blocks position, "
                f"velocity and its admittance config), got {name} with blocks "
                f"{list(layout.names)}"
            )
    if spec == "surface_force":
        missing = [b for b in ("velocity", "force") if b not in layout]
        if missing or "target_speed" not in cfg:
            raise PolicyError(
                "policy 'surface_force' needs impenv/SurfaceForce-v0 (target-velocity actions), "
                f"got {name} with blocks {list(layout.names)}"
            )


def _ensure_wrapper(env: gym.Env, name: str, block: str, kwargs: Mapping[str, Any]) -> gym.Env:
    """``env`` wrapped in wrapper ``name`` unless its layout already has ``block``."""
    if block in observation_layout(env, int(np.prod(env.observation_space.shape))):
        if kwargs:
            raise PolicyError(
                f"the env already carries the {name} features; wrapper kwargs cannot apply"
            )
        return env
    return apply_wrappers(env, [{"name": name, "kwargs": dict(kwargs)}])


def _probing_kwargs(kwargs: Mapping[str, Any]) -> tuple[ObserverGains, ProbeSettings]:
    """Split the probing policy's kwargs into its law's gains and its probing phase."""
    gain_names = {f.name for f in fields(ObserverGains)}
    probe_names = {f.name for f in fields(ProbeSettings)}
    unknown = sorted(set(kwargs) - gain_names - probe_names)
    if unknown:
        raise PolicyError(
            f"unknown probing option(s) {unknown}; allowed: gains {sorted(gain_names)}, "
            f"probe {sorted(probe_names)} and probe=true"
        )
    gains = ObserverGains(**{k: v for k, v in kwargs.items() if k in gain_names})
    probe = ProbeSettings(**{k: v for k, v in kwargs.items() if k in probe_names})
    return gains, probe


def _probing_policy(
    env: gym.Env, kwargs: Mapping[str, Any], wrapper_kwargs: Mapping[str, Any]
) -> tuple[ProbingController, gym.Env]:
    """The probing controller: excitation on, HumanIntention(impedance="identify") around."""
    gains, probe = _probing_kwargs(kwargs)
    name = env.spec.id if env.spec else type(env.unwrapped).__name__
    set_excitation = getattr(env.unwrapped, "set_excitation", None)
    if not callable(set_excitation):
        raise PolicyError(
            f"policy 'probing' needs an env that can excite the handle (set_excitation, e.g. "
            f"impenv/AdmittanceHandle-v0), got {name}"
        )
    if "intention_error" in observation_layout(env, int(np.prod(env.observation_space.shape))):
        raise PolicyError(
            "policy 'probing' wraps the env in HumanIntention(impedance='identify') itself; "
            "pass the env without a HumanIntention wrapper"
        )
    if wrapper_kwargs.get("impedance", "identify") != "identify":
        raise PolicyError(
            "policy 'probing' identifies the hand: wrapper kwarg impedance must be 'identify', "
            f"got {wrapper_kwargs['impedance']!r}"
        )
    set_excitation(probe.excitation())  # ValueError naming the field for a bad phase
    env = apply_wrappers(
        env, [{"name": "intention", "kwargs": {**wrapper_kwargs, "impedance": "identify"}}]
    )
    return ProbingController.from_env(env, gains, probe), env


def build_policy(
    spec: str,
    env: gym.Env,
    policy_kwargs: Mapping[str, Any] | None = None,
    wrapper_kwargs: Mapping[str, Any] | None = None,
    trust_pickle: bool = False,
) -> tuple[Controller, gym.Env]:
    """Build the policy named by ``spec`` for ``env``; return it and the env it must run on.

    ``policy_kwargs`` override the controller gains (:class:`AssistGains` for intention,
    :data:`ORACLE_GAINS` for oracle, :class:`SurfaceForceGains` for surface_force); for
    probing (or intention with ``"probe": true``) the :class:`ObserverGains` and the
    :class:`ProbeSettings` fields (e.g. ``{"rms": 1.0, "duration": 6.0}``);
    ``wrapper_kwargs`` go to the wrapper the policy applies (HumanIntention / SurfacePerception;
    an env that already carries those features is used as it is). ``trust_pickle=True`` allows
    pickled model files (legacy ``sb3:`` zips, every ``zoo:`` model): only for files you trust.
    Scripted controllers read the env's observation layout and constants (``from_env``).
    """
    policy_kwargs = dict(policy_kwargs or {})
    wrapper_kwargs = dict(wrapper_kwargs or {})
    for prefix in ("sb3:", "zoo:"):
        if spec.startswith(prefix) and (policy_kwargs or wrapper_kwargs):
            raise PolicyError(f"{prefix[:-1]} policies take their wrappers from the saved config")
    if spec.startswith(("sb3:", "zoo:")):
        try:
            if spec.startswith("sb3:"):
                return load_sb3(spec[4:], env, trust_pickle=trust_pickle)
            from agents.zoo import load_zoo

            return load_zoo(spec[4:], env, trust_pickle=trust_pickle)
        except model_io.ModelFileError as exc:  # refused pickle, corrupt or inconsistent file
            raise PolicyError(str(exc)) from None
    if spec not in SCRIPTED:
        raise PolicyError(
            f"unknown policy {spec!r}; choose from {[*SCRIPTED, 'sb3:PATH', 'zoo:PATH']}"
        )
    if spec == "passive":
        if policy_kwargs or wrapper_kwargs:
            raise PolicyError("the passive policy takes no gains and no wrapper")
        return PassiveController.from_env(env), env
    _check_env(spec, env)
    try:
        if spec == "surface_force":
            gains = _gains(SurfaceForceGains(), policy_kwargs, "surface_force")
            env = _ensure_wrapper(env, "perception", "surface_normal", wrapper_kwargs)
            return SurfaceForceController.from_env(env, gains), env
        if spec in ("intention", "probing") and "probe" in policy_kwargs:
            probe = policy_kwargs.pop("probe")
            if not isinstance(probe, bool) or (spec == "probing" and not probe):
                raise PolicyError(
                    f"policy kwarg probe must be true or false (probing: true), got {probe!r}"
                )
            spec = "probing" if probe else spec
        if spec == "probing":
            return _probing_policy(env, policy_kwargs, wrapper_kwargs)
        gains = _gains(ORACLE_GAINS if spec == "oracle" else AssistGains(), policy_kwargs, spec)
        if spec == "oracle":
            if wrapper_kwargs:
                raise PolicyError("the oracle policy uses no wrapper")
            return OracleController.from_env(env, gains), env
        env = _ensure_wrapper(env, "intention", "intention_error", wrapper_kwargs)
        return IntentionController.from_env(env, gains), env
    except PolicyError:
        raise
    except ValueError as exc:  # a layout or config the controller cannot read
        raise PolicyError(str(exc)) from None
