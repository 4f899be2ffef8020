"""Train an assistive policy with stable-baselines3: the ``impenv-train`` command.

``impenv-train --env ID [--wrappers intention|perception ...] [--wrapper-kwargs JSON]
[--env-kwargs JSON] --algo ppo|sac --timesteps N --seed S --n-envs K [--vector subproc|batched]
[--time-budget SECONDS] --out DIR`` trains on ``K`` environments (``SubprocVecEnv`` when
K > 1, or the batched vector env of :mod:`agents.vector`), with observation/reward
normalisation (``VecNormalize``, disable with ``--no-normalize``), a progress bar,
TensorBoard logs, periodic evaluation and checkpoints.
``--time-budget`` stops training after that much wall-clock time (or at ``--timesteps``,
whichever comes first); the final policy is saved as usual and ``config.json`` records the steps
reached (``trained_timesteps``), the wall time and why training stopped (``stopped_by``).

Every saved policy (final, best, checkpoints) is a policy directory in the safe format of
:mod:`agents.model_io` (JSON + safetensors, no pickle) holding its *own* normalisation
statistics, so ``impenv-eval --policy sb3:DIR`` (or ``sb3:DIR/best``,
``sb3:DIR/checkpoints/step_N``) scores each exactly as it acted when saved. Layout: see
:data:`OUTPUT_LAYOUT`.

Every argument and the output path are checked before any work (:func:`validate`); the CLI exits
2 with one line for bad input. Default hyperparameters are :data:`DEFAULT_HYPERPARAMS`
(mirrored for rl-zoo3 in ``agents/hyperparams/*.yml``, a test keeps them equal);
``--hyperparams JSON`` overrides them, checked against :data:`HYPERPARAM_SCHEMA`.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback

import impenv
from agents import model_io
from agents.policies import (
    ALGOS,
    CONFIG_NAME,
    MODEL_DIR,
    PolicyError,
    apply_wrappers,
    json_object_arg,
    layout_to_json,
    source_digest,
)
from agents.policies import parse_wrappers as _parse_wrappers
from impenv.contracts import observation_layout

#: Per algorithm: SB3 constructor keyword arguments used unless ``--hyperparams`` overrides.
DEFAULT_HYPERPARAMS: dict[str, dict[str, Any]] = {
    "ppo": {
        "n_steps": 1024,
        "batch_size": 256,
        "n_epochs": 10,
        "gamma": 0.98,
        "gae_lambda": 0.95,
        "learning_rate": 3e-4,
        "clip_range": 0.2,
        "ent_coef": 0.0,
        "policy_kwargs": {"net_arch": [64, 64], "log_std_init": -1.0},
    },
    "sac": {
        "learning_rate": 3e-4,
        "buffer_size": 300_000,
        "batch_size": 256,
        "gamma": 0.98,
        "tau": 0.02,
        "learning_starts": 2000,
        "train_freq": 4,
        "gradient_steps": 2,
        "policy_kwargs": {"net_arch": [64, 64]},
    },
}
#: CLI defaults shared with the rl-zoo3 files (``n_timesteps``, ``n_envs``, ``normalize``).
DEFAULT_TIMESTEPS = 100_000
DEFAULT_N_ENVS = 2
VECTOR_MODES = ("subproc", "batched")
MAX_N_ENVS = 256
EVAL_SEED_OFFSET = 10_000  # the evaluation env is seeded seed + this
CHECKPOINT_DIR = "checkpoints"
BEST_DIR = "best"

_LAYOUT_ROWS = (
    (f"DIR/{CONFIG_NAME}", "the run: env id/kwargs, wrappers, algo, hyperparameters, seed,"),
    ("", "versions, source digest, wall time"),
    (f"DIR/{MODEL_DIR}/", "the final policy, a policy directory of:"),
    (f"  {model_io.POLICY_JSON}", "algorithm, policy class/kwargs, spaces, observation layout,"),
    ("", "env and wrappers, normalisation settings"),
    (f"  {model_io.WEIGHTS}", "the weights (safetensors: tensors only, no pickle)"),
    (f"  {model_io.STATS}", "its own observation/return statistics (when normalised)"),
    (f"DIR/{BEST_DIR}/", "the best policy of the periodic evaluations (same files)"),
    (f"DIR/{CHECKPOINT_DIR}/step_<N>/", "the policy after N steps (same files)"),
    ("DIR/eval/evaluations.npz", "the periodic evaluation returns"),
    ("DIR/tb/", "TensorBoard logs"),
)
OUTPUT_LAYOUT = "\n".join(
    [
        "output folder (--out DIR):",
        *(f"  {path:<30} {text}" for path, text in _LAYOUT_ROWS),
        "score one with: impenv-eval --env ID --policy sb3:DIR",
        f"  (or sb3:DIR/{BEST_DIR}, sb3:DIR/{CHECKPOINT_DIR}/step_<N>)",
    ]
)


# ------------------------------------------------------------------------ hyperparameter checks
def _number(lo: float | None = None, hi: float | None = None, *, integer: bool = False,
            lo_open: bool = False, none: bool = False) -> Callable[[str, Any], Any]:  # fmt: skip
    """A checker for a number in [lo, hi] (``lo_open``: (lo, hi]); ``none``: None allowed."""

    def check(name: str, value: Any) -> Any:
        if value is None and none:
            return None
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        ok = ok and math.isfinite(value) and (not integer or float(value).is_integer())
        if ok:
            value = int(value) if integer else float(value)
            ok = (lo is None or (value > lo if lo_open else value >= lo)) and (
                hi is None or value <= hi
            )
        if not ok:
            kind = "an integer" if integer else "a number"
            low = "" if lo is None else f"{'>' if lo_open else '>='} {lo}"
            high = "" if hi is None else f"<= {hi}"
            rng = " and ".join(r for r in (low, high) if r)
            raise ValueError(
                f"--hyperparams {name} must be {kind}{' ' + rng if rng else ''}"
                f"{' or null' if none else ''}, got {value!r}"
            )
        return value

    return check


def _boolean(name: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ValueError(f"--hyperparams {name} must be true or false, got {value!r}")
    return value


def _auto_or_number(lo: float) -> Callable[[str, Any], Any]:
    """SAC's ``ent_coef`` / ``target_entropy``: "auto", "auto_<float>" or a number."""
    number = _number(lo, lo_open=True)

    def check(name: str, value: Any) -> Any:
        if isinstance(value, str) and (value == "auto" or value.startswith("auto_")):
            tail = value[5:]
            if tail:
                try:
                    float(tail)
                except ValueError:
                    raise ValueError(
                        f"--hyperparams {name} must be 'auto', 'auto_<number>' or a number, got "
                        f"{value!r}"
                    ) from None
            return value
        return number(name, value)

    return check


def _net_arch(name: str, value: Any) -> Any:
    def layers(v: Any) -> bool:
        return isinstance(v, list) and all(
            isinstance(n, int) and not isinstance(n, bool) and 1 <= n <= 4096 for n in v
        )

    if layers(value) or (
        isinstance(value, dict) and value and set(value) <= {"pi", "vf", "qf"}
        and all(layers(v) for v in value.values())
    ):  # fmt: skip
        return value
    raise ValueError(
        f"--hyperparams {name} must be a list of layer sizes (e.g. [64, 64]) or "
        f'{{"pi": [...], "vf"/"qf": [...]}}, got {value!r}'
    )


def _activation(name: str, value: Any) -> str:
    if value not in model_io.ACTIVATIONS:
        raise ValueError(
            f"--hyperparams {name} must be one of {list(model_io.ACTIVATIONS)}, got {value!r}"
        )
    return value


_POLICY_KWARGS: dict[str, Callable[[str, Any], Any]] = {
    "net_arch": _net_arch,
    "activation_fn": _activation,
    "log_std_init": _number(-20.0, 2.0),
    "ortho_init": _boolean,
    "squash_output": _boolean,
    "full_std": _boolean,
    "use_expln": _boolean,
    "share_features_extractor": _boolean,
    "n_critics": _number(1, 10, integer=True),
    "clip_mean": _number(0.0, lo_open=True),
}
_COMMON: dict[str, Callable[[str, Any], Any]] = {
    "learning_rate": _number(0.0, 1.0, lo_open=True),
    "gamma": _number(0.0, 1.0, lo_open=True),
    "batch_size": _number(2, integer=True),
    "use_sde": _boolean,
    "sde_sample_freq": _number(-1, integer=True),
}
#: ``--hyperparams`` keys accepted per algorithm and their checks (name, value) -> value.
HYPERPARAM_SCHEMA: dict[str, dict[str, Callable[[str, Any], Any]]] = {
    "ppo": {
        **_COMMON,
        "n_steps": _number(2, integer=True),
        "n_epochs": _number(1, integer=True),
        "gae_lambda": _number(0.0, 1.0),
        "clip_range": _number(0.0, lo_open=True),
        "clip_range_vf": _number(0.0, lo_open=True, none=True),
        "normalize_advantage": _boolean,
        "ent_coef": _number(0.0),
        "vf_coef": _number(0.0),
        "max_grad_norm": _number(0.0, lo_open=True),
        "target_kl": _number(0.0, lo_open=True, none=True),
    },
    "sac": {
        **_COMMON,
        "buffer_size": _number(1, 10**8, integer=True),
        "learning_starts": _number(0, integer=True),
        "tau": _number(0.0, 1.0, lo_open=True),
        "train_freq": _number(1, integer=True),
        "gradient_steps": _number(-1, integer=True),
        "ent_coef": _auto_or_number(0.0),
        "target_update_interval": _number(1, integer=True),
        "target_entropy": _auto_or_number(-1e6),
        "use_sde_at_warmup": _boolean,
        "optimize_memory_usage": _boolean,
    },
}


def check_hyperparams(algo: str, overrides: Mapping[str, Any] | None) -> dict[str, Any]:
    """``DEFAULT_HYPERPARAMS[algo]`` with ``overrides`` checked against the schema (JSON values);
    ``ValueError`` naming the key, the allowed range and the allowed keys."""
    schema = HYPERPARAM_SCHEMA[algo]
    overrides = dict(overrides or {})
    unknown = sorted(set(overrides) - set(schema) - {"policy_kwargs"})
    if unknown:
        raise ValueError(
            f"--hyperparams has unknown {algo} key(s) {unknown}; allowed: "
            f"{sorted([*schema, 'policy_kwargs'])}"
        )
    params = {**DEFAULT_HYPERPARAMS[algo], **overrides}
    out: dict[str, Any] = {}
    for key, value in params.items():
        if key != "policy_kwargs":
            out[key] = schema[key](key, value)
            continue
        if not isinstance(value, dict):
            raise ValueError(f"--hyperparams policy_kwargs must be a JSON object, got {value!r}")
        bad = sorted(set(value) - set(_POLICY_KWARGS))
        if bad:
            raise ValueError(
                f"--hyperparams policy_kwargs has unknown key(s) {bad}; allowed: "
                f"{sorted(_POLICY_KWARGS)}"
            )
        out[key] = {k: _POLICY_KWARGS[k](f"policy_kwargs.{k}", v) for k, v in value.items()}
    return out


# ------------------------------------------------------------------------------ input checks
def check_time_budget(seconds: Any) -> float | None:
    """``seconds`` of training wall time: a finite number > 0, or None (no budget)."""
    if seconds is None:
        return None
    ok = isinstance(seconds, int | float) and not isinstance(seconds, bool)
    if not (ok and math.isfinite(seconds) and seconds > 0):
        raise ValueError(
            f"time_budget must be a finite number of seconds > 0 (or unset), got {seconds!r}"
        )
    return float(seconds)


def check_out_dir(out: Path) -> Path:
    """``out`` must be a directory or creatable as one, and writable; ``ValueError`` else."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file; pass a directory (it is created if missing)")
    p = out
    while not p.exists():
        p = p.parent
    if not p.is_dir():
        raise ValueError(f"--out {out} cannot be created: {p} is a file; choose another path")
    if not os.access(p, os.W_OK | os.X_OK):
        raise ValueError(f"--out {out} is not writable ({p} denies writing); choose another path")
    return out


def impenv_ids() -> list[str]:
    """Registered ids in the ``impenv`` namespace."""
    return sorted(i for i, s in gym.registry.items() if s.namespace == "impenv")


def check_env_id(env_id: str) -> None:
    """``env_id`` must be a registered impenv id; ``ValueError`` listing the choices."""
    if not isinstance(env_id, str):
        raise TypeError(f"env_id must be a string, got {env_id!r}")
    try:
        spec = gym.spec(env_id)
    except gym.error.Error as exc:
        raise ValueError(f"--env {env_id}: {exc}; choose from {impenv_ids()}") from None
    if spec.namespace != "impenv":
        raise ValueError(f"--env {env_id} is not an impenv environment; choose from {impenv_ids()}")


def check_spaces(env: gym.Env, env_id: str) -> None:
    """The wrapped training env must have a 1-D Box observation and a Box action space."""
    obs, act = env.observation_space, env.action_space
    if not (isinstance(obs, spaces.Box) and len(obs.shape) == 1):
        raise ValueError(f"--env {env_id}: observations must be a 1-D Box, got {obs}")
    if not isinstance(act, spaces.Box):
        raise ValueError(f"--env {env_id}: actions must be a Box (continuous), got {act}")


def _batched_factory() -> Callable[..., Any]:
    """``agents.vector.make_training_vec_env``, imported only when batched training is asked for."""
    from agents.vector import make_training_vec_env

    return make_training_vec_env


def make_env(
    env_id: str,
    env_kwargs: dict,
    wrappers: list[dict],
    max_episode_steps: int | None = None,
) -> gym.Env:
    """One training env: ``gym.make`` + the named wrappers + a Monitor (picklable factory)."""
    from stable_baselines3.common.monitor import Monitor

    kwargs = dict(env_kwargs)
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = max_episode_steps
    return Monitor(apply_wrappers(gym.make(env_id, **kwargs), wrappers))


@dataclass
class TrainSpec:
    """A fully validated training run (built by :func:`validate`)."""

    env_id: str
    algo: str
    timesteps: int
    out: Path
    seed: int
    n_envs: int
    env_kwargs: dict
    wrappers: list[dict]
    params: dict
    normalize: bool
    eval_freq: int
    eval_episodes: int
    checkpoint_freq: int
    max_episode_steps: int | None
    progress_bar: bool
    vector: str
    observation_layout: list
    time_budget: float | None = None


def validate(
    env_id: str,
    algo: str,
    timesteps: int,
    out: Path,
    seed: int = 0,
    n_envs: int = 1,
    env_kwargs: dict | None = None,
    wrappers: list[dict] | None = None,
    hyperparams: dict | None = None,
    normalize: bool = True,
    eval_freq: int = 10_000,
    eval_episodes: int = 2,
    checkpoint_freq: int = 50_000,
    max_episode_steps: int | None = None,
    progress_bar: bool = True,
    vector: str = "subproc",
    time_budget: float | None = None,
) -> TrainSpec:
    """Check every input of :func:`train` (cheap: one env is built and closed, one model is
    constructed on it); ``ValueError``/``TypeError`` naming the argument and the fix."""
    if algo not in ALGOS:
        raise PolicyError(f"unknown algo {algo!r}; choose from {ALGOS}")
    for name, value in (
        ("timesteps", timesteps),
        ("n_envs", n_envs),
        ("eval_freq", eval_freq),
        ("checkpoint_freq", checkpoint_freq),
        ("eval_episodes", eval_episodes),
    ):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    if n_envs > MAX_N_ENVS:
        raise ValueError(f"n_envs must be <= {MAX_N_ENVS}, got {n_envs}")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**32:
        raise ValueError(f"seed must be an integer in [0, 2**32), got {seed!r}")
    if max_episode_steps is not None and (
        isinstance(max_episode_steps, bool) or not isinstance(max_episode_steps, int)
        or max_episode_steps < 1
    ):  # fmt: skip
        raise ValueError(f"max_episode_steps must be >= 1 or None, got {max_episode_steps!r}")
    if vector not in VECTOR_MODES:
        raise ValueError(f"vector must be one of {VECTOR_MODES}, got {vector!r}")
    time_budget = check_time_budget(time_budget)
    out = check_out_dir(out)
    check_env_id(env_id)
    if not isinstance(env_kwargs or {}, dict):
        raise TypeError(f"env_kwargs must be a dict, got {env_kwargs!r}")
    env_kwargs, wrappers = dict(env_kwargs or {}), list(wrappers or [])
    params = check_hyperparams(algo, hyperparams)
    if vector == "batched":  # the batched env and its wrappers exist for this env id
        kwargs = dict(env_kwargs)
        if max_episode_steps is not None:
            kwargs["max_episode_steps"] = max_episode_steps
        _batched_factory()(env_id, 1, seed, kwargs, wrappers).close()
    env = make_env(env_id, env_kwargs, wrappers, max_episode_steps)  # env/wrapper kwargs errors
    try:
        check_spaces(env, env_id)
        layout = layout_to_json(observation_layout(env, env.observation_space.shape[0]))
        trial = dict(params)
        if "buffer_size" in trial:  # the schema checked it; no need to allocate it twice
            trial["buffer_size"] = min(trial["buffer_size"], 1000)
        _construct(algo, env, trial, seed)  # what the schema cannot see (e.g. sizes)
    finally:
        env.close()
    return TrainSpec(
        env_id, algo, timesteps, out, seed, n_envs, env_kwargs, wrappers, params,
        bool(normalize), eval_freq, eval_episodes, checkpoint_freq, max_episode_steps,
        bool(progress_bar), vector, layout, time_budget,
    )  # fmt: skip


def _construct(algo: str, env: Any, params: dict, seed: int, **kwargs: Any) -> Any:
    """The SB3 model (``policy_kwargs`` resolved from JSON); SB3's own checks as ValueError."""
    import stable_baselines3 as sb3

    params = dict(params)
    params["policy_kwargs"] = model_io.resolve_policy_kwargs(params.get("policy_kwargs", {}))
    try:
        return getattr(sb3, algo.upper())(
            "MlpPolicy", env, seed=seed, device="cpu", verbose=0, **params, **kwargs
        )
    except (AssertionError, ValueError, TypeError) as exc:
        msg = " ".join(str(exc).split()) or type(exc).__name__
        raise ValueError(f"--hyperparams rejected by {algo.upper()}: {msg}") from None


# ---------------------------------------------------------------------------- saving callbacks
class SavePolicyCallback(BaseCallback):
    """Save the model with the training ``VecNormalize`` statistics of that moment.

    ``every=None``: save on every call (as ``EvalCallback(callback_on_new_best=...)``) to
    ``directory``; ``every=N``: every N calls to ``directory / f"step_{num_timesteps}"``.
    """

    def __init__(self, directory: Path, algo: str, meta: dict, every: int | None = None) -> None:
        super().__init__(verbose=0)
        self.directory, self.algo, self.meta, self.every = Path(directory), algo, meta, every
        self.saved: list[Path] = []

    def _on_step(self) -> bool:
        if self.every is not None and self.n_calls % self.every != 0:
            return True
        target = self.directory
        if self.every is not None:
            target = self.directory / f"step_{self.num_timesteps}"
        model_io.save_policy_dir(
            self.model, target, self.algo, self.model.get_vec_normalize_env(), self.meta
        )
        self.saved.append(target)
        return True


class TimeBudgetCallback(BaseCallback):
    """Stop ``learn`` once ``seconds`` of wall-clock time have passed since training started.

    Checked after every vector step; ``stopped`` tells whether the budget ended the run.
    """

    def __init__(self, seconds: float, clock: Callable[[], float] = time.perf_counter) -> None:
        super().__init__(verbose=0)
        self.seconds, self.clock = check_time_budget(seconds), clock
        self.start = 0.0
        self.stopped = False

    def _on_training_start(self) -> None:
        self.start = self.clock()

    def _on_step(self) -> bool:
        if self.clock() - self.start >= self.seconds:
            self.stopped = True
        return not self.stopped


# ------------------------------------------------------------------------------- training
def train(
    env_id: str,
    algo: str,
    timesteps: int,
    out: Path,
    seed: int = 0,
    n_envs: int = 1,
    env_kwargs: dict | None = None,
    wrappers: list[dict] | None = None,
    hyperparams: dict | None = None,
    normalize: bool = True,
    eval_freq: int = 10_000,
    eval_episodes: int = 2,
    checkpoint_freq: int = 50_000,
    max_episode_steps: int | None = None,
    progress_bar: bool = True,
    vector: str = "subproc",
    callback: Any = None,
    time_budget: float | None = None,
) -> Path:
    """Validate, train and save; returns the final policy directory ``out/model``.

    ``vector="batched"`` trains on ``agents.vector.make_training_vec_env``; ``callback`` (an SB3
    callback or list) runs after the built-in evaluation and checkpoint callbacks;
    ``time_budget`` (s) stops training after that much wall-clock time.
    """
    spec = validate(
        env_id, algo, timesteps, Path(out), seed, n_envs, env_kwargs, wrappers, hyperparams,
        normalize, eval_freq, eval_episodes, checkpoint_freq, max_episode_steps, progress_bar,
        vector, time_budget,
    )  # fmt: skip
    return run(spec, callback)


def _vec_envs(spec: TrainSpec, factory: Callable[[], gym.Env]) -> tuple[Any, Any]:
    """The training VecEnv and the evaluation VecEnv (one env, wrapped the same way)."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor

    if spec.vector == "batched":
        kwargs = dict(spec.env_kwargs)
        if spec.max_episode_steps is not None:
            kwargs["max_episode_steps"] = spec.max_episode_steps
        make = _batched_factory()
        envs = []
        for n, seed in ((spec.n_envs, spec.seed), (1, spec.seed + EVAL_SEED_OFFSET)):
            venv = make(spec.env_id, n, seed, kwargs, spec.wrappers)
            envs.append(venv if isinstance(venv, VecMonitor) else VecMonitor(venv))
        return envs[0], envs[1]
    vec_cls = SubprocVecEnv if spec.n_envs > 1 else DummyVecEnv
    venv = make_vec_env(factory, n_envs=spec.n_envs, seed=spec.seed, vec_env_cls=vec_cls)
    eval_env = DummyVecEnv([factory])
    eval_env.seed(spec.seed + EVAL_SEED_OFFSET)
    return venv, eval_env


def run(spec: TrainSpec, callback: Any = None) -> Path:
    """Train a validated :class:`TrainSpec` and write :data:`OUTPUT_LAYOUT`."""
    import stable_baselines3 as sb3
    from stable_baselines3.common.callbacks import EvalCallback
    from stable_baselines3.common.vec_env import VecNormalize

    out, params = spec.out, spec.params
    out.mkdir(parents=True, exist_ok=True)
    factory = partial(make_env, spec.env_id, spec.env_kwargs, spec.wrappers, spec.max_episode_steps)
    digest = source_digest()  # at the start: the code the env workers import
    meta = {
        "env_id": spec.env_id,
        "env_kwargs": spec.env_kwargs,
        "wrappers": spec.wrappers,
        "max_episode_steps": spec.max_episode_steps,
        "normalize": spec.normalize,
        "observation_layout": spec.observation_layout,
        "seed": spec.seed,
        "impenv_version": impenv.__version__,
        "source_digest": digest,
    }
    venv, eval_env = _vec_envs(spec, factory)
    if spec.normalize:
        venv = VecNormalize(venv, gamma=params.get("gamma", 0.99))
        eval_env = VecNormalize(eval_env, training=False, norm_reward=False)
    per_env = max(1, spec.n_envs)
    callbacks = [
        EvalCallback(
            eval_env,
            n_eval_episodes=spec.eval_episodes,
            eval_freq=max(1, spec.eval_freq // per_env),
            best_model_save_path=None,
            callback_on_new_best=SavePolicyCallback(out / BEST_DIR, spec.algo, meta),
            log_path=str(out / "eval"),
            deterministic=True,
            verbose=0,
        ),
        SavePolicyCallback(
            out / CHECKPOINT_DIR, spec.algo, meta, every=max(1, spec.checkpoint_freq // per_env)
        ),
    ]
    budget = None if spec.time_budget is None else TimeBudgetCallback(spec.time_budget)
    if budget is not None:
        callbacks.append(budget)
    if callback is not None:
        callbacks += list(callback) if isinstance(callback, list | tuple) else [callback]
    model = _construct(spec.algo, venv, params, spec.seed, tensorboard_log=str(out / "tb"))
    start = time.perf_counter()
    completed = False
    try:
        model.learn(
            total_timesteps=spec.timesteps, callback=callbacks, progress_bar=spec.progress_bar
        )
        completed = True
    finally:
        stopped_by = "error"
        if completed:
            stopped_by = "time_budget" if budget is not None and budget.stopped else "timesteps"
        wall = time.perf_counter() - start
        model_io.save_policy_dir(
            model, out / MODEL_DIR, spec.algo, venv if spec.normalize else None, meta
        )
        config = {
            **meta,
            "algo": spec.algo,
            "timesteps": spec.timesteps,
            "trained_timesteps": int(model.num_timesteps),
            "completed": completed,
            "stopped_by": stopped_by,
            "time_budget_s": spec.time_budget,
            "n_envs": spec.n_envs,
            "vector": spec.vector,
            "hyperparams": params,
            "wall_time_s": round(wall, 1),
            "sb3_version": sb3.__version__,
            "model_format": model_io.FORMAT,
        }
        (out / CONFIG_NAME).write_text(json.dumps(config, indent=2))
        venv.close()
        eval_env.close()
    return out / MODEL_DIR


# ------------------------------------------------------------------------------------- CLI
class _Parser(argparse.ArgumentParser):
    """Argument errors as one line (exit 2) with a pointer to ``--help``."""

    def error(self, message: str) -> None:  # type: ignore[override]
        msg = " ".join(message.split())
        self.exit(2, f"{self.prog}: error: {msg} (see {self.prog} --help)\n")


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Defaults in the option help, the epilog as written."""


def build_parser() -> argparse.ArgumentParser:
    """The ``impenv-train`` argument parser."""
    p = _Parser(
        prog="impenv-train",
        description="Train an SB3 policy on an impenv environment (safe model files).",
        epilog=OUTPUT_LAYOUT,
        formatter_class=_HelpFormatter,
    )
    p.add_argument("--env", default="impenv/AdmittanceHandle-v0", help="impenv Gymnasium env id")
    p.add_argument(
        "--wrappers",
        nargs="*",
        default=[],
        help="observation wrappers in order: intention (HumanIntention), perception "
        "(SurfacePerception)",
    )
    p.add_argument(
        "--wrapper-kwargs", default=None, help='JSON per wrapper, e.g. {"intention": {"stride": 2}}'
    )
    p.add_argument(
        "--env-kwargs", default=None, help='JSON for gym.make, e.g. {"human": "two_link"}'
    )
    p.add_argument("--algo", default="ppo", choices=ALGOS, help="SB3 algorithm")
    p.add_argument(
        "--timesteps", type=int, default=DEFAULT_TIMESTEPS, help="total environment steps"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the model and the envs")
    p.add_argument(
        "--n-envs", type=int, default=DEFAULT_N_ENVS, help="parallel training environments"
    )
    p.add_argument(
        "--vector",
        default="subproc",
        choices=VECTOR_MODES,
        help="subproc: one process per env (SubprocVecEnv); batched: the batched vector env "
        "of agents.vector",
    )
    p.add_argument("--out", type=Path, default=Path("runs/train"), help="output folder (below)")
    p.add_argument(
        "--hyperparams",
        default=None,
        help='JSON overriding the SB3 kwargs, e.g. {"learning_rate": 1e-4}; defaults are '
        "agents.train.DEFAULT_HYPERPARAMS",
    )
    p.add_argument("--eval-freq", type=int, default=10_000, help="total steps between evaluations")
    p.add_argument("--eval-episodes", type=int, default=2, help="episodes per evaluation")
    p.add_argument(
        "--checkpoint-freq", type=int, default=50_000, help="total steps between checkpoints"
    )
    p.add_argument(
        "--max-episode-steps", type=int, default=None, help="episode cap (env default if unset)"
    )
    p.add_argument(
        "--no-normalize", action="store_true", help="disable VecNormalize (obs and reward)"
    )
    p.add_argument("--no-progress", action="store_true", help="disable the progress bar")
    p.add_argument(
        "--time-budget",
        type=float,
        default=None,
        metavar="SECONDS",
        help="stop training after this much wall-clock time (or at --timesteps, whichever "
        "comes first); the final policy is saved as usual",
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``impenv-train``; bad input exits 2 with a one-line message before any
    training starts."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # --help (0) or an argument error (2, one line already printed)
        return exc.code if isinstance(exc.code, int) else 2
    try:
        wrappers = _parse_wrappers(
            args.wrappers, json_object_arg(args.wrapper_kwargs, "--wrapper-kwargs")
        )
        spec = validate(
            args.env,
            args.algo,
            args.timesteps,
            args.out,
            seed=args.seed,
            n_envs=args.n_envs,
            env_kwargs=json_object_arg(args.env_kwargs, "--env-kwargs"),
            wrappers=wrappers,
            hyperparams=json_object_arg(args.hyperparams, "--hyperparams"),
            normalize=not args.no_normalize,
            eval_freq=args.eval_freq,
            eval_episodes=args.eval_episodes,
            checkpoint_freq=args.checkpoint_freq,
            max_episode_steps=args.max_episode_steps,
            progress_bar=not args.no_progress,
            vector=args.vector,
            time_budget=args.time_budget,
        )
    except (ValueError, TypeError, KeyError, FileNotFoundError, gym.error.Error) as exc:
        msg = " ".join(str(exc).split()) or type(exc).__name__
        print(f"impenv-train: error: {msg}", file=sys.stderr)
        return 2
    path = run(spec)
    print(f"saved {path} and {spec.out / CONFIG_NAME}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
