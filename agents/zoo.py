"""rl-zoo3 both ways: run the zoo's scripts on impenv ids, and score zoo-trained models.

``python -m agents.zoo train|enjoy|record_video ARGS...`` imports :mod:`impenv` (registering its
ids) and runs ``rl_zoo3.<command>`` with ``ARGS`` unchanged, so every zoo script finds the
impenv envs, including ``record_video``, which has no ``--gym-packages`` option::

    python -m agents.zoo train --algo ppo --env impenv/AdmittanceHandle-v0 \\
        --conf-file agents/hyperparams/ppo.yml -f logs
    python -m agents.zoo enjoy --algo ppo --env impenv/AdmittanceHandle-v0 -f logs --no-render
    python -m agents.zoo record_video --algo ppo --env impenv/AdmittanceHandle-v0 -f logs -n 500

Ready hyperparameter files (``agents/hyperparams``, :func:`hyperparams_file`): ``ppo.yml`` and
``sac.yml`` (the plain envs) and ``{ppo,sac}_intention.yml`` (AdmittanceHandle with
HumanIntention) / ``{ppo,sac}_perception.yml`` (SurfaceForce with SurfacePerception), all equal
to :data:`agents.train.DEFAULT_HYPERPARAMS`.

``build_policy("zoo:PATH", env, trust_pickle=True)`` (:func:`load_zoo`) scores a zoo model with
the project's metrics: PATH is the zoo run folder (``logs/ppo/impenv-AdmittanceHandle-v0_1``)
or a zip in it. The zoo saves SB3 zips and ``vecnormalize.pkl``, both pickles, so this path
requires ``trust_pickle=True``. The zoo keeps one ``vecnormalize.pkl``, written last by the
final model: with normalisation, only the final model can be scored faithfully, and
``best_model.zip`` / ``rl_model_*_steps.zip`` are refused.
"""

from __future__ import annotations

import ast
import runpy
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import yaml

from agents import model_io
from agents.policies import (
    ALGOS,
    WRAPPERS,
    PolicyError,
    SB3Policy,
    apply_wrappers,
)

COMMANDS = ("train", "enjoy", "record_video")
HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"
#: ``"module.Class"`` of each registered wrapper -> its :data:`agents.policies.WRAPPERS` name
_WRAPPER_NAMES = {f"{module}.{cls}": name for name, (module, cls) in WRAPPERS.items()}
_ORDERED_DICT_TAG = "tag:yaml.org,2002:python/object/apply:collections.OrderedDict"


def hyperparams_file(algo: str, wrapper: str | None = None) -> Path:
    """The ready rl-zoo3 file for ``algo`` (and a wrapper name: intention / perception)."""
    if algo not in ALGOS:
        raise ValueError(f"algo must be one of {ALGOS}, got {algo!r}")
    if wrapper is not None and wrapper not in WRAPPERS:
        raise ValueError(f"wrapper must be one of {sorted(WRAPPERS)} or None, got {wrapper!r}")
    return HYPERPARAMS_DIR / (f"{algo}.yml" if wrapper is None else f"{algo}_{wrapper}.yml")


class _ZooLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that also reads the zoo's ``OrderedDict`` tag (as a plain dict)."""


def _ordered_dict(loader: yaml.SafeLoader, node: yaml.Node) -> dict:
    pairs = loader.construct_sequence(node.value[0], deep=True) if node.value else []
    return {k: v for k, v in pairs}


_ZooLoader.add_constructor(_ORDERED_DICT_TAG, _ordered_dict)


def read_zoo_yaml(path: Path) -> dict:
    """A zoo ``config.yml`` / ``args.yml`` read safely (no Python objects built)."""
    try:
        data = yaml.load(path.read_text(), Loader=_ZooLoader)  # a SafeLoader subclass
    except FileNotFoundError:
        raise PolicyError(f"no {path.name} in {path.parent} (not an rl-zoo3 run folder?)") from None
    except yaml.YAMLError as exc:
        raise PolicyError(f"cannot read {path} safely: {' '.join(str(exc).split())}") from None
    if not isinstance(data, dict):
        raise PolicyError(f"{path} does not hold a mapping")
    return data


def zoo_wrappers(env_wrapper: Any) -> list[dict]:
    """The zoo's ``env_wrapper`` entry as :func:`agents.policies.apply_wrappers` items.

    Accepts the zoo's forms (``"module.Class"``, ``{"module.Class": {kwargs}}`` or a list of
    them), restricted to the impenv wrappers of :data:`agents.policies.WRAPPERS`.
    """
    if env_wrapper is None:
        return []
    items = env_wrapper if isinstance(env_wrapper, list) else [env_wrapper]
    out = []
    for item in items:
        if isinstance(item, str):
            path, kwargs = item, {}
        elif isinstance(item, dict) and len(item) == 1:
            path, kwargs = next(iter(item.items()))
            kwargs = dict(kwargs or {})
        else:
            raise PolicyError(f"unsupported env_wrapper entry {item!r}")
        if path not in _WRAPPER_NAMES:
            raise PolicyError(
                f"env_wrapper {path!r} is not an impenv wrapper; supported: "
                f"{sorted(_WRAPPER_NAMES)}"
            )
        out.append({"name": _WRAPPER_NAMES[path], "kwargs": kwargs})
    return out


def _normalize_setting(value: Any) -> bool:
    """Whether the zoo's ``normalize`` hyperparameter normalises observations."""
    if isinstance(value, str):
        try:
            value = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            raise PolicyError(f"cannot read the zoo normalize setting {value!r}") from None
    if isinstance(value, dict):
        return bool(value.get("norm_obs", True))
    return bool(value)


def _locate(path: str) -> tuple[Path, Path]:
    """(model zip, params folder) of a zoo run folder or a zip inside one."""
    p = Path(path)
    if p.is_dir():
        others = ("best_model.zip", "rl_model_")
        finals = sorted(z for z in p.glob("*.zip") if not z.name.startswith(others))
        if len(finals) != 1:
            raise PolicyError(
                f"{p} is not an rl-zoo3 run folder with one final model (found "
                f"{[z.name for z in finals]}); pass the zip"
            )
        model = finals[0]
    elif p.is_file():
        model = p
    else:
        raise PolicyError(f"zoo model not found: {path}")
    run = model.parent
    params = run / model.stem
    if not (params / "config.yml").is_file():
        found = [d for d in run.iterdir() if d.is_dir() and (d / "config.yml").is_file()]
        if len(found) != 1:
            raise PolicyError(f"no rl-zoo3 config.yml folder beside {model}")
        params = found[0]
    return model, params


def load_zoo(path: str, env: gym.Env, trust_pickle: bool = False) -> tuple[SB3Policy, gym.Env]:
    """An rl-zoo3 model for :func:`agents.evaluate.run_episode` and the env wrapped as in the
    zoo's training (``env_wrapper``); pickles, so only with ``trust_pickle=True``."""
    model_path, params = _locate(path)
    if not trust_pickle:
        raise model_io.refuse_pickle(model_path, "an rl-zoo3 (stable-baselines3) zip")
    hyper = read_zoo_yaml(params / "config.yml")
    args = read_zoo_yaml(params / "args.yml")
    algo = args.get("algo")
    if algo not in ALGOS:
        raise PolicyError(f"zoo run {params} used algo {algo!r}; supported: {ALGOS}")
    env_id = args.get("env")
    if env.spec is not None and env_id is not None and env.spec.id != env_id:
        raise PolicyError(f"zoo model was trained on {env_id}, the env is {env.spec.id}")
    stats = None
    if _normalize_setting(hyper.get("normalize", False)):
        if model_path.stem != params.name:
            raise PolicyError(
                f"{model_path.name} was trained with normalisation, but rl-zoo3 keeps only the "
                "final model's statistics (vecnormalize.pkl): score the final model "
                f"({params.name}.zip) or train without normalisation"
            )
        stats_path = params / "vecnormalize.pkl"
        if not stats_path.is_file():
            raise PolicyError(
                f"{model_path} was trained with normalisation but {stats_path} is missing"
            )
        stats = model_io.load_vecnormalize_pkl(stats_path, trust_pickle=True)
    env = apply_wrappers(env, zoo_wrappers(hyper.get("env_wrapper")))
    model = model_io.load_sb3_zip(model_path, algo, trust_pickle=True)
    if model.observation_space.shape != env.observation_space.shape:
        raise PolicyError(
            f"zoo model expects observations of shape {model.observation_space.shape}, the "
            f"wrapped env gives {env.observation_space.shape}"
        )
    return SB3Policy(model, stats), env


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m agents.zoo COMMAND ARGS``: run ``rl_zoo3.COMMAND`` with impenv registered."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in COMMANDS:
        print(
            f"usage: python -m agents.zoo {{{','.join(COMMANDS)}}} [rl-zoo3 arguments]; "
            "see python -m rl_zoo3.<command> --help",
            file=sys.stderr,
        )
        return 2
    import impenv  # noqa: F401  (registers the impenv ids in this interpreter)

    command, rest = argv[0], argv[1:]
    saved = sys.argv
    sys.argv = [f"rl_zoo3.{command}", *rest]
    try:
        runpy.run_module(f"rl_zoo3.{command}", run_name="__main__", alter_sys=True)
    except SystemExit as exc:
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else 1)
    finally:
        sys.argv = saved
    return 0


if __name__ == "__main__":
    sys.exit(main())
