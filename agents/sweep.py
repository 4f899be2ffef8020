"""Sweeps on Ray Tune with rliable statistics: the ``impenv-sweep`` command.

``impenv-sweep CONFIG.yaml [--address ADDR] [--out DIR] [--max-concurrent N] [--policies NAME...]
[--envs NAME...] [--seeds S...] [--timesteps N] [--time-budget SECONDS] [--dry-run]`` runs the
grid (policy × env variant × seed) of a YAML sweep file as Ray Tune trials (one CPU each;
``train.n_envs`` CPUs for a policy trained on subprocess envs), then aggregates the evaluation
metrics over seeds. ``--policies``, ``--envs``, ``--seeds`` and ``--timesteps`` run a reduced
version of the file (a subset of its grid, other seeds, a smaller budget); ``--time-budget``
replaces ``train.time_budget``, the wall-clock seconds after which each trial's training stops
(``agents.train``'s ``--time-budget``).
The policies are the scripted controllers (zero-training trials) and every (algorithm ×
training-wrapper) pair. Without ``--address`` a local Ray is started in-process (``num_cpus`` =
``--max-concurrent`` or the machine's cores) and shut down at the end; with it the sweep runs on
that cluster, whose nodes need impenv installed and must see ``--out`` (a shared file system).

Each trial is the same work as ``impenv-train`` + ``impenv-eval``: a trained policy is trained
with :func:`agents.train.train` into its trial folder (model, ``config.json``, normalisation,
TensorBoard, best model, checkpoints), then scored with :func:`agents.evaluate.evaluate`, which
writes ``metrics.json``/``metrics.csv`` beside it. Trial seed ``s`` trains with seed ``s`` and
evaluates ``evaluation.episodes`` episodes with seeds ``evaluation.seed + s * episodes + i``,
so every policy of one seed is scored on the same held-out episodes.

Output folder (``--out``, default ``runs/sweep/<name>``)::

    sweep.json                  the validated configuration
    trials/<policy>/<env>/seed_<s>/  one trial's artefacts (policy: ``passive``,
                                ``intention``, ``ppo-none``, ``ppo-intention``, ...)
    results.csv                 one row per trial: labels, per-trial means of every metric
    summary.md / .csv / .json   per (policy × wrapper × env) the IQM and mean over seeds with
                                rliable's 95 % stratified bootstrap intervals, the t interval
                                of the mean, and the seed count (see :mod:`agents.stats`)
    ray/                        Ray Tune's experiment folder

The YAML file (unknown keys and bad values exit 2 before Ray starts)::

    name: baselines                      # label of the output folder
    env: impenv/AdmittanceHandle-v0      # Gymnasium id
    env_kwargs:                          # env variant name -> gym.make keyword arguments
      impedance: {human: impedance}
    seeds: 3                             # n (0..n-1) or a list of distinct ints >= 0
    scripted: [passive, intention]       # names, or {policy, label, policy_kwargs, wrapper_kwargs}
    train:                               # optional
      algos: [ppo, sac]
      wrappers: [none, intention]        # per variant: none, a wrapper name or a list of names
      wrapper_kwargs: {intention: {}}
      hyperparams: {ppo: {}, sac: {}}    # SB3 keyword arguments over agents.train's defaults
      timesteps: 100000
      n_envs: 1
      normalize: true
      eval_freq: 10000
      eval_episodes: 2
      checkpoint_freq: 50000
      max_episode_steps: null
      vector: subproc                    # or batched (agents.vector; one CPU per trial)
      time_budget: null                  # s of training wall time per trial (null: none)
    evaluation: {episodes: 3, seed: 100000, max_steps: null}
    statistics: {metrics: [human_effort, deviation], reps: 5000, confidence: 0.95, seed: 0}
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import re
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import gymnasium as gym

from agents import metrics as M
from agents.policies import ALGOS, CONFIG_NAME, SCRIPTED, WRAPPERS

#: Environment variables set (unless already set) before Ray is imported: no usage reporting,
#: no ``uv run`` runtime-env hook (the machine may have no network).
RAY_ENV_DEFAULTS: dict[str, str] = {
    "RAY_USAGE_STATS_ENABLED": "0",
    "RAY_USAGE_STATS_PROMPT_ENABLED": "0",
    "RAY_ENABLE_UV_RUN_RUNTIME_ENV": "0",
}
#: Object store of the local Ray (bytes): trials exchange only small dicts.
OBJECT_STORE_BYTES = 100 * 1024 * 1024
#: Metric names per env kind (:attr:`agents.evaluate.Episode.kind`).
KIND_METRICS: dict[str, tuple[str, ...]] = {
    "handle": tuple(M.HANDLE_METRICS),
    "surface": tuple(M.SURFACE_METRICS),
    "other": ("return", "length"),
}
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


class SweepError(ValueError):
    """A sweep file or command line that cannot be run (one-line message)."""


@dataclass(frozen=True)
class PolicySpec:
    """One policy row of the grid: a scripted controller or an (algorithm, wrappers) pair."""

    kind: str  # "scripted" | "train"
    policy: str  # scripted name (agents.policies.SCRIPTED) or algorithm (ALGOS)
    label: str  # table name of the policy
    wrappers: tuple[str, ...] = ()  # training wrappers, applied in order (train only)
    policy_kwargs: dict = field(default_factory=dict)  # controller gains (scripted only)
    wrapper_kwargs: dict = field(default_factory=dict)  # scripted: its wrapper's; train: by name

    @property
    def wrapper(self) -> str:
        """Table name of the training wrappers (``none``), ``-`` for scripted policies."""
        if self.kind == "scripted":
            return "-"
        return "+".join(self.wrappers) or "none"

    @property
    def key(self) -> str:
        """Folder name: the label (scripted) or ``<label>-<wrapper>``."""
        return self.label if self.kind == "scripted" else f"{self.label}-{self.wrapper}"


@dataclass(frozen=True)
class TrainSpec:
    """Arguments of :func:`agents.train.train` shared by all trained policies."""

    timesteps: int = 100_000
    n_envs: int = 1
    hyperparams: dict = field(default_factory=dict)  # algo -> SB3 kwargs
    normalize: bool = True
    eval_freq: int = 10_000
    eval_episodes: int = 2
    checkpoint_freq: int = 50_000
    max_episode_steps: int | None = None
    vector: str = "subproc"  # agents.train vector mode: "subproc" or "batched"
    time_budget: float | None = None  # s of training wall time per trial (None: no budget)


@dataclass(frozen=True)
class EvalSpec:
    """Evaluation of every trial: ``episodes`` episodes from seed ``seed + s * episodes``."""

    episodes: int = 3
    seed: int = 100_000
    max_steps: int | None = None


@dataclass(frozen=True)
class StatsSpec:
    """Aggregation over seeds (:func:`agents.stats.aggregate`)."""

    metrics: tuple[str, ...] = ("human_effort", "deviation")
    reps: int = 5000
    confidence: float = 0.95
    seed: int = 0


@dataclass(frozen=True)
class SweepConfig:
    """A validated sweep file."""

    name: str
    env_id: str
    env_variants: dict[str, dict]  # name -> gym.make kwargs (insertion order = table order)
    seeds: tuple[int, ...]
    policies: tuple[PolicySpec, ...]
    train: TrainSpec
    evaluation: EvalSpec
    statistics: StatsSpec

    def trials(self) -> list[Trial]:
        """Every trial of the grid (policy-major, then env variant, then seed)."""
        return [
            Trial(p, e, self.env_variants[e], s)
            for p in self.policies
            for e in self.env_variants
            for s in self.seeds
        ]

    def cpus(self, policy: PolicySpec) -> int:
        """CPUs one trial of ``policy`` reserves (subprocess training envs: one each)."""
        subproc = policy.kind == "train" and self.train.vector == "subproc"
        return self.train.n_envs if subproc else 1

    def to_json(self) -> dict:
        """Plain-JSON form (also the ``sweep`` part of every trial's Tune config)."""
        d = asdict(self)
        d["policies"] = [asdict(p) for p in self.policies]
        return d


@dataclass(frozen=True)
class Trial:
    """One cell of the grid."""

    policy: PolicySpec
    env: str
    env_kwargs: dict
    seed: int

    @property
    def relpath(self) -> Path:
        """Folder of the trial under the sweep's output folder."""
        return Path("trials") / self.policy.key / self.env / f"seed_{self.seed}"


# ---------------------------------------------------------------------------------------------
# Validation


def _mapping(value: Any, path: str, allowed: Sequence[str]) -> dict:
    if not isinstance(value, Mapping):
        raise SweepError(f"{path or 'the file'} must be a mapping, got {type(value).__name__}")
    unknown = sorted(str(k) for k in value if k not in allowed)
    if unknown:
        raise SweepError(
            f"unknown key(s) {unknown} in {path or 'the top level'}; allowed: {sorted(allowed)}"
        )
    return dict(value)


def _int(value: Any, path: str, minimum: int, optional: bool = False) -> int | None:
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        what = f"an integer >= {minimum}" + (" or null" if optional else "")
        raise SweepError(f"{path} must be {what}, got {value!r}")
    return value


def _budget(value: Any, path: str) -> float | None:
    if value is None:
        return None
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    if not (ok and math.isfinite(value) and value > 0):
        raise SweepError(f"{path} must be a finite number of seconds > 0 or null, got {value!r}")
    return float(value)


def _name(value: Any, path: str) -> str:
    if not isinstance(value, str) or not _NAME.match(value):
        raise SweepError(
            f"{path} must be a name of letters, digits, '_', '.', '-' (a folder name), "
            f"got {value!r}"
        )
    return value


def _kwargs(value: Any, path: str) -> dict:
    if value is None:
        return {}
    if not isinstance(value, Mapping) or not all(isinstance(k, str) for k in value):
        raise SweepError(f"{path} must be a mapping of keyword arguments, got {value!r}")
    return dict(value)


def _seeds(value: Any, path: str = "seeds") -> tuple[int, ...]:
    if isinstance(value, int) and not isinstance(value, bool):
        return tuple(range(_int(value, path, 1)))
    if isinstance(value, list) and value:
        seeds = tuple(_int(s, f"{path}[{i}]", 0) for i, s in enumerate(value))
        if len(set(seeds)) != len(seeds):
            raise SweepError(f"{path} must be distinct, got {list(seeds)}")
        return seeds
    raise SweepError(f"{path} must be a count >= 1 or a non-empty list of ints, got {value!r}")


def _scripted(value: Any) -> list[PolicySpec]:
    if value is None:
        return []
    if not isinstance(value, list):
        raise SweepError(f"scripted must be a list, got {type(value).__name__}")
    specs = []
    for i, item in enumerate(value):
        path = f"scripted[{i}]"
        if isinstance(item, str):
            item = {"policy": item}
        item = _mapping(item, path, ("policy", "label", "policy_kwargs", "wrapper_kwargs"))
        policy = item.get("policy")
        if policy not in SCRIPTED:
            raise SweepError(f"{path}.policy must be one of {list(SCRIPTED)}, got {policy!r}")
        specs.append(
            PolicySpec(
                kind="scripted",
                policy=policy,
                label=_name(item.get("label", policy), f"{path}.label"),
                policy_kwargs=_kwargs(item.get("policy_kwargs"), f"{path}.policy_kwargs"),
                wrapper_kwargs=_kwargs(item.get("wrapper_kwargs"), f"{path}.wrapper_kwargs"),
            )
        )
    return specs


def _wrapper_variant(value: Any, path: str) -> tuple[str, ...]:
    names = [] if value == "none" else [value] if isinstance(value, str) else value
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise SweepError(f"{path} must be 'none', a wrapper name or a list of names, got {value!r}")
    unknown = sorted(set(names) - set(WRAPPERS))
    if unknown or len(set(names)) != len(names):
        raise SweepError(f"{path}: wrappers must be distinct names from {sorted(WRAPPERS)}")
    return tuple(names)


_TRAIN_KEYS = ("algos", "wrappers", "wrapper_kwargs", *(f for f in TrainSpec.__dataclass_fields__))


def _train(value: Any) -> tuple[list[PolicySpec], TrainSpec]:
    if value is None:
        return [], TrainSpec()
    d = _mapping(value, "train", _TRAIN_KEYS)
    algos = d.get("algos")
    if not isinstance(algos, list) or not algos or not set(algos) <= set(ALGOS):
        raise SweepError(f"train.algos must be a non-empty list from {list(ALGOS)}, got {algos!r}")
    if len(set(algos)) != len(algos):
        raise SweepError(f"train.algos must be distinct, got {algos}")
    raw_variants = d.get("wrappers", ["none"])
    if not isinstance(raw_variants, list) or not raw_variants:
        raise SweepError(f"train.wrappers must be a non-empty list, got {raw_variants!r}")
    variants = [_wrapper_variant(v, f"train.wrappers[{i}]") for i, v in enumerate(raw_variants)]
    if len(set(variants)) != len(variants):
        raise SweepError("train.wrappers lists the same variant twice")
    wrapper_kwargs = _kwargs(d.get("wrapper_kwargs"), "train.wrapper_kwargs")
    used = {n for v in variants for n in v}
    for name, kw in wrapper_kwargs.items():
        if name not in used:
            raise SweepError(f"train.wrapper_kwargs names {name!r}, used by no train.wrappers")
        _kwargs(kw, f"train.wrapper_kwargs.{name}")
    hyper = _kwargs(d.get("hyperparams"), "train.hyperparams")
    for algo, kw in hyper.items():
        if algo not in algos:
            raise SweepError(f"train.hyperparams names {algo!r}, not in train.algos {algos}")
        _kwargs(kw, f"train.hyperparams.{algo}")
    normalize = d.get("normalize", True)
    if not isinstance(normalize, bool):
        raise SweepError(f"train.normalize must be true or false, got {normalize!r}")
    vector = d.get("vector", TrainSpec.vector)
    if vector not in ("subproc", "batched"):
        raise SweepError(f"train.vector must be 'subproc' or 'batched', got {vector!r}")
    spec = TrainSpec(
        time_budget=_budget(d.get("time_budget"), "train.time_budget"),
        timesteps=_int(d.get("timesteps", TrainSpec.timesteps), "train.timesteps", 1),
        n_envs=_int(d.get("n_envs", TrainSpec.n_envs), "train.n_envs", 1),
        hyperparams={a: dict(kw) for a, kw in hyper.items()},
        normalize=normalize,
        eval_freq=_int(d.get("eval_freq", TrainSpec.eval_freq), "train.eval_freq", 1),
        eval_episodes=_int(
            d.get("eval_episodes", TrainSpec.eval_episodes), "train.eval_episodes", 1
        ),
        checkpoint_freq=_int(
            d.get("checkpoint_freq", TrainSpec.checkpoint_freq), "train.checkpoint_freq", 1
        ),
        max_episode_steps=_int(
            d.get("max_episode_steps"), "train.max_episode_steps", 1, optional=True
        ),
        vector=vector,
    )
    policies = [
        PolicySpec(
            kind="train",
            policy=algo,
            label=algo,
            wrappers=v,
            wrapper_kwargs={n: dict(wrapper_kwargs.get(n, {})) for n in v},
        )
        for algo in algos
        for v in variants
    ]
    return policies, spec


def _evaluation(value: Any) -> EvalSpec:
    d = _mapping(value or {}, "evaluation", tuple(EvalSpec.__dataclass_fields__))
    return EvalSpec(
        episodes=_int(d.get("episodes", EvalSpec.episodes), "evaluation.episodes", 1),
        seed=_int(d.get("seed", EvalSpec.seed), "evaluation.seed", 0),
        max_steps=_int(d.get("max_steps"), "evaluation.max_steps", 1, optional=True),
    )


def _statistics(value: Any) -> StatsSpec:
    d = _mapping(value or {}, "statistics", tuple(StatsSpec.__dataclass_fields__))
    names = d.get("metrics", list(StatsSpec.metrics))
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise SweepError(f"statistics.metrics must be a non-empty list of names, got {names!r}")
    confidence = d.get("confidence", StatsSpec.confidence)
    if (
        isinstance(confidence, bool)
        or not isinstance(confidence, int | float)
        or not 0.5 <= confidence < 1.0
    ):
        raise SweepError(f"statistics.confidence must be in [0.5, 1), got {confidence!r}")
    return StatsSpec(
        metrics=tuple(dict.fromkeys(names)),
        reps=_int(d.get("reps", StatsSpec.reps), "statistics.reps", 100),
        confidence=float(confidence),
        seed=_int(d.get("seed", StatsSpec.seed), "statistics.seed", 0),
    )


_TOP_KEYS = ("name", "env", "env_kwargs", "seeds", "scripted", "train", "evaluation", "statistics")


def parse_config(data: Any, default_name: str = "sweep") -> SweepConfig:
    """Validate the loaded YAML ``data`` (structure and values; no env is built)."""
    d = _mapping(data, "", _TOP_KEYS)
    env_id = d.get("env")
    if not isinstance(env_id, str):
        raise SweepError(f"env must be a Gymnasium id string, got {env_id!r}")
    raw_variants = d.get("env_kwargs", {"default": {}})
    if not isinstance(raw_variants, Mapping) or not raw_variants:
        raise SweepError("env_kwargs must be a non-empty mapping of variant name -> kwargs")
    variants = {
        _name(k, "env_kwargs key"): _kwargs(v, f"env_kwargs.{k}") for k, v in raw_variants.items()
    }
    scripted = _scripted(d.get("scripted"))
    trained, train = _train(d.get("train"))
    policies = (*scripted, *trained)
    if not policies:
        raise SweepError("the sweep has no policy: give scripted and/or train.algos")
    keys = [p.key for p in policies]
    dup = sorted({k for k in keys if keys.count(k) > 1})
    if dup:
        raise SweepError(f"policy names {dup} occur twice; give scripted entries a label")
    return SweepConfig(
        name=_name(d.get("name", default_name), "name"),
        env_id=env_id,
        env_variants=variants,
        seeds=_seeds(d.get("seeds", 3)),
        policies=policies,
        train=train,
        evaluation=_evaluation(d.get("evaluation")),
        statistics=_statistics(d.get("statistics")),
    )


def load_config(path: Path) -> SweepConfig:
    """Read and validate a sweep file (``SweepError`` with a one-line message)."""
    import yaml

    try:
        data = yaml.safe_load(Path(path).read_text())
    except OSError as exc:
        raise SweepError(f"cannot read {path}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise SweepError(f"{path} is not valid YAML{where}") from None
    return parse_config(data, default_name=Path(path).stem)


def restrict(
    cfg: SweepConfig,
    policies: Sequence[str] | None = None,
    envs: Sequence[str] | None = None,
    timesteps: int | None = None,
    time_budget: float | None = None,
    seeds: Sequence[int] | None = None,
) -> SweepConfig:
    """``cfg`` reduced to the named policies (folder names, e.g. ``ppo-none``) and env
    variants, with ``seeds``, ``train.timesteps`` / ``train.time_budget`` replaced; ``None`` keeps
    an axis whole (or the file's value)."""
    kept = cfg.policies
    if policies is not None:
        known = [p.key for p in cfg.policies]
        unknown = sorted(set(policies) - set(known))
        if unknown:
            raise SweepError(f"--policies {unknown} not in the sweep; choose from {known}")
        kept = tuple(p for p in cfg.policies if p.key in policies)
    variants = cfg.env_variants
    if envs is not None:
        unknown = sorted(set(envs) - set(variants))
        if unknown:
            raise SweepError(f"--envs {unknown} not in the sweep; choose from {list(variants)}")
        variants = {k: v for k, v in variants.items() if k in envs}
    train = cfg.train
    if timesteps is not None:
        if timesteps < 1:
            raise SweepError(f"--timesteps must be >= 1, got {timesteps}")
        train = replace(train, timesteps=timesteps)
    if time_budget is not None:
        train = replace(train, time_budget=_budget(time_budget, "--time-budget"))
    kept_seeds = cfg.seeds if seeds is None else _seeds(list(seeds), "--seeds")
    return replace(cfg, policies=kept, env_variants=variants, train=train, seeds=kept_seeds)


def check_buildable(cfg: SweepConfig, out: Path) -> None:
    """Build every (env variant × policy) once, check metric names, and run
    :func:`agents.train.validate` for every trained policy (which constructs its model): what
    would make a trial fail is reported before Ray starts. Nothing is written."""
    from agents.evaluate import Episode
    from agents.policies import build_policy

    try:
        gym.spec(cfg.env_id)
    except gym.error.Error as exc:
        raise SweepError(f"env: {exc}") from None
    for variant, kwargs in cfg.env_variants.items():
        where = f"env_kwargs.{variant}"
        try:
            env = gym.make(cfg.env_id, **kwargs)
            _, info = env.reset(seed=0)
            env.close()
        except (ValueError, TypeError, KeyError, gym.error.Error) as exc:
            raise SweepError(f"{where}: {_one_line(exc)}") from None
        kind = Episode(seed=0, infos=[info]).kind
        missing = [m for m in cfg.statistics.metrics if m not in KIND_METRICS[kind]]
        if missing:
            raise SweepError(
                f"statistics.metrics {missing} are not measured on {cfg.env_id} ({where}); "
                f"available: {list(KIND_METRICS[kind])}"
            )
        for p in cfg.policies:
            what = f"policy {p.key} on {where}"
            try:
                if p.kind == "scripted":
                    env = gym.make(cfg.env_id, **kwargs)
                    _, env = build_policy(p.policy, env, p.policy_kwargs, p.wrapper_kwargs)
                    env.close()
                else:
                    from agents.train import validate

                    tr = cfg.train
                    trial = Trial(p, variant, kwargs, cfg.seeds[0])
                    validate(
                        cfg.env_id, p.policy, tr.timesteps, out / trial.relpath, cfg.seeds[0],
                        tr.n_envs, kwargs, _wrapper_list(p), tr.hyperparams.get(p.policy),
                        tr.normalize, tr.eval_freq, tr.eval_episodes, tr.checkpoint_freq,
                        tr.max_episode_steps, False, tr.vector,
                    )  # fmt: skip
            except (ValueError, TypeError, KeyError, gym.error.Error) as exc:
                raise SweepError(f"{what}: {_one_line(exc)}") from None


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def _wrapper_list(policy: PolicySpec) -> list[dict]:
    return [{"name": n, "kwargs": dict(policy.wrapper_kwargs.get(n, {}))} for n in policy.wrappers]


# ---------------------------------------------------------------------------------------------
# One trial


def execute_trial(payload: Mapping[str, Any]) -> dict[str, Any]:
    """Train (if needed) and evaluate one trial; write its artefacts; return its result row.

    ``payload`` is the trial's Tune config: ``policy`` (a :class:`PolicySpec` as a dict),
    ``env`` (``{"name", "kwargs"}``), ``seed`` and ``sweep`` (``{"env_id", "out", "train",
    "evaluation"}``). Runs the same code as ``impenv-train`` and ``impenv-eval``.
    """
    from agents.evaluate import evaluate, write_outputs

    spec = dict(payload["policy"])
    spec["wrappers"] = tuple(spec["wrappers"])
    policy = PolicySpec(**spec)
    env, seed, sweep = payload["env"], int(payload["seed"]), payload["sweep"]
    trial = Trial(policy, env["name"], dict(env["kwargs"]), seed)
    out = Path(sweep["out"]) / trial.relpath
    ev = EvalSpec(**sweep["evaluation"])
    start = time.perf_counter()
    if policy.kind == "train":
        from agents.train import train

        tr = TrainSpec(**sweep["train"])
        model_dir = train(
            sweep["env_id"],
            policy.policy,
            tr.timesteps,
            out,
            seed=seed,
            n_envs=tr.n_envs,
            env_kwargs=trial.env_kwargs,
            wrappers=_wrapper_list(policy),
            hyperparams=tr.hyperparams.get(policy.policy),
            normalize=tr.normalize,
            eval_freq=tr.eval_freq,
            eval_episodes=tr.eval_episodes,
            checkpoint_freq=tr.checkpoint_freq,
            max_episode_steps=tr.max_episode_steps,
            progress_bar=False,
            vector=tr.vector,
            time_budget=tr.time_budget,
        )
        run_cfg = json.loads((out / CONFIG_NAME).read_text())
        training = {k: run_cfg[k] for k in ("trained_timesteps", "stopped_by")}
        policy_spec, policy_kwargs, wrapper_kwargs = f"sb3:{model_dir}", None, None
    else:
        training = {}
        policy_spec = policy.policy
        policy_kwargs, wrapper_kwargs = policy.policy_kwargs, policy.wrapper_kwargs
    trained = time.perf_counter()
    eval_seed = ev.seed + seed * ev.episodes
    evaluation = evaluate(
        sweep["env_id"],
        policy_spec,
        ev.episodes,
        trial.env_kwargs,
        eval_seed,
        ev.max_steps,
        policy_kwargs,
        wrapper_kwargs,
    )
    labels = {"policy": policy.label, "wrapper": policy.wrapper, "env": trial.env, "seed": seed}
    meta = {
        "env": sweep["env_id"],
        "policy": policy_spec,
        "env_kwargs": trial.env_kwargs,
        "policy_kwargs": policy_kwargs,
        "wrapper_kwargs": wrapper_kwargs,
        "seed": eval_seed,
        "trial": labels,
    }
    write_outputs(evaluation, out, meta)
    done = time.perf_counter()
    return {
        **labels,
        "trial_dir": str(out),
        "episodes": len(evaluation.records),
        "train_time_s": round(trained - start, 3),
        "eval_time_s": round(done - trained, 3),
        **training,
        **{k: float(v["mean"]) for k, v in evaluation.summary.items()},
    }


def _tune_trainable(config: dict) -> None:
    """Ray Tune function trainable: one trial, one report."""
    from ray import tune

    tune.report(execute_trial(config))


# ---------------------------------------------------------------------------------------------
# Ray


def ray_environment() -> None:
    """Set :data:`RAY_ENV_DEFAULTS` in ``os.environ`` (keeping values the user set)."""
    for key, value in RAY_ENV_DEFAULTS.items():
        os.environ.setdefault(key, value)


@dataclass
class SweepRun:
    """Results of :func:`run_sweep`: one row per finished trial, one line per failed trial."""

    rows: list[dict]
    failures: list[str]
    wall_time_s: float


def run_sweep(
    cfg: SweepConfig,
    out: Path,
    address: str | None = None,
    max_concurrent: int | None = None,
    num_cpus: int | None = None,
    verbose: int = 0,
) -> SweepRun:
    """Run every trial of ``cfg`` on Ray Tune, writing into ``out``; Ray is shut down at the end.

    Local Ray (no ``address``) gets ``num_cpus`` CPUs (default: ``max_concurrent`` or the
    machine's cores), no dashboard and a small object store. ``verbose`` is Tune's console
    verbosity (0: only one line per finished trial).
    """
    ray_environment()
    import ray
    from ray import tune

    out = Path(out).resolve()
    sweep = {
        "env_id": cfg.env_id,
        "out": str(out),
        "train": asdict(cfg.train),
        "evaluation": asdict(cfg.evaluation),
    }
    cpus = {p.key: cfg.cpus(p) for p in cfg.policies}

    def resources(config: dict) -> Any:
        return tune.PlacementGroupFactory([{"CPU": cpus[_policy_key(config["policy"])]}])

    param_space = {
        "policy": tune.grid_search([asdict(p) for p in cfg.policies]),
        "env": tune.grid_search([{"name": k, "kwargs": v} for k, v in cfg.env_variants.items()]),
        "seed": tune.grid_search(list(cfg.seeds)),
        "sweep": sweep,
    }
    common = {"include_dashboard": False, "logging_level": "warning"}
    start = time.perf_counter()
    if address:
        ray.init(address=address, **common)
    else:
        ray.init(
            address="local",
            num_cpus=num_cpus or max_concurrent or os.cpu_count() or 1,
            object_store_memory=OBJECT_STORE_BYTES,
            **common,
        )
    try:

        def trainable(config: dict) -> None:  # a fresh function: with_resources annotates it
            _tune_trainable(config)

        tuner = tune.Tuner(
            tune.with_resources(trainable, resources=resources),
            param_space=param_space,
            tune_config=tune.TuneConfig(
                max_concurrent_trials=max_concurrent,
                trial_name_creator=_trial_name,
                trial_dirname_creator=lambda t: _trial_name(t).replace("/", "_"),
            ),
            run_config=tune.RunConfig(
                name="tune",
                storage_path=str(out / "ray"),
                verbose=verbose,
                callbacks=[_progress_callback(len(cfg.trials()), cfg.statistics.metrics)],
                failure_config=tune.FailureConfig(max_failures=0),
            ),
        )
        grid = tuner.fit()
        rows, failures = [], []
        for result in grid:
            if result.error is not None:
                label = _config_name(result.config) if result.config else "?"
                failures.append(f"{label}: {_one_line(result.error)[:300]}")
            else:
                rows.append({k: v for k, v in result.metrics.items() if k in _ROW_KEYS})
    finally:
        ray.shutdown()
    return SweepRun(_ordered(rows, cfg), failures, time.perf_counter() - start)


def _config_name(config: Mapping[str, Any]) -> str:
    """``<policy>/<env>/seed_<s>`` of a trial's Tune config (its folder under ``trials/``)."""
    return f"{_policy_key(config['policy'])}/{config['env']['name']}/seed_{config['seed']}"


def _trial_name(trial: Any) -> str:
    return _config_name(trial.config)


def _progress_callback(n_trials: int, metrics: Sequence[str]) -> Any:
    """A Tune callback printing one line per finished or failed trial."""
    from ray import tune

    class Progress(tune.Callback):
        def __init__(self) -> None:
            self.done = 0

        def on_trial_result(self, iteration: int, trials: list, trial: Any, result: dict, **info):
            self.done += 1
            values = " ".join(f"{m}={result[m]:.4g}" for m in metrics if m in result)
            wall = result.get("train_time_s", 0.0) + result.get("eval_time_s", 0.0)
            print(
                f"[{self.done}/{n_trials}] {_trial_name(trial)} {wall:.1f} s {values}", flush=True
            )

        def on_trial_error(self, iteration: int, trials: list, trial: Any, **info):
            self.done += 1
            print(f"[{self.done}/{n_trials}] {_trial_name(trial)} FAILED", flush=True)

    return Progress()


def _policy_key(policy: Mapping[str, Any]) -> str:
    spec = dict(policy)
    spec["wrappers"] = tuple(spec["wrappers"])
    return PolicySpec(**spec).key


_LABELS = ("policy", "wrapper", "env", "seed")


_ROW_KEYS = {
    *_LABELS,
    *("trial_dir", "episodes", "train_time_s", "eval_time_s", "trained_timesteps", "stopped_by"),
    *(m for ms in KIND_METRICS.values() for m in ms),
}


def _ordered(rows: list[dict], cfg: SweepConfig) -> list[dict]:
    """``rows`` in grid order (policy, env variant, seed as in the file)."""
    order = {
        (t.policy.label, t.policy.wrapper, t.env, t.seed): i for i, t in enumerate(cfg.trials())
    }
    return sorted(rows, key=lambda r: order[(r["policy"], r["wrapper"], r["env"], r["seed"])])


# ---------------------------------------------------------------------------------------------
# Aggregation and tables


def summarize(rows: Sequence[Mapping[str, Any]], cfg: SweepConfig) -> list[dict]:
    """Per (policy × wrapper × env variant) group in grid order: for every metric of
    ``cfg.statistics`` the :func:`agents.stats.aggregate` over the group's seeds."""
    from agents.stats import aggregate

    st = cfg.statistics
    groups: dict[tuple[str, str, str], list[Mapping[str, Any]]] = {}
    for p in cfg.policies:
        for e in cfg.env_variants:
            groups[(p.label, p.wrapper, e)] = []
    for r in rows:
        groups[(r["policy"], r["wrapper"], r["env"])].append(r)
    summary = []
    for (policy, wrapper, env), members in groups.items():
        entry: dict[str, Any] = {
            "policy": policy,
            "wrapper": wrapper,
            "env": env,
            "env_kwargs": cfg.env_variants[env],
            "seeds": [r["seed"] for r in members],
            "n_missing": len(cfg.seeds) - len(members),
            "metrics": {},
        }
        for m in st.metrics:
            values = [float(r[m]) for r in members if m in r]
            if not any(math.isfinite(v) for v in values):  # no trial, or all NaN/inf
                entry["metrics"][m] = None if not values else {"n": 0, "per_seed": values}
                continue
            agg = aggregate(values, reps=st.reps, confidence=st.confidence, seed=st.seed)
            entry["metrics"][m] = {
                "n": agg.n,
                "n_nonfinite": agg.n_nonfinite,
                "iqm": agg.iqm.value,
                "iqm_ci": [agg.iqm.low, agg.iqm.high],
                "mean": agg.mean.value,
                "mean_ci": [agg.mean.low, agg.mean.high],
                "mean_t_ci": [agg.mean_t.low, agg.mean_t.high],
                "std": agg.std,
                "per_seed": values,
            }
        summary.append(entry)
    return summary


def _label_unit(metric: str) -> tuple[str, str, float]:
    """Short label, display unit and display scale of a metric (metres shown in mm)."""
    _, unit = {**M.SURFACE_METRICS, **M.HANDLE_METRICS}.get(metric, (metric, "-"))
    short = metric.replace("_", " ")
    if unit == "m":
        return short, "mm", 1e3
    return short, unit, 1.0


def _fmt(value: float | None, scale: float) -> str:
    if value is None or not math.isfinite(value):
        return "–"
    return f"{value * scale:.4g}"


def _fmt_ci(ci: Sequence[float | None], scale: float) -> str:
    if ci[0] is None:
        return "[–]"
    return f"[{_fmt(ci[0], scale)}, {_fmt(ci[1], scale)}]"


def markdown_table(summary: Sequence[Mapping[str, Any]], cfg: SweepConfig) -> str:
    """The summary as a Markdown table: per metric the IQM and the mean with their stratified
    bootstrap intervals ``[low, high]``, and the mean's Student-t interval ``t[low, high]``."""
    pct = f"{cfg.statistics.confidence * 100:g} %"
    head = ["policy", "wrapper", "env", "seeds"]
    for m in cfg.statistics.metrics:
        label, unit, _ = _label_unit(m)
        head += [f"{label} IQM ({unit}) [{pct} CI]", f"{label} mean ({unit}) [{pct} CI] t[CI]"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for g in summary:
        cells = [g["policy"], g["wrapper"], g["env"], str(len(g["seeds"]))]
        for m in cfg.statistics.metrics:
            s, (_, _, scale) = g["metrics"][m], _label_unit(m)
            if s is None or s["n"] == 0:
                cells += ["–", "–"]
                continue
            cells += [
                f"{_fmt(s['iqm'], scale)} {_fmt_ci(s['iqm_ci'], scale)}",
                f"{_fmt(s['mean'], scale)} {_fmt_ci(s['mean_ci'], scale)} "
                f"t{_fmt_ci(s['mean_t_ci'], scale)}",
            ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _csv_rows(summary: Sequence[Mapping[str, Any]], cfg: SweepConfig) -> list[dict]:
    rows = []
    for g in summary:
        row: dict[str, Any] = {
            "policy": g["policy"],
            "wrapper": g["wrapper"],
            "env": g["env"],
            "env_kwargs": json.dumps(g["env_kwargs"], sort_keys=True),
            "n_seeds": len(g["seeds"]),
            "n_missing": g["n_missing"],
        }
        for m in cfg.statistics.metrics:
            s = g["metrics"][m] or {}
            row[f"{m}_iqm"] = s.get("iqm")
            row[f"{m}_iqm_low"], row[f"{m}_iqm_high"] = s.get("iqm_ci", [None, None])
            row[f"{m}_mean"] = s.get("mean")
            row[f"{m}_mean_low"], row[f"{m}_mean_high"] = s.get("mean_ci", [None, None])
            row[f"{m}_mean_t_low"], row[f"{m}_mean_t_high"] = s.get("mean_t_ci", [None, None])
            row[f"{m}_std"] = s.get("std")
        rows.append(row)
    return rows


def write_tables(
    rows: Sequence[Mapping[str, Any]],
    summary: Sequence[Mapping[str, Any]],
    cfg: SweepConfig,
    out: Path,
    meta: Mapping[str, Any],
) -> list[Path]:
    """Write ``results.csv`` (per trial) and ``summary.md/.csv/.json``; return the paths."""
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / n for n in ("results.csv", "summary.md", "summary.csv", "summary.json")]
    if rows:
        keys = list(dict.fromkeys(k for r in rows for k in r))
        with paths[0].open("w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=keys)
            writer.writeheader()
            writer.writerows(rows)
    else:
        paths[0].write_text("")
    paths[1].write_text(markdown_table(summary, cfg) + "\n")
    table = _csv_rows(summary, cfg)
    with paths[2].open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(table[0]))
        writer.writeheader()
        writer.writerows(table)
    payload = {**meta, "config": cfg.to_json(), "groups": list(summary), "trials": list(rows)}
    paths[3].write_text(json.dumps(payload, indent=2))
    return paths


# ---------------------------------------------------------------------------------------------
# Command line


def build_parser() -> argparse.ArgumentParser:
    """The ``impenv-sweep`` argument parser."""
    p = argparse.ArgumentParser(
        prog="impenv-sweep",
        description="Run a sweep file's grid as Ray Tune trials and tabulate IQM/mean with "
        "bootstrap confidence intervals over seeds.",
        epilog="Output: DIR/trials/<policy>/<env>/seed_<s>/ (model, config.json, metrics.json), "
        "DIR/results.csv, DIR/summary.{md,csv,json}, DIR/ray/. The file format is described in "
        "agents/sweep.py and agents/sweeps/*.yaml.",
    )
    p.add_argument("config", type=Path, help="sweep YAML file")
    p.add_argument(
        "--address",
        default=None,
        help="Ray cluster address (e.g. ray://host:10001 or host:6379); default: start a "
        "local Ray in-process",
    )
    p.add_argument(
        "--out", type=Path, default=None, help="output folder (default: runs/sweep/<name>)"
    )
    p.add_argument(
        "--max-concurrent",
        type=int,
        default=None,
        help="most trials at once (default: as many as the CPUs allow; local Ray gets this "
        "many CPUs)",
    )
    p.add_argument(
        "--policies",
        nargs="+",
        default=None,
        metavar="NAME",
        help="run only these policies (folder names: passive, intention, ppo-none, "
        "ppo-intention, ...); default: all",
    )
    p.add_argument(
        "--envs", nargs="+", default=None, metavar="NAME", help="run only these env variants"
    )
    p.add_argument(
        "--seeds",
        nargs="+",
        type=int,
        default=None,
        metavar="S",
        help="run these seeds instead of the file's (distinct ints >= 0)",
    )
    p.add_argument(
        "--timesteps", type=int, default=None, help="override train.timesteps (reduced budgets)"
    )
    p.add_argument(
        "--time-budget",
        type=float,
        default=None,
        metavar="SECONDS",
        help="override train.time_budget: each trial's training stops after this much "
        "wall-clock time",
    )
    p.add_argument(
        "--dry-run", action="store_true", help="validate and list the trials; start nothing"
    )
    return p


def check_address(address: str, timeout: float = 5.0) -> None:
    """A ``host:port`` or ``ray://host:port`` cluster address must accept a TCP connection within
    ``timeout`` seconds (Ray itself retries an unreachable address for minutes); ``auto`` is
    left to Ray."""
    import socket

    if address == "auto":
        return
    hostport = address.removeprefix("ray://")
    host, sep, port = hostport.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise SweepError(f"--address {address}: expected host:port, ray://host:port or auto")
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=timeout).close()
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        msg = f"--address {address}: cannot connect to {host}:{port} ({reason})"
        raise SweepError(msg) from None


def _check_out(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SweepError(f"--out {out}: cannot create ({exc.strerror})") from None
    if not os.access(out, os.W_OK):
        raise SweepError(f"--out {out}: not writable")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``impenv-sweep``: bad input exits 2 with one line, failed trials 1."""
    args = build_parser().parse_args(argv)
    try:
        if args.max_concurrent is not None and args.max_concurrent < 1:
            raise SweepError(f"--max-concurrent must be >= 1, got {args.max_concurrent}")
        cfg = restrict(
            load_config(args.config),
            args.policies,
            args.envs,
            args.timesteps,
            args.time_budget,
            args.seeds,
        )
        out = args.out if args.out is not None else Path("runs/sweep") / cfg.name
        check_buildable(cfg, out)
        trials = cfg.trials()
        cpus_needed = max(cfg.cpus(p) for p in cfg.policies)
        if args.address is None and args.max_concurrent is not None:
            if cpus_needed > args.max_concurrent:
                raise SweepError(
                    f"a trial needs {cpus_needed} CPUs (train.n_envs) but local Ray gets "
                    f"--max-concurrent {args.max_concurrent}"
                )
        if not args.dry_run:
            _check_out(out)
            if args.address is not None:
                check_address(args.address)
    except SweepError as exc:
        print(f"impenv-sweep: error: {exc}", file=sys.stderr)
        return 2
    if args.dry_run:
        print(f"{len(trials)} trial(s) of {cfg.name} on {cfg.env_id}:")
        for t in trials:
            print(f"  {t.relpath.as_posix()}  cpus={cfg.cpus(t.policy)}")
        return 0
    (out / "sweep.json").write_text(json.dumps(cfg.to_json(), indent=2))
    try:
        run = run_sweep(cfg, out, args.address, args.max_concurrent)
    except ConnectionError as exc:  # reachable but not a Ray head (or it went away)
        print(f"impenv-sweep: error: --address {args.address}: {_one_line(exc)}", file=sys.stderr)
        return 2
    summary = summarize(run.rows, cfg)
    meta = {
        "command": " ".join(["impenv-sweep", *(argv if argv is not None else sys.argv[1:])]),
        "wall_time_s": round(run.wall_time_s, 1),
        "n_trials": len(trials),
        "failures": run.failures,
    }
    paths = write_tables(run.rows, summary, cfg, out, meta)
    print(markdown_table(summary, cfg))
    print(f"{len(run.rows)}/{len(trials)} trial(s) in {run.wall_time_s:.0f} s; wrote")
    print("\n".join(f"  {p}" for p in paths))
    for line in run.failures:
        print(f"impenv-sweep: trial failed: {line}", file=sys.stderr)
    return 1 if run.failures else 0


if __name__ == "__main__":
    sys.exit(main())
