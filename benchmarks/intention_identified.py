"""Intention without oracle knowledge (issue 9): identified vs given ±20 % vs true impedance.

Run: ``python benchmarks/intention_identified.py [--paths paper flower] [--designs periodic
legacy] [--seeds 0 1 2] [--seconds 30] [--quick]``.

For the impedance and two-link humans × low/high presets, zero-assist AdmittanceHandle
episodes (one per ``--seeds`` entry, default 0; the seed draws the human's parameters, noise
and excitation phases) on each of ``--paths`` (default both: the paper path, T = 9.6 s, on
which ``benchmarks/hand_identification.py`` identifies, and the flower, T = 12 s, this
benchmark's earlier path), with the env's excitation on (1 N rms multisine per axis, 12 lines
per axis, whole episode) and off. Excitation designs (``--designs``):

- ``periodic`` (default): 2–8 Hz, ``excitation["period"]`` = the path's period
  (``env.path.duration``: lines midway between its harmonics), and the identifier
  differences over that period (``identifier_kwargs={"band": (2, 8), "period": T}``, what
  ``HumanIntention(impedance="identify")`` passes on from such an env config);
- ``legacy``: the earlier design, 2–15 Hz, random lines, no differencing.

Every 1 kHz sensor sample (with ``SensorBatch.excitation``) goes to an
:class:`IntentionEstimator` with the excitation split on (the GP absorbs every 10th sample, the
estimator's default ``gp_every`` at 1 kHz and the wrapper's; ``--gp-every`` changes it);
x̂_d is evaluated every 10 ms step at the estimator's slow state.

What is scored: the window starts at the first step at which the identifier's estimate is
valid on that human's excited episode of that design (``t_valid``, what a user of the
identified estimate waits for; before it the estimate runs on the vague prior) and runs to the
end of the episode; every row of that human and design (identified, given, true, and the
unexcited episode) is scored on the same window. The identified rows also show the ratio and
coverage before ``t_valid`` (what the user sees meanwhile). If the identifier is never valid,
or valid less than ``MIN_WINDOW`` s before the end, the last two thirds are scored (marked).

- identified: ``impedance="identify"`` (default priors 3 kg / 15 Ns/m / 300 N/m as the
  identifier's vague prior);
- given ±20 %: the episode-mean truth matrices × (1.2, 0.8, 1.2), ``impedance_rel_std=0.2``
  (one constant matrix: on the two-link arm its local stiffness is far from it, printed);
- given posture ±20 %: ``PostureImpedance.fit`` (K quadratic, M and D affine in the position)
  of the env's per-step truth matrices × (1.2, 0.8, 1.2) at the episode's handle positions,
  declared ``rel_std`` 0.2 per matrix, passed as ``posture_impedance``; the models run with
  its average over those positions. What a user who knows the arm's K(x) up to a scale has.
  Like the constant given rows' episode mean, fitting to the episode's own truth is
  knowledge of the human (the truth along the scored path), not something the estimator
  learns;
- true: the episode-mean truth matrices (``info["human_*_matrix"]``), ``impedance_rel_std=0``.

Targets (yes/no): identified and given with excitation: x_d RMSE ≤ 0.35 × trivial (impedance
human) / 0.45 × (two-link), 2σ coverage in [0.85, 0.99]; given without excitation: the same;
no knowledge (identified) without excitation: coverage ≥ 0.85. Identified rows also give the
relative Frobenius error of the K in use at the end and the ratio of its smallest eigenvalue
(the compliant direction, which sets |x_d − x| ≈ |K⁻¹ u|) to the truth's. The per-sample cost
of update + predict_desired is measured by ``benchmarks/intention_speed.py``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: timings on one core
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from impenv.contracts import HandleTruth, SensorBatch
from impenv.envs.admittance_handle import AdmittanceHandleEnv
from impenv.estimators.gp import IntentionEstimator
from impenv.estimators.identification import PostureImpedance

HUMANS = (("impedance", "low"), ("impedance", "high"), ("two_link", "low"), ("two_link", "high"))
#: excitation band (Hz) and whether the lines avoid the path's harmonics (+ differencing)
DESIGNS = {"periodic": ((2.0, 8.0), True), "legacy": ((2.0, 15.0), False)}
LINES = 12
FACTORS = (1.2, 0.8, 1.2)  # (mass, damping, stiffness): priors within ±20 % of the truth
MODES = ("identified", "given ±20 %", "given posture ±20 %", "true")
GIVEN_MODES = ("given ±20 %", "given posture ±20 %")
MIN_WINDOW = 5.0  # s, shortest scored window after the first valid identification
#: impedance_rel_std of the given rows (``--given-std``)
GIVEN = {"rel_std": 0.2}


@dataclass
class Episode:
    """Per-step sensor batches and truth of one zero-assist episode."""

    batches: list[SensorBatch]
    xd: list[np.ndarray]  # true x_d at the step's last sample
    truth: tuple[np.ndarray, np.ndarray, np.ndarray]  # episode-mean M, D, K (2, 2)
    config: dict[str, Any]  # the env's config (robot admittance, excitation)
    stiffness: np.ndarray  # (n, 2, 2) the hand's stiffness at every step (N/m)
    matrices: np.ndarray  # (3, n, 2, 2) the hand's M, D, K at every step (kg, Ns/m, N/m)
    positions: np.ndarray  # (n, 2) the handle position at every step (m)


@dataclass
class Trace:
    """Per-step x̂_d error, trivial error, 2σ hit and time; the first valid identification."""

    err: np.ndarray  # (n, 2) m
    triv: np.ndarray  # (n, 2) m
    hit: np.ndarray  # (n, 2) bool
    t: np.ndarray  # (n,) s
    t_valid: float | None  # s, None: never valid (or not identified)

    def score(self, lo: float, hi: float = np.inf) -> tuple[float, float]:
        """(RMSE / trivial RMSE, 2σ coverage) over the steps with lo <= t < hi."""
        w = (self.t >= lo) & (self.t < hi)
        if not w.any():
            return float("nan"), float("nan")
        e, tr = self.err[w], self.triv[w]
        return float(np.sqrt(np.mean(e**2) / np.mean(tr**2))), float(np.mean(self.hit[w]))


def path_period(path: str) -> float:
    """The path's repetition period (s)."""
    env = AdmittanceHandleEnv(path=path)
    period = env.path.duration
    env.close()
    return float(period)


def excitation(design: str, period: float) -> dict[str, Any]:
    band, periodic = DESIGNS[design]
    out = {"kind": "multisine", "rms": 1.0, "band": band, "lines": LINES}
    if periodic:
        out["period"] = period
    return out


def simulate(
    human: str, preset: str, path: str, seconds: float, exc: dict | None, seed: int = 0
) -> Episode:
    cfg = {"excitation": dict(exc)} if exc else None
    env = AdmittanceHandleEnv(human=human, preset=preset, path=path, config=cfg)
    _, info = env.reset(seed=seed)
    batches, xd, mats = [SensorBatch.of(info)], [HandleTruth.of(info).x_d[-1]], []
    pos = []
    zero = np.zeros(2, dtype=np.float32)
    for _ in range(round(seconds / env.config["agent_dt"])):
        _, _, _, _, info = env.step(zero)
        batches.append(SensorBatch.of(info))
        xd.append(HandleTruth.of(info).x_d[-1])
        mats.append([info[f"human_{n}_matrix"] for n in ("mass", "damping", "stiffness")])
        pos.append(batches[-1].position[-1])
    config = dict(env.config)
    env.close()
    per_step = np.moveaxis(np.array(mats, dtype=float), 1, 0)  # (3, n, 2, 2)
    m, d, k = per_step.mean(axis=1)
    return Episode(batches, xd, (m, d, k), config, per_step[2], per_step, np.array(pos))


def given_posture(ep: Episode) -> PostureImpedance:
    """The given posture model: the per-step truth × FACTORS at the handle positions."""
    scaled = [c * mats for c, mats in zip(FACTORS, ep.matrices, strict=True)]
    return PostureImpedance.fit(ep.positions, *scaled, rel_std=GIVEN["rel_std"], quadratic=True)


def identifier_kwargs(exc: dict | None, config: dict) -> dict[str, Any]:
    """What ``HumanIntention`` passes on from the env's config: the excitation's band and
    period, the posture model and the grasp coupling."""
    if not exc:
        return {}
    out: dict[str, Any] = {"band": tuple(exc["band"]), "posture": True}
    if exc.get("period") is not None:
        out["period"] = exc["period"]
    out["coupling"] = (float(config["grasp_stiffness"]), float(config["grasp_damping"]))
    return out


#: estimator options of every row (``--desired-variance``, ``--no-local-stiffness``)
OPTIONS: dict[str, Any] = {}


def estimator(mode: str, ep: Episode, ident: dict[str, Any], **options: Any) -> IntentionEstimator:
    """The estimator of one row: ``mode`` in :data:`MODES`; ``options`` (and :data:`OPTIONS`)
    further ``IntentionEstimator`` arguments."""
    cfg = ep.config
    common = {
        **OPTIONS,
        **options,
        "dt": cfg["physics_dt"],
        "robot_mass": cfg["robot_mass"],
        "robot_damping": cfg["robot_damping"],
    }
    if mode == "identified":
        return IntentionEstimator(impedance="identify", identifier_kwargs=ident, **common)
    names = ("mu_m", "mu_d", "mu_k")
    rel = GIVEN["rel_std"] if mode in GIVEN_MODES else 0.0
    if mode == "given posture ±20 %":
        post = given_posture(ep)
        mu = dict(zip(names, (a.mean(axis=0) for a in post.at(ep.positions)), strict=True))
        return IntentionEstimator(
            split_excitation=True, impedance_rel_std=rel, posture_impedance=post, **mu, **common
        )
    f = FACTORS if mode == "given ±20 %" else (1.0, 1.0, 1.0)
    mu = {n: c * t for n, c, t in zip(names, f, ep.truth, strict=True)}
    return IntentionEstimator(split_excitation=True, impedance_rel_std=rel, **mu, **common)


def trace(ep: Episode, est: IntentionEstimator) -> Trace:
    """Feed the episode; x̂_d error and 2σ hit at the slow state after every step."""
    err, triv, hit, ts = [], [], [], []
    t_valid = None
    for i, s in enumerate(ep.batches):
        est.update_batch(
            s.position,
            s.velocity,
            s.acceleration,
            s.force,
            t=s.t,
            excitation=s.excitation_or_zeros(),
        )
        h = est.impedance_estimate
        if t_valid is None and h is not None and h.valid:
            t_valid = float(s.t[-1])
        if est.last_state is None:
            continue
        x, v, _, _ = est.last_state
        m, var = est.predict_desired(x, v)
        e = m[0] - ep.xd[i]
        err.append(e)
        triv.append(s.position[-1] - ep.xd[i])
        hit.append(np.abs(e) <= 2.0 * np.sqrt(var[0]))
        ts.append(float(s.t[-1]))
    return Trace(np.array(err), np.array(triv), np.array(hit), np.array(ts), t_valid)


def target(mode: str, excited: bool, human: str, ratio: float, cover: float) -> str:
    limit = 0.35 if human == "impedance" else 0.45
    if mode == "identified" and not excited:
        return f"cov >= 0.85: {'yes' if cover >= 0.85 else 'NO'}"
    if mode == "true":
        return "(reference)"
    ok = ratio <= limit and 0.85 <= cover <= 0.99
    return f"<= {limit:.2f}, cov in [0.85, 0.99]: {'yes' if ok else 'NO'}"


def table(title: str, header: list[str], rows: list[list[str]]) -> None:
    print(f"\n{title}")
    widths = [max(len(h), *(len(r[i]) for r in rows)) + 2 for i, h in enumerate(header)]
    print("".join(h.rjust(w) for h, w in zip(header, widths, strict=True)))
    for r in rows:
        print("".join(c.rjust(w) for c, w in zip(r, widths, strict=True)))


def _local_offset(ep: Episode, lo: float) -> str:
    """How far the hand's local stiffness is from the given one (FACTORS × the episode mean)
    over the scored steps: median and 90th percentile of ‖K(t) − K_given‖_F / ‖K(t)‖_F."""
    k_given = FACTORS[2] * ep.truth[2]
    ks = ep.stiffness[round(lo / ep.config["agent_dt"]) :]
    rel = np.linalg.norm(ks - k_given, axis=(1, 2)) / np.linalg.norm(ks, axis=(1, 2))
    return f"local K off given: med {np.median(rel):.2f}, p90 {np.quantile(rel, 0.9):.2f}"


def _posture_offset(ep: Episode, lo: float) -> str:
    """How far the given posture model's K(x) is from the hand's local stiffness over the
    scored steps (median and 90th percentile of ‖K_fit(x(t)) − K(t)‖_F / ‖K(t)‖_F; FACTORS
    alone make it 0.2) and its fit misfit to FACTORS × K(t)."""
    start = round(lo / ep.config["agent_dt"])
    ks = ep.stiffness[start:]
    k_fit = given_posture(ep).at(ep.positions[start:])[2]
    rel = np.linalg.norm(ks - k_fit, axis=(1, 2)) / np.linalg.norm(ks, axis=(1, 2))
    mis = np.linalg.norm(FACTORS[2] * ks - k_fit, axis=(1, 2)) / np.linalg.norm(
        FACTORS[2] * ks, axis=(1, 2)
    )
    return (
        f"K(x) off local K: med {np.median(rel):.2f}, p90 {np.quantile(rel, 0.9):.2f}; "
        f"fit misfit p90 {np.quantile(mis, 0.9):.3f}"
    )


def _k_errors(est: IntentionEstimator, k_true: np.ndarray) -> str:
    k_hat = est.impedance_matrices[2]
    rel = np.linalg.norm(k_hat - k_true) / np.linalg.norm(k_true)
    soft = np.linalg.eigvalsh(k_hat)[0] / np.linalg.eigvalsh(k_true)[0]
    return f"K err {rel:.2f}, soft {soft:.2f}"


def human_rows(
    human: str, preset: str, path: str, seconds: float, designs: list[str], seed: int
) -> list[list[str]]:
    """Rows of one human × preset and episode seed: per design the excited episode, then the
    unexcited one, all scored on that design's window (from its first valid identification)."""
    period = path_period(path)
    rows: list[list[str]] = []
    quiet = simulate(human, preset, path, seconds, None, seed)
    quiet_given = {m: trace(quiet, estimator(m, quiet, {})) for m in MODES[1:]}
    for design in designs:
        exc = excitation(design, period)
        ep = simulate(human, preset, path, seconds, exc, seed)
        ident = identifier_kwargs(exc, ep.config)
        runs = {}
        for excited, episode in ((True, ep), (False, quiet)):
            for mode in MODES:
                if not excited and mode != "identified":
                    runs[excited, mode] = (None, quiet_given[mode])
                    continue
                est = estimator(mode, episode, ident)
                runs[excited, mode] = (est, trace(episode, est))
        t_valid = runs[True, "identified"][1].t_valid
        lo, note = t_valid, ""
        if t_valid is None or seconds - t_valid < MIN_WINDOW:
            lo = seconds / 3
            note = " (never valid)" if t_valid is None else f" (valid only at {t_valid:.1f} s)"
        window = f"{lo:.1f}-{seconds:g} s{note}"
        for (excited, mode), (est, tr) in runs.items():
            ratio, cover = tr.score(lo)
            extra = ""
            if mode == "identified" and excited:
                b_ratio, b_cover = tr.score(0.0, lo)
                extra = f"{_k_errors(est, ep.truth[2])}; before {b_ratio:.2f}/{b_cover:.2f}"
            elif mode == "identified":
                extra = "valid" if tr.t_valid is not None else "never valid"
            elif mode == "given ±20 %":
                extra = _local_offset(ep, lo)
            elif mode == "given posture ±20 %":
                extra = _posture_offset(ep, lo)
            rows.append(
                [
                    f"{human}/{preset}",
                    str(seed),
                    design,
                    "on" if excited else "off",
                    mode,
                    window,
                    f"{ratio:.3f}",
                    f"{cover:.3f}",
                    target(mode, excited, human, ratio, cover),
                    extra,
                ]
            )
        print(f"[{human}/{preset} seed {seed} {design} done]", flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--paths", nargs="+", choices=("paper", "flower"), default=["paper", "flower"]
    )
    parser.add_argument(
        "--designs", nargs="+", choices=tuple(DESIGNS), default=["periodic", "legacy"]
    )
    parser.add_argument(
        "--seeds", nargs="+", type=int, default=[0], help="episode seeds (independent checks)"
    )
    parser.add_argument("--seconds", type=float, default=30.0, help="episode length (s)")
    parser.add_argument("--quick", action="store_true", help="20 s episodes")
    parser.add_argument(
        "--desired-variance", choices=("projected", "fitc"), default="projected",
        help="sparse x_d variance (IntentionEstimator desired_variance)",
    )  # fmt: skip
    parser.add_argument(
        "--no-local-stiffness", action="store_true",
        help="identified rows: do not map x_d through the posture-local stiffness",
    )  # fmt: skip
    parser.add_argument(
        "--humans", nargs="+", default=[f"{h}/{p}" for h, p in HUMANS],
        choices=[f"{h}/{p}" for h, p in HUMANS],
    )  # fmt: skip
    parser.add_argument(
        "--gp-every", type=int, default=None,
        help="GP rows every n-th 1 kHz sample (default: the estimator's, 10 ms)",
    )  # fmt: skip
    parser.add_argument(
        "--given-std", type=float, default=GIVEN["rel_std"],
        help="impedance_rel_std of the given rows (priors off by FACTORS either way)",
    )  # fmt: skip
    args = parser.parse_args()
    GIVEN["rel_std"] = args.given_std
    OPTIONS["desired_variance"] = args.desired_variance
    OPTIONS["local_stiffness"] = not args.no_local_stiffness
    OPTIONS["gp_every"] = args.gp_every
    seconds = 20.0 if args.quick else args.seconds
    t_all = time.perf_counter()
    header = [
        "human",
        "seed",
        "design",
        "excitation",
        "impedance",
        "scored",
        "RMSE/trivial",
        "2sigma cov",
        "target",
        "identified",
    ]
    for path in args.paths:
        rows: list[list[str]] = []
        for seed in args.seeds:
            for human, preset in (h.split("/") for h in args.humans):
                rows += human_rows(human, preset, path, seconds, args.designs, seed)
        table(
            f"Intention ({path} path, period {path_period(path):.2f} s, {seconds:g} s episodes, "
            f"seeds {' '.join(map(str, args.seeds))}; scored from the first valid "
            "identification of that design to the end; "
            "x_d RMSE / trivial x_hat_d = x, 2 sigma coverage)",
            header,
            rows,
        )
    print(
        "\nTiming of update + predict_desired with identification: "
        "benchmarks/intention_speed.py (strict and deployed, before and after identification)."
    )
    print(f"\ntotal runtime {time.perf_counter() - t_all:.1f} s")


if __name__ == "__main__":
    main()
