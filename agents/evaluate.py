"""Evaluation episodes, metrics tables and the ``impenv-eval`` command.

``impenv-eval --env ID --policy passive|intention|oracle|surface_force|sb3:PATH --episodes N
[--env-kwargs JSON] [--policy-kwargs JSON] [--wrapper-kwargs JSON] [--seed S] [--max-steps K]
[--out DIR] [--plot] [--video]`` runs N episodes (seeds S, S+1, ...) and prints mean ± std of
the metrics in :mod:`agents.metrics`. ``--out DIR`` writes ``DIR/metrics.json`` (``episodes``:
one record per episode; ``summary``: per metric mean/std, plus the flat ``human_effort`` and
``deviation`` means on AdmittanceHandle) and ``DIR/metrics.csv``; ``--plot`` writes PNGs of the
first episode, ``--video`` a GIF of it rendered with ``render_mode="rgb_array"``.

The evaluation loop is the one documented place where a policy receives ground truth: before
every ``predict`` it calls ``policy.observe_info(info)`` (if the policy has that method) with the
``info`` of the latest ``reset``/``step``.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import impenv  # noqa: F401  (registers the environments)
from agents import metrics as M
from agents.controllers import env_config
from agents.policies import build_policy, json_object_arg
from impenv.contracts import HandleTruth, ProbeTruth, SensorBatch, concatenate

#: SurfaceForce scoring starts this long after the first true contact (s): the approach and the
#: force build-up are transients; the regulation while sliding is what is scored.
SURFACE_SETTLE_TIME = 0.5


@dataclass
class Episode:
    """Everything recorded in one episode (agent rate unless stated)."""

    seed: int
    obs: list[np.ndarray] = field(default_factory=list)  # T + 1 observations
    actions: list[np.ndarray] = field(default_factory=list)  # T actions in [-1, 1]
    rewards: list[float] = field(default_factory=list)
    infos: list[dict] = field(default_factory=list)  # T + 1 infos (reset first)
    frames: list[np.ndarray] = field(default_factory=list)  # rgb_array frames (optional)

    @property
    def kind(self) -> str:
        """``"handle"`` (AdmittanceHandle), ``"surface"`` (SlidingProbe/SurfaceForce) or other."""
        info = self.infos[0] if self.infos else {}
        if "x_d" in info:
            return "handle"
        if "surface_normal" in info:
            return "surface"
        return "other"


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
) -> Episode:
    """Run one episode of ``policy`` on ``env`` (reset with ``seed``) and record it.

    Calls ``policy.observe_info(info)`` before each ``predict`` (ground-truth hook) and passes
    ``episode_start=True`` on the first step. ``render_every > 0`` stores ``env.render()`` every
    that many steps (the env must have ``render_mode="rgb_array"``).
    """
    ep = Episode(seed=seed)
    obs, info = env.reset(seed=seed)
    ep.obs.append(np.array(obs))
    ep.infos.append(_snapshot(info))
    if render_every:
        ep.frames.append(env.render())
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
        ep.infos.append(_snapshot(info))
        if render_every and step % render_every == 0:
            ep.frames.append(env.render())
        if terminated or truncated:
            break
    return ep


def _stack(infos: Sequence[dict], key: str) -> np.ndarray:
    return np.concatenate([np.atleast_2d(np.asarray(i[key], dtype=np.float64)) for i in infos])


def handle_samples(ep: Episode, max_assist_force: float) -> dict[str, np.ndarray]:
    """Per-sensor-sample arrays of an AdmittanceHandle episode (reset sample excluded)."""
    steps = ep.infos[1:]
    sensor = concatenate([SensorBatch.of(i) for i in steps])
    truth = concatenate([HandleTruth.of(i) for i in steps])
    counts = [len(SensorBatch.of(i)) for i in steps]
    assist = np.repeat(np.asarray(ep.actions) * max_assist_force, counts, axis=0)
    return {
        "t": sensor.t,
        "position": sensor.position,
        "velocity": sensor.velocity,
        "acceleration": sensor.acceleration,
        "force": truth.force_true,
        "x_d": truth.x_d,
        "assist": assist,
    }


def surface_samples(ep: Episode) -> dict[str, np.ndarray]:
    """Per-sensor-sample ground truth of a SlidingProbe/SurfaceForce episode (reset excluded):
    true force (probe on surface, N), velocity (m/s), gap (m), normal and tangent."""
    steps = ep.infos[1:]
    truth = concatenate([ProbeTruth.of(i) for i in steps])
    counts = [len(ProbeTruth.of(i)) for i in steps]
    return {
        "t": truth.t,
        "force": truth.force,
        "velocity": truth.velocity,
        "gap": truth.gap,
        "normal": np.repeat(_stack(steps, "surface_normal"), counts, axis=0),
        "tangent": np.repeat(_stack(steps, "surface_tangent"), counts, axis=0),
    }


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


@dataclass
class Evaluation:
    """Result of :func:`evaluate`: per-episode records, their summary, the first episode."""

    records: list[dict]
    summary: dict
    kind: str
    first: Episode
    config: dict  # the env's configuration (``env.unwrapped.config``, if it has one)
    frame_fps: float  # frame rate of ``first.frames`` (Hz)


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
) -> Evaluation:
    """Score ``policy_spec`` on ``episodes`` episodes of ``env_id`` (seeds ``seed + i``)."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    kwargs = dict(env_kwargs or {})
    if video:
        kwargs["render_mode"] = "rgb_array"
    env = gym.make(env_id, **kwargs)
    try:
        policy, env = build_policy(policy_spec, env, policy_kwargs, wrapper_kwargs)
        records, first = [], None
        for i in range(episodes):
            ep = run_episode(
                env, policy, seed + i, max_steps, render_every if (video and i == 0) else 0
            )
            first = first or ep
            records.append({"episode": i, "seed": seed + i, **episode_metrics(ep, env)})
        metric_keys = [k for k in records[0] if k not in ("episode", "seed")]
        summary = M.summarize([{k: r[k] for k in metric_keys} for r in records])
        config = env_config(env)
        fps = 1.0 / (float(config.get("agent_dt", 0.01)) * render_every)
        return Evaluation(records, summary, first.kind, first, config, fps)
    finally:
        env.close()


def format_table(evaluation: Evaluation, title: str = "") -> str:
    """A plain-text table: metric, unit, mean ± std over episodes."""
    labels = {
        "handle": M.HANDLE_METRICS,
        "surface": M.SURFACE_METRICS,
    }.get(evaluation.kind, {})
    rows = []
    for key, stats in evaluation.summary.items():
        label, unit = labels.get(key, (key, "-"))
        rows.append((label, unit, f"{stats['mean']:.4g} ± {stats['std']:.2g}"))
    w0 = max(len(r[0]) for r in [*rows, ("metric", "", "")])
    w1 = max(len(r[1]) for r in [*rows, ("", "unit", "")])
    n = len(evaluation.records)
    lines = [title] if title else []
    lines.append(f"{'metric':<{w0}}  {'unit':<{w1}}  mean ± std over {n} episode(s)")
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


def write_video(frames: Sequence[np.ndarray], path: Path, fps: float) -> Path:
    """Write ``frames`` (uint8 H×W×3) as a looping GIF at ``fps`` (imageio) and return the path."""
    import imageio.v3 as iio

    if not frames or frames[0] is None:
        raise ValueError("no frames to write: the env returned none from render()")
    stack = np.stack([np.asarray(f, dtype=np.uint8) for f in frames])
    iio.imwrite(path, stack, duration=round(1000.0 / fps), loop=0)  # duration: ms per frame
    return path


def build_parser() -> argparse.ArgumentParser:
    """The ``impenv-eval`` argument parser."""
    p = argparse.ArgumentParser(
        prog="impenv-eval", description="Score a scripted or trained policy on an impenv env."
    )
    p.add_argument("--env", default="impenv/AdmittanceHandle-v0", help="Gymnasium env id")
    p.add_argument(
        "--policy",
        default="passive",
        help="passive | intention | oracle | surface_force | sb3:PATH",
    )
    p.add_argument("--episodes", type=int, default=1)
    p.add_argument(
        "--env-kwargs", default=None, help='JSON for gym.make, e.g. {"human": "two_link"}'
    )
    p.add_argument("--policy-kwargs", default=None, help="JSON controller gains")
    p.add_argument("--wrapper-kwargs", default=None, help="JSON kwargs of the policy's wrapper")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-steps", type=int, default=None, help="cap on steps per episode")
    p.add_argument("--out", type=Path, default=None, help="directory for metrics/plots/video")
    p.add_argument("--plot", action="store_true", help="write PNG plots of the first episode")
    p.add_argument("--video", action="store_true", help="write a GIF of the first episode")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``impenv-eval``; bad input exits 2 with a one-line message."""
    args = build_parser().parse_args(argv)
    try:
        if args.max_steps is not None and args.max_steps < 1:
            raise ValueError(f"--max-steps must be >= 1, got {args.max_steps}")
        env_kwargs = json_object_arg(args.env_kwargs, "--env-kwargs")
        policy_kwargs = json_object_arg(args.policy_kwargs, "--policy-kwargs")
        wrapper_kwargs = json_object_arg(args.wrapper_kwargs, "--wrapper-kwargs")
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
        )
    except (ValueError, TypeError, KeyError, FileNotFoundError, gym.error.Error) as exc:
        msg = " ".join(str(exc).split()) or type(exc).__name__
        print(f"impenv-eval: error: {msg}", file=sys.stderr)
        return 2
    title = f"{args.policy} on {args.env} {json.dumps(env_kwargs) if env_kwargs else ''}".strip()
    print(format_table(evaluation, title))
    out = args.out
    if (args.plot or args.video) and out is None:
        out = Path("impenv-eval-out")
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
        written = [out / "metrics.json", out / "metrics.csv"]
        if args.plot:
            from agents.plotting import plot_episode

            written += plot_episode(evaluation.first, out, evaluation.config)
        if args.video:
            gif = out / "episode.gif"
            written.append(write_video(evaluation.first.frames, gif, evaluation.frame_fps))
        print("wrote " + ", ".join(str(p) for p in written))
    return 0


if __name__ == "__main__":
    sys.exit(main())
