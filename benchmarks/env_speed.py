"""Env steps per second and real-time factor, next to Pendulum-v1 measured in the same run.

Run: ``python benchmarks/env_speed.py [--seconds 3]``. Every env is created with
``gym.make(..., disable_env_checker=True)`` (TimeLimit and OrderEnforcing wrappers included,
random actions, resets on truncation) and timed with
``gymnasium.utils.performance.benchmark_step`` on one core. Real-time factor = simulated seconds
per wall-clock second = steps/s × agent step (s). Targets (one core, 10 physics substeps per
step): impedance human ≥ 5,000 steps/s, two-link arm ≥ 2,000 steps/s.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import gymnasium as gym
from gymnasium.utils.performance import benchmark_step

import impenv  # noqa: F401  (registers the envs)


@dataclass
class Row:
    label: str
    env_id: str
    kwargs: dict
    target: float | None  # steps/s budget, None for the reference


ROWS = [
    Row("Pendulum-v1 (reference)", "Pendulum-v1", {}, None),
    Row(
        "AdmittanceHandle impedance/low", "impenv/AdmittanceHandle-v0", {"human": "impedance"}, 5000
    ),
    Row(
        "AdmittanceHandle impedance/high",
        "impenv/AdmittanceHandle-v0",
        {"human": "impedance", "preset": "high"},
        5000,
    ),
    Row("AdmittanceHandle two_link/low", "impenv/AdmittanceHandle-v0", {"human": "two_link"}, 2000),
    Row(
        "AdmittanceHandle two_link/high",
        "impenv/AdmittanceHandle-v0",
        {"human": "two_link", "preset": "high"},
        2000,
    ),
    Row("SlidingProbe-v0", "impenv/SlidingProbe-v0", {}, 2000),
    Row("SurfaceForce-v0", "impenv/SurfaceForce-v0", {}, 2000),
]


def agent_dt(env: gym.Env) -> float:
    """Simulated seconds per env step."""
    base = env.unwrapped
    if "agent_dt" in getattr(base, "config", {}):
        return float(base.config["agent_dt"])
    if hasattr(base, "dt"):
        return float(base.dt)
    return 1.0 / float(base.metadata["render_fps"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="timing per env (s)")
    args = parser.parse_args()
    header = (
        f"{'env':34s} {'steps/s':>10s} {'dt (s)':>8s} {'x real time':>12s} "
        f"{'target':>8s} {'ok':>4s}"
    )
    print(header)
    print("-" * len(header))
    ref = None
    for row in ROWS:
        try:
            env = gym.make(row.env_id, disable_env_checker=True, **row.kwargs)
        except Exception as e:  # an env of another module may not exist yet
            print(f"{row.label:34s} unavailable: {type(e).__name__}: {e}")
            continue
        sps = benchmark_step(env, target_duration=args.seconds, seed=0)
        dt = agent_dt(env)
        env.close()
        ref = sps if ref is None else ref
        target = f"{row.target:8.0f}" if row.target else f"{'-':>8s}"
        ok = ("yes" if sps >= row.target else "NO") if row.target else "-"
        print(f"{row.label:34s} {sps:10.0f} {dt:8.3f} {sps * dt:12.1f} {target} {ok:>4s}")
    if ref is not None:
        print(f"(Pendulum-v1 reference measured in this run: {ref:.0f} steps/s)")


if __name__ == "__main__":
    main()
