"""Evaluation episodes, metrics tables and the ``impenv-eval`` command.

``impenv-eval --env ID --policy SPEC --episodes N [...]`` runs N episodes (seeds S, S+1, ...)
and prints the metrics of :mod:`agents.metrics` (mean ± std over episodes; a single episode
prints its values without a spread). ``impenv-eval --help`` lists every option with its
default and describes the output folder; :data:`OUTPUT_LAYOUT` is that description.

The evaluation loop is the one documented place where a policy receives ground truth: before
every ``predict`` it calls ``policy.observe_info(info)`` (if the policy has that method) with the
``info`` of the latest ``reset``/``step``.
"""

from __future__ import annotations

import argparse
import csv
import difflib
import json
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import impenv  # noqa: F401  (registers the environments)
from agents import metrics as M
from agents.controllers import env_config
from agents.metrics import Episode, handle_samples, surface_samples
from agents.policies import SCRIPTED, build_policy, json_object_arg
from impenv.contracts import observation_layout

__all__ = [
    "OUTPUT_LAYOUT",
    "Episode",
    "Evaluation",
    "build_parser",
    "episode_metrics",
    "evaluate",
    "format_table",
    "handle_samples",
    "main",
    "run_episode",
    "surface_samples",
    "write_outputs",
]

#: SurfaceForce scoring starts this long after the first true contact (s): the approach and the
#: force build-up are transients; the regulation while sliding is what is scored.
SURFACE_SETTLE_TIME = 0.5
#: Policy specs that load a model file: prefix -> what PATH is.
MODEL_SPECS = {"sb3:": "an impenv-train output directory or model zip", "zoo:": "an rl-zoo3 model"}
DEFAULT_OUT = Path("impenv-eval-out")

OUTPUT_LAYOUT = """\
output folder (--out DIR; ./impenv-eval-out when --plot or --video is given without --out):
  metrics.json    the run's settings, one record per episode and a summary (per metric: mean,
                  std, n over episodes; flat human_effort/deviation means on AdmittanceHandle)
  metrics.csv     one row per episode (episode, seed, one column per metric)
  trajectory.png  (--plot) path in the plane and, per path repetition, the deviation x - x_d
                  in mm (with the estimate's error x^_d - x_d when the policy estimates x_d);
                  on SlidingProbe/SurfaceForce the probe path over the surface
  forces.png      (--plot) interaction and assistive force per axis / normal force and speed
  estimates.png   (--plot, policies with an estimator wrapper) estimates against the truth with
                  their 2-sigma band or bounds
  episode.gif     (--video) the first episode with time, scale bar, legend and force arrows
  episode.mp4     (--video) the same as MP4 when an ffmpeg encoder is available
dataset (--dataset NAME-vN): every episode as a Minari dataset in $MINARI_DATASETS_PATH/NAME-vN
  (default ~/.minari/datasets): observations, actions, rewards, terminations, truncations, and
  in the infos the per-step ground truth and the raw sensor samples; load it with
  minari.load_dataset("NAME-vN") and rebuild the SensorBatches with agents.dataset.sensor_batches.
All figures and the video show the first episode."""


def _snapshot(value: Any) -> Any:
    """Copy of an info value (dicts, lists and arrays copied) so later steps cannot alias it."""
    if isinstance(value, dict):
        return {k: _snapshot(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_snapshot(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.copy()
    return value


def run_episode(
    env: gym.Env,
    policy: Any,
    seed: int,
    max_steps: int | None = None,
    render_every: int = 0,
    meta: dict[str, Any] | None = None,
) -> Episode:
    """Run one episode of ``policy`` on ``env`` (reset with ``seed``) and record it.

    Calls ``policy.observe_info(info)`` before each ``predict`` (ground-truth hook) and passes
    ``episode_start=True`` on the first step. ``render_every > 0`` stores ``env.render()`` after
    the reset and every that many steps (the env must have ``render_mode="rgb_array"``).
    ``meta`` (env id, policy, variant) is stored for titles.
    """
    obs, info = env.reset(seed=seed)
    ep = Episode(seed=seed, layout=observation_layout(env, np.size(obs)), meta=dict(meta or {}))
    ep.obs.append(np.array(obs))
    ep.infos.append(_snapshot(info))
    if render_every:
        from agents.video import render_view

        ep.frames.append(env.render())
        ep.frame_steps.append(0)
        ep.meta["view"] = render_view(env)
    hook: Callable[[dict], None] | None = getattr(policy, "observe_info", None)
    state, start, step = None, True, 0
    while max_steps is None or step < max_steps:
        if hook is not None:
            hook(info)
        action, state = policy.predict(obs, state=state, episode_start=start, deterministic=True)
        start = False
        obs, reward, terminated, truncated, info = env.step(action)
        step += 1
        ep.obs.append(np.array(obs))
        ep.actions.append(np.array(action, dtype=np.float64))
        ep.rewards.append(float(reward))
        ep.terminations.append(bool(terminated))
        ep.truncations.append(bool(truncated))
        ep.infos.append(_snapshot(info))
        if render_every and step % render_every == 0:
            ep.frames.append(env.render())
            ep.frame_steps.append(step)
        if terminated or truncated:
            break
    return ep


def episode_metrics(ep: Episode, env: gym.Env) -> dict[str, float]:
    """The metrics of one episode: :data:`agents.metrics.HANDLE_METRICS` or SURFACE_METRICS."""
    cfg = env_config(env)
    ret = float(np.sum(ep.rewards))
    if ep.kind == "handle":
        s = handle_samples(ep, float(cfg.get("max_assist_force", 20.0)))
        return M.handle_metrics(
            s["t"],
            s["position"],
            s["velocity"],
            s["acceleration"],
            s["force"],
            s["x_d"],
            s["assist"],
            ret,
        )
    if ep.kind == "surface":
        s = surface_samples(ep)
        return M.surface_metrics(
            s["t"],
            normal_force=-np.sum(s["force"] * s["normal"], axis=1),
            tangential_speed=np.sum(s["velocity"] * s["tangent"], axis=1),
            in_contact=s["gap"] < 0.0,
            force_setpoint=float(cfg.get("force_setpoint", np.nan)),  # NaN: no set point
            speed_setpoint=float(cfg.get("speed_setpoint", np.nan)),
            episode_return=ret,
            settle_time=SURFACE_SETTLE_TIME,
        )
    return {"return": ret, "length": float(len(ep.rewards))}


def describe_variant(env: gym.Env, reset_info: dict) -> str:
    """The env variant for titles: human and preset, or surface material and angle."""
    base = env.unwrapped
    if hasattr(base, "human_name"):
        return f"human {base.human_name}, preset {getattr(base, 'preset', '?')}"
    if "material" in reset_info:
        return f"surface {reset_info['material']}, angle {float(reset_info.get('angle', 0)):g}°"
    return ""


@dataclass
class Evaluation:
    """Result of :func:`evaluate`: per-episode records, their summary, the first episode."""

    records: list[dict]
    summary: dict
    kind: str
    first: Episode
    config: dict  # the env's configuration (``env.unwrapped.config``, if it has one)
    frame_fps: float  # frame rate of ``first.frames`` (Hz)
    dataset_id: str | None = None  # the Minari dataset written, if any


def evaluate(
    env_id: str,
    policy_spec: str,
    episodes: int = 1,
    env_kwargs: dict | None = None,
    seed: int = 0,
    max_steps: int | None = None,
    policy_kwargs: dict | None = None,
    wrapper_kwargs: dict | None = None,
    video: bool = False,
    render_every: int = 4,
    *,
    trust_pickle: bool = False,
    dataset: str | None = None,
    dataset_description: str | None = None,
) -> Evaluation:
    """Score ``policy_spec`` on ``episodes`` episodes of ``env_id`` (seeds ``seed + i``).

    ``video`` renders the first episode every ``render_every`` steps. ``trust_pickle`` allows
    the policy loader to read pickled artefacts (only for files you trust). ``dataset``
    (``NAME-vN``) also records every episode as a Minari dataset (:mod:`agents.dataset`).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if render_every < 1:
        raise ValueError(f"render_every must be >= 1, got {render_every}")
    if dataset is not None:
        from agents.dataset import check_dataset_id

        check_dataset_id(dataset)
    kwargs = dict(env_kwargs or {})
    if video:
        kwargs["render_mode"] = "rgb_array"
    env = gym.make(env_id, **kwargs)
    try:
        extra = {"trust_pickle": True} if trust_pickle else {}
        policy, env = build_policy(policy_spec, env, policy_kwargs, wrapper_kwargs, **extra)
        records, first, buffers = [], None, []
        for i in range(episodes):
            meta = {"env_id": env_id, "policy": policy_spec}
            ep = run_episode(
                env, policy, seed + i, max_steps, render_every if (video and i == 0) else 0, meta
            )
            ep.meta["variant"] = describe_variant(env, ep.infos[0])
            first = first or ep
            records.append({"episode": i, "seed": seed + i, **episode_metrics(ep, env)})
            if dataset is not None:
                from agents.dataset import episode_buffer

                buffers.append(episode_buffer(ep, i, env.action_space))
        metric_keys = [k for k in records[0] if k not in ("episode", "seed")]
        summary = M.summarize([{k: r[k] for k in metric_keys} for r in records])
        config = env_config(env)
        fps = 1.0 / (float(config.get("agent_dt", 0.01)) * render_every)
        if dataset is not None:
            from agents.dataset import write_dataset

            write_dataset(
                dataset,
                buffers,
                env,
                algorithm_name=policy_spec,
                description=dataset_description
                or f"impenv-eval: {policy_spec} on {env_id} {json.dumps(env_kwargs or {})}, "
                f"seeds {seed}..{seed + episodes - 1}",
            )
        return Evaluation(records, summary, first.kind, first, config, fps, dataset)
    finally:
        env.close()


def format_table(evaluation: Evaluation, title: str = "") -> str:
    """A plain-text table: metric, unit, mean ± std over episodes (one episode: its value)."""
    labels = {
        "handle": M.HANDLE_METRICS,
        "surface": M.SURFACE_METRICS,
    }.get(evaluation.kind, {})
    n = len(evaluation.records)
    rows = []
    for key, stats in evaluation.summary.items():
        label, unit = labels.get(key, (key, "-"))
        value = f"{stats['mean']:.4g}"
        rows.append((label, unit, value if n == 1 else f"{value} ± {stats['std']:.2g}"))
    w0 = max(len(r[0]) for r in [*rows, ("metric", "", "")])
    w1 = max(len(r[1]) for r in [*rows, ("", "unit", "")])
    head = "value (1 episode)" if n == 1 else f"mean ± std over {n} episodes"
    lines = [title] if title else []
    lines.append(f"{'metric':<{w0}}  {'unit':<{w1}}  {head}")
    lines.append("-" * (w0 + w1 + 30))
    lines += [f"{a:<{w0}}  {b:<{w1}}  {c}" for a, b, c in rows]
    return "\n".join(lines)


def write_outputs(evaluation: Evaluation, out: Path, meta: dict) -> None:
    """Write ``metrics.json`` and ``metrics.csv`` to ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    summary = dict(evaluation.summary)
    for key in ("human_effort", "deviation", "normal_force_rms_error", "speed_error"):
        if key in evaluation.summary:
            summary[key] = evaluation.summary[key]["mean"]
            summary[f"{key}_std"] = evaluation.summary[key]["std"]
    payload = {**meta, "episodes": evaluation.records, "summary": summary}
    (out / "metrics.json").write_text(json.dumps(payload, indent=2, allow_nan=True))
    with (out / "metrics.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(evaluation.records[0]))
        writer.writeheader()
        writer.writerows(evaluation.records)


# ----------------------------------------------------------------------------- the CLI
def build_parser() -> argparse.ArgumentParser:
    """The ``impenv-eval`` argument parser (every option has help text and its default)."""

    class Formatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
        pass

    p = argparse.ArgumentParser(
        prog="impenv-eval",
        description="Score a scripted or trained policy on an impenv environment: print a "
        "metrics table and optionally write metrics, figures, a video and a Minari dataset.",
        epilog=OUTPUT_LAYOUT,
        formatter_class=Formatter,
    )
    p.add_argument(
        "--env",
        default="impenv/AdmittanceHandle-v0",
        metavar="ID",
        help="impenv Gymnasium id: impenv/AdmittanceHandle-v0, impenv/SlidingProbe-v0 or "
        "impenv/SurfaceForce-v0",
    )
    p.add_argument(
        "--policy",
        default="passive",
        metavar="SPEC",
        help="passive | intention | probing | oracle (AdmittanceHandle) | surface_force "
        "(SurfaceForce) | "
        "sb3:PATH (an impenv-train output directory or its model zip) | zoo:PATH (an rl-zoo3 "
        "model)",
    )
    p.add_argument("--episodes", type=int, default=1, metavar="N", help="number of episodes (>= 1)")
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        metavar="S",
        help="seed of the first episode; episode i uses seed + i",
    )
    p.add_argument(
        "--max-steps",
        type=int,
        default=None,
        metavar="K",
        help="cap on agent steps per episode (>= 1); None: the registered episode length",
    )
    p.add_argument(
        "--env-kwargs",
        default=None,
        metavar="JSON",
        help='JSON object for gym.make, e.g. \'{"human": "two_link", "preset": "high"}\'',
    )
    p.add_argument(
        "--policy-kwargs",
        default=None,
        metavar="JSON",
        help="JSON object of controller gains, e.g. '{\"stiffness\": 80}' (scripted policies)",
    )
    p.add_argument(
        "--wrapper-kwargs",
        default=None,
        metavar="JSON",
        help="JSON object for the policy's estimator wrapper (HumanIntention for intention, "
        "SurfacePerception for surface_force)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="output folder (see below); created if missing",
    )
    p.add_argument("--plot", action="store_true", help="write PNG figures of the first episode")
    p.add_argument(
        "--video", action="store_true", help="write a GIF (and an MP4) of the first episode"
    )
    p.add_argument(
        "--frame-every",
        type=int,
        default=4,
        metavar="K",
        help="with --video: one frame every this many agent steps (>= 1)",
    )
    p.add_argument(
        "--dataset",
        default=None,
        metavar="NAME-vN",
        help="also record every episode as a Minari dataset with this id (e.g. "
        "impenv/handle-intention-v0); needs the data extra (pip install 'impenv[data]')",
    )
    p.add_argument(
        "--trust-pickle",
        action="store_true",
        help="allow loading pickled model artefacts (they can run code: only for files you trust)",
    )
    return p


class UsageError(ValueError):
    """A bad command-line input, reported as one line with exit status 2."""


def _check_env_id(env_id: str) -> None:
    impenv_ids = sorted(
        k for k, s in gym.registry.items() if str(s.entry_point).startswith("impenv")
    )
    if env_id in impenv_ids:
        return
    close = difflib.get_close_matches(env_id, impenv_ids, n=1)
    hint = f"did you mean {close[0]}? " if close else ""
    what = "is not an impenv environment" if env_id in gym.registry else "is not registered"
    raise UsageError(f"--env {env_id} {what}; {hint}choose from {', '.join(impenv_ids)}")


def _check_policy(spec: str) -> None:
    for prefix, what in MODEL_SPECS.items():
        if spec.startswith(prefix):
            path = Path(spec[len(prefix) :])
            if not str(path) or not (path.exists() or path.with_name(path.name + ".zip").exists()):
                raise UsageError(
                    f"model file not found: {path} (give {what} after '{prefix}'; check the path)"
                )
            return
    if spec not in SCRIPTED:
        close = difflib.get_close_matches(spec, SCRIPTED, n=1)
        hint = f" (did you mean {close[0]}?)" if close else ""
        choices = [*SCRIPTED, *(f"{p}PATH" for p in MODEL_SPECS)]
        raise UsageError(f"unknown policy {spec!r}{hint}; choose from {choices}")


def check_out_dir(out: Path) -> None:
    """Refuse an output folder that cannot be created or written, without creating it."""
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a folder; give a folder path")
    probe = out
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise UsageError(
            f"--out {out} cannot be created: {probe} is a file, not a folder; give another path"
        )
    if not os.access(probe, os.W_OK | os.X_OK):
        raise UsageError(f"--out {out} is not writable ({probe} denies writing); give another path")


def check_args(args: argparse.Namespace) -> dict[str, dict]:
    """Validate every argument and path before any work; return the parsed JSON objects."""
    for name, value, low in (
        ("--episodes", args.episodes, 1),
        ("--seed", args.seed, 0),
        ("--max-steps", args.max_steps, 1),
        ("--frame-every", args.frame_every, 1),
    ):
        if value is not None and value < low:
            raise UsageError(f"{name} must be >= {low}, got {value}")
    parsed = {
        name: json_object_arg(getattr(args, name.strip("-").replace("-", "_")), name)
        for name in ("--env-kwargs", "--policy-kwargs", "--wrapper-kwargs")
    }
    if "render_mode" in parsed["--env-kwargs"]:
        raise UsageError("--env-kwargs must not set render_mode; use --video for frames")
    _check_env_id(args.env)
    _check_policy(args.policy)
    if args.out is not None or args.plot or args.video:
        check_out_dir(args.out or DEFAULT_OUT)
    if args.video:
        try:
            import imageio  # noqa: F401
            import pygame  # noqa: F401
        except ImportError as exc:
            raise UsageError(
                f"--video needs {exc.name}: pip install 'impenv[render,plot]'"
            ) from None
    if args.plot:
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            raise UsageError("--plot needs matplotlib: pip install 'impenv[plot]'") from None
    if args.dataset is not None:
        from agents.dataset import check_dataset_id

        check_dataset_id(args.dataset)
    return parsed


def _error(exc: BaseException) -> int:
    msg = " ".join(str(exc).split()) or type(exc).__name__
    print(f"impenv-eval: error: {msg}", file=sys.stderr)
    return 2


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``impenv-eval``; every bad input exits 2 with a one-line message."""
    args = build_parser().parse_args(argv)
    try:
        parsed = check_args(args)
        env_kwargs = parsed["--env-kwargs"]
        policy_kwargs = parsed["--policy-kwargs"]
        wrapper_kwargs = parsed["--wrapper-kwargs"]
        evaluation = evaluate(
            args.env,
            args.policy,
            args.episodes,
            env_kwargs,
            args.seed,
            args.max_steps,
            policy_kwargs,
            wrapper_kwargs,
            video=args.video,
            render_every=args.frame_every,
            trust_pickle=args.trust_pickle,
            dataset=args.dataset,
        )
    except (ValueError, TypeError, KeyError, FileNotFoundError, gym.error.Error) as exc:
        return _error(exc)
    title = f"{args.policy} on {args.env} {json.dumps(env_kwargs) if env_kwargs else ''}".strip()
    print(format_table(evaluation, title))
    out = args.out
    if (args.plot or args.video) and out is None:
        out = DEFAULT_OUT
    written: list[Path] = []
    try:
        if out is not None:
            meta = {
                "env": args.env,
                "policy": args.policy,
                "env_kwargs": env_kwargs,
                "policy_kwargs": policy_kwargs,
                "wrapper_kwargs": wrapper_kwargs,
                "seed": args.seed,
            }
            write_outputs(evaluation, out, meta)
            written += [out / "metrics.json", out / "metrics.csv"]
            if args.plot:
                from agents.plotting import plot_episode

                written += plot_episode(evaluation.first, out, evaluation.config)
            if args.video:
                from agents.video import write_videos

                written += write_videos(
                    evaluation.first, out, evaluation.frame_fps, evaluation.config
                )
    except OSError as exc:
        return _error(OSError(f"cannot write to --out {out}: {exc.strerror or exc}"))
    if evaluation.dataset_id is not None:
        print(
            f"dataset {evaluation.dataset_id}: load with minari.load_dataset("
            f"{evaluation.dataset_id!r})"
        )
    if written:
        print("wrote " + ", ".join(str(p) for p in written))
    return 0


if __name__ == "__main__":
    sys.exit(main())
