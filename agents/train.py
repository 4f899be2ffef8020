"""Train an assistive policy with stable-baselines3: the ``impenv-train`` command.

``impenv-train --env ID [--wrappers intention|perception ...] [--wrapper-kwargs JSON]
[--env-kwargs JSON] --algo ppo|sac --timesteps N --seed S --n-envs K --out DIR`` trains on
``K`` environments (``SubprocVecEnv`` when K > 1), with observation/reward normalisation
(``VecNormalize``, disable with ``--no-normalize``), a progress bar, TensorBoard logs in
``DIR/tb``, periodic evaluation (``DIR/best/best_model.zip``, ``DIR/eval/evaluations.npz``) and
checkpoints (``DIR/checkpoints``). At the end it writes ``DIR/model.zip``,
``DIR/vecnormalize.pkl`` and ``DIR/config.json`` (everything needed to rebuild the env stack),
so ``impenv-eval --policy sb3:DIR`` scores the model on the same wrappers.

Default hyperparameters are :data:`DEFAULT_HYPERPARAMS` (mirrored for rl-zoo3 in
``agents/hyperparams/*.yml``); ``--hyperparams JSON`` overrides them.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym

import impenv
from agents.policies import (
    ALGOS,
    CONFIG_NAME,
    VECNORM_NAME,
    PolicyError,
    apply_wrappers,
    json_object_arg,
    source_digest,
)
from agents.policies import parse_wrappers as _parse_wrappers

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
) -> Path:
    """Train and save; returns the path of ``model.zip``. See the module docstring."""
    import stable_baselines3 as sb3
    from stable_baselines3.common.callbacks import CheckpointCallback, EvalCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

    if algo not in ALGOS:
        raise PolicyError(f"unknown algo {algo!r}; choose from {ALGOS}")
    for name, value in (
        ("timesteps", timesteps),
        ("n_envs", n_envs),
        ("eval_freq", eval_freq),
        ("checkpoint_freq", checkpoint_freq),
        ("eval_episodes", eval_episodes),
    ):
        if value < 1:
            raise ValueError(f"{name} must be >= 1, got {value}")
    if max_episode_steps is not None and max_episode_steps < 1:
        raise ValueError(f"max_episode_steps must be >= 1 or None, got {max_episode_steps}")
    env_kwargs, wrappers = dict(env_kwargs or {}), list(wrappers or [])
    params = {**DEFAULT_HYPERPARAMS[algo], **(hyperparams or {})}
    gym.spec(env_id)  # unknown ids fail here with gymnasium's message
    factory = partial(make_env, env_id, env_kwargs, wrappers, max_episode_steps)
    factory().close()  # validate env kwargs and wrappers in this process (clear errors)

    out.mkdir(parents=True, exist_ok=True)
    vec_cls = SubprocVecEnv if n_envs > 1 else DummyVecEnv
    venv = make_vec_env(factory, n_envs=n_envs, seed=seed, vec_env_cls=vec_cls)
    eval_env = DummyVecEnv([factory])
    if normalize:
        venv = VecNormalize(venv, gamma=params.get("gamma", 0.99))
        eval_env = VecNormalize(eval_env, training=False, norm_reward=False)
    eval_env.seed(seed + 10_000)
    per_env = max(1, n_envs)
    callbacks = [
        EvalCallback(
            eval_env,
            n_eval_episodes=eval_episodes,
            eval_freq=max(1, eval_freq // per_env),
            best_model_save_path=str(out / "best"),
            log_path=str(out / "eval"),
            deterministic=True,
            verbose=0,
        ),
        CheckpointCallback(
            save_freq=max(1, checkpoint_freq // per_env),
            save_path=str(out / "checkpoints"),
            name_prefix="model",
            save_vecnormalize=normalize,
        ),
    ]
    model = getattr(sb3, algo.upper())(
        "MlpPolicy",
        venv,
        seed=seed,
        tensorboard_log=str(out / "tb"),
        device="cpu",
        verbose=0,
        **params,
    )
    digest = source_digest()  # at the start: the code the env workers import
    start = time.perf_counter()
    try:
        model.learn(total_timesteps=timesteps, callback=callbacks, progress_bar=progress_bar)
    finally:
        wall = time.perf_counter() - start
        model.save(out / "model.zip")
        if normalize:
            venv.save(str(out / VECNORM_NAME))
        config = {
            "env_id": env_id,
            "env_kwargs": env_kwargs,
            "wrappers": wrappers,
            "algo": algo,
            "timesteps": timesteps,
            "trained_timesteps": int(model.num_timesteps),
            "seed": seed,
            "n_envs": n_envs,
            "normalize": normalize,
            "max_episode_steps": max_episode_steps,
            "hyperparams": params,
            "wall_time_s": round(wall, 1),
            "impenv_version": impenv.__version__,
            "source_digest": digest,
            "sb3_version": sb3.__version__,
        }
        (out / CONFIG_NAME).write_text(json.dumps(config, indent=2))
        venv.close()
        eval_env.close()
    return out / "model.zip"


def build_parser() -> argparse.ArgumentParser:
    """The ``impenv-train`` argument parser."""
    p = argparse.ArgumentParser(prog="impenv-train", description="Train an SB3 policy on impenv.")
    p.add_argument("--env", default="impenv/AdmittanceHandle-v0")
    p.add_argument("--wrappers", nargs="*", default=[], help="intention and/or perception")
    p.add_argument("--wrapper-kwargs", default=None, help='JSON {"intention": {...}}')
    p.add_argument(
        "--env-kwargs", default=None, help='JSON for gym.make, e.g. {"human": "two_link"}'
    )
    p.add_argument("--algo", default="ppo", choices=ALGOS)
    p.add_argument("--timesteps", type=int, default=100_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--n-envs", type=int, default=2)
    p.add_argument("--out", type=Path, default=Path("runs/train"))
    p.add_argument("--hyperparams", default=None, help="JSON overriding the SB3 kwargs")
    p.add_argument("--eval-freq", type=int, default=10_000, help="total steps between evals")
    p.add_argument("--eval-episodes", type=int, default=2)
    p.add_argument("--checkpoint-freq", type=int, default=50_000)
    p.add_argument("--max-episode-steps", type=int, default=None)
    p.add_argument("--no-normalize", action="store_true", help="disable VecNormalize")
    p.add_argument("--no-progress", action="store_true", help="disable the progress bar")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``impenv-train``; bad input exits 2 with a one-line message."""
    args = build_parser().parse_args(argv)
    try:
        wrappers = _parse_wrappers(
            args.wrappers, json_object_arg(args.wrapper_kwargs, "--wrapper-kwargs")
        )
        path = train(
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
        )
    except (ValueError, TypeError, KeyError, FileNotFoundError, gym.error.Error) as exc:
        msg = " ".join(str(exc).split()) or type(exc).__name__
        print(f"impenv-train: error: {msg}", file=sys.stderr)
        return 2
    print(f"saved {path} and {path.parent / CONFIG_NAME}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
