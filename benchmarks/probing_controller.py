"""The probing intention controller against passive, today's intention controller and the oracle.

Run: ``python benchmarks/probing_controller.py [--seeds 3] [--steps 2880]``.

Full AdmittanceHandle episodes (2880 steps = three repetitions of the paper path, the
registered length) for the impedance and two-link humans × presets low/high, seeds 0 … N − 1,
scored with the project's metrics (:func:`agents.evaluate.run_episode`,
:func:`agents.evaluate.episode_metrics`: human effort = mean |u_int| of the TRUE interaction
force over every 1 kHz sample, deviation = mean |x − x_d|):

- ``passive``: no assistance;
- ``intention``: today's intention controller (HumanIntention with the default priors);
- ``probing``: ``build_policy("probing", env)``: the env's excitation on for the
  identification phase (default :class:`agents.controllers.ProbeSettings`),
  HumanIntention(impedance="identify"), the impedance-observer law with the identified
  impedance once valid;
- ``observer (prior)``: ablation, the same law with the default prior impedance and no
  probing (what the identification adds to the law);
- ``oracle``: the assistance law with the simulator's true x_d (the ceiling).

The probing episode's effort includes the human's reaction to the excitation (it is part of
the true u_int). It is also split: mean effort and deviation inside the probing phase and
after it, and ``probe cost`` = (phase effort − after-phase effort) × phase / episode
duration, the share of the episode-mean effort that the probing phase adds over the assisted
level. ``id @`` is the episode time at which the identification first became valid (``-``:
not within the episode).

Targets (issue 9, per human × preset, means over seeds; yes/no): probing effort ≤ 0.3 ×
passive (≥ 70 % cut, excitation counted) and probing deviation < intention deviation. Wall
time per episode is printed as a ratio to the passive episode of the same run.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

import impenv  # noqa: F401  (registers the envs)
from agents.controllers import ImpedanceObserverController, ProbeSettings
from agents.evaluate import episode_metrics, run_episode
from agents.metrics import handle_samples
from agents.policies import build_policy

ENV_ID = "impenv/AdmittanceHandle-v0"
CASES = (("impedance", "low"), ("impedance", "high"), ("two_link", "low"), ("two_link", "high"))
CONTROLLERS = ("passive", "intention", "probing", "observer (prior)", "oracle")
EFFORT_CUT = 0.70  # probing effort <= (1 - cut) × passive


def _observer_prior(env: gym.Env) -> tuple[ImpedanceObserverController, gym.Env]:
    return ImpedanceObserverController.from_env(env), env


BUILDERS: dict[str, Callable[[gym.Env], tuple]] = {
    "passive": lambda env: build_policy("passive", env),
    "intention": lambda env: build_policy("intention", env),
    "probing": lambda env: build_policy("probing", env),
    "observer (prior)": _observer_prior,
    "oracle": lambda env: build_policy("oracle", env),
}


@dataclass
class Result:
    """Metrics of one controller on one case over the seeds."""

    effort: list[float] = field(default_factory=list)  # N
    deviation: list[float] = field(default_factory=list)  # m
    seconds: list[float] = field(default_factory=list)  # wall time per episode
    phase: list[tuple[float, float, float, float]] = field(default_factory=list)
    identified_at: list[float | None] = field(default_factory=list)


def run(human: str, preset: str, name: str, seed: int, steps: int, res: Result) -> None:
    env = gym.make(ENV_ID, human=human, preset=preset)
    policy, env = BUILDERS[name](env)
    t0 = time.perf_counter()
    ep = run_episode(env, policy, seed=seed, max_steps=steps)
    res.seconds.append(time.perf_counter() - t0)
    m = episode_metrics(ep, env)
    res.effort.append(m["human_effort"])
    res.deviation.append(m["deviation"])
    if name == "probing":
        s = handle_samples(ep)
        effort = np.linalg.norm(s["force"], axis=1)
        dev = np.linalg.norm(s["position"] - s["x_d"], axis=1)
        inside = s["t"] < policy.probe.duration
        after = ~inside if (~inside).any() else inside
        res.phase.append(
            (effort[inside].mean(), dev[inside].mean(), effort[after].mean(), dev[after].mean())
        )
        res.identified_at.append(policy.identified_at)
    env.close()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, default=3, help="seeds 0 … N − 1 per case (>= 1)")
    p.add_argument("--steps", type=int, default=2880, help="agent steps per episode")
    args = p.parse_args()
    if args.seeds < 1 or args.steps < 1:
        p.error("--seeds and --steps must be >= 1")
    results: dict[tuple[str, str, str], Result] = {}
    t_start = time.perf_counter()
    for human, preset in CASES:
        for seed in range(args.seeds):
            for name in CONTROLLERS:  # interleaved: the same machine load for every controller
                res = results.setdefault((human, preset, name), Result())
                run(human, preset, name, seed, args.steps, res)
        print(f"  {human} {preset} done ({time.perf_counter() - t_start:.0f} s)", flush=True)

    n, secs = args.seeds, args.steps * 0.01
    print(
        f"\nProbing intention controller on {ENV_ID}, paper path, {args.steps} steps "
        f"({secs:g} s), seeds 0..{n - 1}: mean (min–max) over seeds"
    )
    head = f"{'human':>9} {'preset':>6} {'controller':>17} {'effort N':>20} {'deviation mm':>20}"
    print(head + f" {'time ×passive':>13}")
    for human, preset in CASES:
        ref = np.median(results[(human, preset, "passive")].seconds)
        for name in CONTROLLERS:
            r = results[(human, preset, name)]
            e, d = np.array(r.effort), 1e3 * np.array(r.deviation)
            print(
                f"{human:>9} {preset:>6} {name:>17} "
                f"{e.mean():8.4f} ({e.min():.3f}–{e.max():.3f}) "
                f"{d.mean():8.3f} ({d.min():.3f}–{d.max():.3f}) "
                f"{np.median(r.seconds) / ref:13.1f}"
            )

    print("\nProbing phase (excitation on) and after it, means over seeds")
    print(
        f"{'human':>9} {'preset':>6} {'phase effort N':>14} {'phase dev mm':>12} "
        f"{'after effort N':>14} {'after dev mm':>12} {'probe cost N':>12} {'id @ s':>16}"
    )
    for human, preset in CASES:
        r = results[(human, preset, "probing")]
        ph = np.array(r.phase)
        duration = min(ProbeSettings().duration, secs)
        cost = (ph[:, 0] - ph[:, 2]).mean() * duration / secs
        ids = ", ".join("-" if t is None else f"{t:.1f}" for t in r.identified_at)
        print(
            f"{human:>9} {preset:>6} {ph[:, 0].mean():14.3f} {1e3 * ph[:, 1].mean():12.3f} "
            f"{ph[:, 2].mean():14.3f} {1e3 * ph[:, 3].mean():12.3f} {cost:12.3f} {ids:>16}"
        )

    print("\nTargets (means over seeds)")
    print(
        f"{'human':>9} {'preset':>6} {'probing/passive effort':>22} {'<= 0.30':>7} "
        f"{'probing dev mm':>14} {'intention dev mm':>16} {'less':>5}"
    )
    all_ok = True
    for human, preset in CASES:
        pe = np.mean(results[(human, preset, "probing")].effort)
        pa = np.mean(results[(human, preset, "passive")].effort)
        pd = 1e3 * np.mean(results[(human, preset, "probing")].deviation)
        idv = 1e3 * np.mean(results[(human, preset, "intention")].deviation)
        ok_e, ok_d = pe <= (1 - EFFORT_CUT) * pa, pd < idv
        all_ok &= ok_e and ok_d
        print(
            f"{human:>9} {preset:>6} {pe / pa:22.3f} {'yes' if ok_e else 'NO':>7} "
            f"{pd:14.3f} {idv:16.3f} {'yes' if ok_d else 'NO':>5}"
        )
    print(f"\nall targets met: {'yes' if all_ok else 'NO'}")
    print(f"wall time {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
