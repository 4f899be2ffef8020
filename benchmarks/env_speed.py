"""Env steps per second, batched vector env and PPO throughput, as ratios measured in one run.

Run: ``python benchmarks/env_speed.py [--window 0.1] [--rounds 11] [--ppo-rounds 4] [--no-ppo]
[--only TEXT]`` (``--only``: just the rows whose label contains TEXT).

Method (robust on a shared, noisy machine): in every round each ratio row is measured as
reference, candidate, candidate, reference (short windows back to back, so that a load
drifting over the four cancels) and each absolute row once; rounds repeat in rotated row order.
Each row reports the median over rounds of the ratio (or steps/s), the spread [min, max] of
the rounds, and yes/no against its budget; PPO runs alternate subprocess and batched. Single
envs are ``gym.make(..., disable_env_checker=True)`` (time limit included) stepped with a
random action drawn every step (as ``gymnasium.utils.performance.benchmark_step`` does) and
reset on truncation; vector envs autoreset and draw one batched action per vector step.
Steps/s of a vector env count sub-env steps (N per vector step). One row repeats the Pendulum
comparison with pre-drawn actions (the pure step cost of both).

Budgets: AdmittanceHandle impedance human ≥ 5,000 steps/s and two-link ≥ 2,000 (one core),
SlidingProbe and SurfaceForce ≥ 2,000; the batched AdmittanceHandle (N = 64, impedance human)
≥ 10× the single env and ≥ 2× Pendulum-v1; the batched SurfaceForce (N = 64) ≥ 10× the
single SurfaceForce; batched env + batched HumanIntention ≥ 5× the
single wrapped env; PPO + HumanIntention trained on the batched env (``agents.vector``,
64 sub-envs) ≥ 5× the subprocess path of ``impenv-train`` (2 ``SubprocVecEnv`` workers), same
PPO hyperparameters and rollout size.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small matrices: one BLAS thread

import gymnasium as gym
import numpy as np

import impenv  # noqa: F401  (registers the envs)

HANDLE = "impenv/AdmittanceHandle-v0"
SURFACE = "impenv/SurfaceForce-v0"
N_BATCH = 64


class SingleMeter:
    """Steps/s of one env, reset on termination or truncation.

    ``sample``: a random action is drawn from the action space every step (the convention of
    ``gymnasium.utils.performance.benchmark_step``, which the Pendulum-v1 reference of this
    benchmark has always used); otherwise ``n_actions`` pre-drawn actions are cycled (pure step
    cost).
    """

    n_actions = 256

    def __init__(self, make: Callable[[], gym.Env], sample: bool = True) -> None:
        self.env = make()
        self.env.reset(seed=0)
        self.env.action_space.seed(0)
        self.sample = sample

    def _step(self, action) -> int:
        """One step; the number of env steps it counts."""
        _, _, te, tr, _ = self.env.step(action)
        if te or tr:
            self.env.reset()
        return 1

    def run(self, seconds: float) -> float:
        space = self.env.action_space
        actions = [space.sample() for _ in range(self.n_actions)]
        steps, t0 = 0, time.perf_counter()
        while True:
            for a in actions:
                steps += self._step(space.sample() if self.sample else a)
            dt = time.perf_counter() - t0
            if dt >= seconds:
                return steps / dt

    def close(self) -> None:
        self.env.close()


class VectorMeter(SingleMeter):
    """Sub-env steps/s of a vector env (autoreset); ``sample`` as :class:`SingleMeter` (one
    draw of the batched action space per vector step)."""

    n_actions = 16

    def _step(self, action) -> int:
        self.env.step(action)
        return self.env.num_envs


def _batched(env_id: str = HANDLE, **kwargs):
    return lambda: gym.make_vec(
        env_id, num_envs=N_BATCH, vectorization_mode="vector_entry_point", **kwargs
    )


def _batched_intention():
    from impenv.wrappers.batched import BatchedHumanIntention

    return BatchedHumanIntention(_batched()())


def _single_intention():
    from impenv.wrappers.human_intention import HumanIntention

    return HumanIntention(gym.make(HANDLE, disable_env_checker=True))


def _single(env_id: str, **kwargs):
    return lambda: gym.make(env_id, disable_env_checker=True, **kwargs)


ENV_METERS: dict[str, tuple[type, Callable] | tuple[type, Callable, bool]] = {
    "pendulum": (SingleMeter, _single("Pendulum-v1")),
    "imp_low": (SingleMeter, _single(HANDLE, human="impedance")),
    "imp_high": (SingleMeter, _single(HANDLE, human="impedance", preset="high")),
    "arm_low": (SingleMeter, _single(HANDLE, human="two_link")),
    "arm_high": (SingleMeter, _single(HANDLE, human="two_link", preset="high")),
    "probe": (SingleMeter, _single("impenv/SlidingProbe-v0")),
    "surface": (SingleMeter, _single(SURFACE)),
    "batched_imp": (VectorMeter, _batched()),
    "batched_arm": (VectorMeter, _batched(human="two_link")),
    "batched_surface": (VectorMeter, _batched(SURFACE)),
    "single_intention": (SingleMeter, _single_intention),
    "batched_intention": (VectorMeter, _batched_intention),
    # pure step cost: pre-drawn actions
    "pendulum_pre": (SingleMeter, _single("Pendulum-v1"), False),
    "batched_imp_pre": (VectorMeter, _batched(), False),
}


@dataclass
class Row:
    label: str
    candidate: str
    reference: str | None  # None: absolute steps/s
    budget: float | None  # steps/s (absolute) or ratio; None: reported only


ROWS = [
    Row("Pendulum-v1 (reference)", "pendulum", None, None),
    Row("AdmittanceHandle impedance/low", "imp_low", None, 5000),
    Row("AdmittanceHandle impedance/high", "imp_high", None, 5000),
    Row("AdmittanceHandle two_link/low", "arm_low", None, 2000),
    Row("AdmittanceHandle two_link/high", "arm_high", None, 2000),
    Row("SlidingProbe-v0", "probe", None, 2000),
    Row("SurfaceForce-v0", "surface", None, 2000),
    Row("single envs / Pendulum: impedance/low", "imp_low", "pendulum", None),
    Row("single envs / Pendulum: SurfaceForce", "surface", "pendulum", None),
    Row(f"batched N={N_BATCH} impedance / single", "batched_imp", "imp_low", 10.0),
    Row(f"batched N={N_BATCH} impedance / Pendulum", "batched_imp", "pendulum", 2.0),
    Row(f"batched N={N_BATCH} two_link / single", "batched_arm", "arm_low", None),
    Row(f"batched N={N_BATCH} SurfaceForce / single", "batched_surface", "surface", 10.0),
    Row("batched + HumanIntention / single wrapped", "batched_intention", "single_intention", 5.0),
    Row("  same, pre-drawn actions: batched / Pendulum", "batched_imp_pre", "pendulum_pre", None),
]


def _rounds(meters: dict, rounds: int, window: float) -> dict[str, list[float]]:
    """Steps/s of every meter, ``rounds`` times, in rotated order."""
    names = list(meters)
    out: dict[str, list[float]] = {n: [] for n in names}
    for r in range(rounds):
        k = r % len(names)
        for name in names[k:] + names[:k]:  # rotated order
            out[name].append(meters[name].run(window))
    return out


def _abba(ref: Any, cand: Any, window: float) -> float:
    """Candidate / reference steps/s measured reference, candidate, candidate, reference:
    a load that drifts linearly over the four windows cancels out."""
    a1, b1, b2, a2 = ref.run(window), cand.run(window), cand.run(window), ref.run(window)
    return (b1 + b2) / (a1 + a2)


def _measure(meters: dict, rows: list[Row], rounds: int, window: float) -> dict[str, list[float]]:
    """Per round: every absolute row's meter once, every ratio row as one ABBA sequence."""
    out: dict[str, list[float]] = {row.label: [] for row in rows}
    for r in range(rounds):
        k = r % len(rows)
        for row in rows[k:] + rows[:k]:
            cand = meters[row.candidate]
            if row.reference is None:
                out[row.label].append(cand.run(window))
            else:
                out[row.label].append(_abba(meters[row.reference], cand, window))
    return out


# ------------------------------------------------------------------ PPO throughput
PPO_PARAMS = {"batch_size": 256, "n_epochs": 10, "gamma": 0.98, "learning_rate": 3e-4}
ROLLOUT = 1024  # transitions per PPO update (both set-ups)
MAX_STEPS = 200  # episode length of the training runs (several autoresets per run)


def _subprocess_vec():
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from impenv.wrappers.human_intention import HumanIntention

    return make_vec_env(
        HANDLE,
        n_envs=2,
        seed=0,
        vec_env_cls=SubprocVecEnv,
        wrapper_class=HumanIntention,
        env_kwargs={"max_episode_steps": MAX_STEPS},
    )


def _batched_vec():
    from agents.vector import make_training_vec_env

    return make_training_vec_env(
        HANDLE,
        N_BATCH,
        0,
        {"max_episode_steps": MAX_STEPS},
        [{"name": "intention", "kwargs": {}}],
    )


class PPOMeter:
    """Training steps/s of PPO (rollout + update) on a vector env built by ``make``."""

    def __init__(self, make: Callable, n_envs: int, updates: int) -> None:
        from stable_baselines3 import PPO

        self.venv = make()
        self.model = PPO(
            "MlpPolicy",
            self.venv,
            n_steps=ROLLOUT // n_envs,
            seed=0,
            device="cpu",
            policy_kwargs={"net_arch": [64, 64]},
            **PPO_PARAMS,
        )
        self.steps = updates * ROLLOUT

    def run(self, seconds: float) -> float:
        t0 = time.perf_counter()
        self.model.learn(self.steps, reset_num_timesteps=False)
        return self.steps / (time.perf_counter() - t0)

    def close(self) -> None:
        self.venv.close()


def _fmt(values: list[float], ratio: bool) -> tuple[str, str]:
    med = statistics.median(values)
    lo, hi = min(values), max(values)
    if ratio:
        return f"{med:9.2f}x", f"[{lo:.2f}, {hi:.2f}]"
    return f"{med:10.0f}", f"[{lo:.0f}, {hi:.0f}]"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--window", type=float, default=0.1, help="seconds per measurement")
    parser.add_argument("--rounds", type=int, default=11, help="rounds over the env rows")
    parser.add_argument("--ppo-rounds", type=int, default=4, help="interleaved PPO rounds")
    parser.add_argument("--ppo-updates", type=int, default=2, help="PPO updates per PPO run")
    parser.add_argument("--no-ppo", action="store_true", help="skip the PPO throughput row")
    parser.add_argument("--only", default="", help="only the env rows whose label has this")
    args = parser.parse_args()
    start = time.perf_counter()
    import torch

    torch.set_num_threads(1)
    rows = [row for row in ROWS if args.only in row.label]
    if not rows:
        parser.error(f"--only {args.only!r} matches no row")
    used = {name for row in rows for name in (row.candidate, row.reference) if name}
    meters = {name: spec[0](*spec[1:]) for name, spec in ENV_METERS.items() if name in used}
    for m in meters.values():  # warm-up (caches, first allocations)
        m.run(0.05)
    results = _measure(meters, rows, args.rounds, args.window)
    for m in meters.values():
        m.close()
    header = f"{'row':46s} {'median':>11s} {'spread (rounds)':>20s} {'budget':>8s} {'ok':>4s}"
    print(header)
    print("-" * len(header))
    for row in rows:
        ratio = row.reference is not None
        values = results[row.label]
        med, spread = _fmt(values, ratio)
        budget = (
            "-" if row.budget is None else (f"{row.budget:.0f}x" if ratio else f"{row.budget:.0f}")
        )
        ok = (
            "-"
            if row.budget is None
            else ("yes" if statistics.median(values) >= row.budget else "NO")
        )
        print(f"{row.label:46s} {med:>11s} {spread:>20s} {budget:>8s} {ok:>4s}")
    print(
        f"(medians over {args.rounds} rounds; windows of {args.window} s; ratios measured "
        f"reference-candidate-candidate-reference)"
    )
    if not args.no_ppo:
        ppo = {
            "subprocess": PPOMeter(_subprocess_vec, 2, args.ppo_updates),
            "batched": PPOMeter(_batched_vec, N_BATCH, args.ppo_updates),
        }
        for m in ppo.values():  # warm-up: one update each (worker start-up, first rollout)
            m.model.learn(ROLLOUT, reset_num_timesteps=False)
        rates = _rounds(ppo, args.ppo_rounds, 0.0)
        for m in ppo.values():
            m.close()
        ratio = list(np.array(rates["batched"]) / np.array(rates["subprocess"]))
        med, spread = _fmt(ratio, True)
        ok = "yes" if statistics.median(ratio) >= 5.0 else "NO"
        label = f"PPO+HumanIntention batched N={N_BATCH} / subprocess 2"
        print(f"{label:46s} {med:>11s} {spread:>20s} {'5x':>8s} {ok:>4s}")
        for name in ("subprocess", "batched"):
            m, s = _fmt(rates[name], False)
            print(f"{'  PPO training steps/s, ' + name:46s} {m:>11s} {s:>20s} {'-':>8s} {'-':>4s}")
        print(
            f"(PPO: rollout {ROLLOUT} transitions, batch {PPO_PARAMS['batch_size']}, "
            f"{PPO_PARAMS['n_epochs']} epochs, {args.ppo_updates} updates per run, "
            f"{args.ppo_rounds} interleaved rounds, torch on 1 thread)"
        )
    print(f"(wall time {time.perf_counter() - start:.0f} s)")


if __name__ == "__main__":
    main()
