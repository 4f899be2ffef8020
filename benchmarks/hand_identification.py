"""Online identification of the hand's impedance on the AdmittanceHandle with a known excitation.

Run: ``python benchmarks/hand_identification.py [--seeds N] [--rms 1 3] [--sections ...]``.

Section ``identification`` (issue 9 item 7, part 1): for the impedance and two_link humans ×
low/high presets, the env adds a 1 N rms multisine per axis (``config["excitation"]``) to a zero
(passive) action; :class:`HandImpedanceIdentifier` is fed every 1 kHz sensor sample
(``SensorBatch.excitation`` as the instrument). ``--design periodic`` (default): 2–8 Hz, 12
lines per axis placed midway between the harmonics of the desired path's period
(``excitation["period"]``), and the identifier differences over that period
(``period=``), which cancels the human's periodic intention force. ``--design legacy``: the
earlier setting (2–15 Hz, random lines, no differencing), for comparison. ``--model quadratic``
(default): the identifier's posture model with a curved stiffness (``posture="quadratic"``: M,
D affine and K quadratic in the handle position, returned as their average over the visited
positions, which is what the time-averaged truth is); ``--model posture``: M, D, K affine
(``posture=True``); ``--model constant``: one constant M, D, K, which on the two-link arm
weights the compliant postures and sits below the time average. ``--grasp known`` (default):
the identifier is given the env's grasp spring-damper (``coupling=(grasp_stiffness,
grasp_damping)``), which acts in series with the hand and otherwise adds apparent stiffness to
a compliant hand; ``--grasp ignored``: the impedance seen at the handle. After 5, 10 and 20 s
the table gives the relative Frobenius error of K, D, M against the env's ground-truth matrices
(``human_*_matrix``, averaged over the elapsed steps) and whether every entry of the truth lies
within 2 reported standard errors. Targets at 20 s, 1 N: K ≤ 10 %, D ≤ 15 %, M ≤ 20 %, the
truth inside 2 SE in ≥ 3 of the 4 cases per matrix (acceptance on seed 0, and per seed: the
median and worst case over ``--seeds`` seeds). The seeds also give the per-entry 2-SE
coverage rate (honesty of the errors); extra ``--rms`` values show how the error
scales with the excitation amplitude. A figure shows the estimates converging with their 2-SE
bands (``--out``).

Section ``timing`` (CPU time): the identifier's cost per sample through ``update_batch`` (a 20 s
stream; budget 20 µs), through 10-sample batches (one env step), through ``update`` (budget
20 µs) and per ``estimate`` call, interleaved with a reference measured in the same run
(numpy ``lstsq`` of the plain regression on the same window, per sample); medians over repeats
and the ratio's spread.

New sections register in ``SECTIONS`` (name → function of the parsed arguments returning a
verdict or None).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: timings on one core
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np

import impenv  # noqa: F401  (registers the envs)
from impenv.contracts import SensorBatch
from impenv.estimators.identification import HandImpedance, HandImpedanceIdentifier

CASES = (("impedance", "low"), ("impedance", "high"), ("two_link", "low"), ("two_link", "high"))
#: excitation band (Hz) and whether lines avoid the path's harmonics + period differencing
DESIGNS = {"periodic": ((2.0, 8.0), True), "legacy": ((2.0, 15.0), False)}
BAND = DESIGNS["periodic"][0]
LINES = 12
CHECKPOINTS = (5.0, 10.0, 20.0)  # s
TARGETS = {"K": 0.10, "D": 0.15, "M": 0.20}  # relative Frobenius error at 20 s, 1 N rms
MIN_COVERED = 3  # of the 4 cases per matrix, truth inside 2 SE
NAMES = ("M", "D", "K")
#: --model -> the identifier's ``posture`` argument
MODELS: dict[str, bool | str] = {"quadratic": "quadratic", "posture": True, "constant": False}
UNITS = {"M": "kg", "D": "Ns/m", "K": "N/m"}


def _yes(ok: bool) -> str:
    return "yes" if ok else "NO"


@dataclass
class Run:
    """One episode: estimates every ``trace_every`` s and the truth averaged up to then."""

    human: str
    preset: str
    seed: int
    rms: float
    times: list[float] = field(default_factory=list)
    estimates: list[HandImpedance] = field(default_factory=list)
    truths: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)

    def at(self, t: float) -> tuple[HandImpedance, tuple[np.ndarray, ...]]:
        i = int(np.argmin(np.abs(np.array(self.times) - t)))
        return self.estimates[i], self.truths[i]


def run_episode(
    human: str,
    preset: str,
    seed: int,
    rms: float,
    seconds: float = 20.0,
    trace_every: float = 0.5,
    design: str = "periodic",
    posture: bool | str = "quadratic",
    grasp: bool = True,
) -> Run:
    """Passive episode with the excitation on; the identifier fed every sensor batch."""
    band, periodic = DESIGNS[design]
    env = gym.make("impenv/AdmittanceHandle-v0", human=human, preset=preset)
    period = env.unwrapped.path.duration if periodic else None  # the task's repetition period
    excitation = {"kind": "multisine", "rms": rms, "band": band, "lines": LINES, "period": period}
    env.close()
    env = gym.make(
        "impenv/AdmittanceHandle-v0", human=human, preset=preset, config={"excitation": excitation}
    )
    _, info = env.reset(seed=seed)
    cfg = env.unwrapped.config
    coupling = (cfg["grasp_stiffness"], cfg["grasp_damping"]) if grasp else None
    idf = HandImpedanceIdentifier(
        2, cfg["physics_dt"], band=band, period=period, posture=posture, coupling=coupling
    )
    steps_per_trace = round(trace_every / env.unwrapped.config["agent_dt"])
    sums = [np.zeros((2, 2)) for _ in range(3)]
    run = Run(human, preset, seed, rms)
    action = np.zeros(2, dtype=np.float32)
    n_steps = round(seconds / env.unwrapped.config["agent_dt"])
    for k in range(1, n_steps + 1):
        _, _, _, _, info = env.step(action)
        sb = SensorBatch.of(info)
        idf.update_batch(sb.position, sb.velocity, sb.acceleration, sb.force, sb.excitation)
        for s, key in zip(sums, ("mass", "damping", "stiffness"), strict=True):
            s += info[f"human_{key}_matrix"]
        if k % steps_per_trace == 0:
            run.times.append(k * env.unwrapped.config["agent_dt"])
            run.estimates.append(idf.estimate())
            run.truths.append(tuple(s / k for s in sums))
    env.close()
    return run


def _scores(est: HandImpedance, truth: tuple[np.ndarray, ...]) -> dict[str, tuple[float, bool]]:
    """Relative Frobenius error and 'every entry within 2 SE' per matrix."""
    out = {}
    for name, val, se, tr in zip(
        NAMES,
        (est.mass, est.damping, est.stiffness),
        (est.mass_se, est.damping_se, est.stiffness_se),
        truth,
        strict=True,
    ):
        rel = float(np.linalg.norm(val - tr) / np.linalg.norm(tr))
        out[name] = (rel, bool(np.all(np.abs(val - tr) <= 2.0 * se)))
    return out


def identification(args: argparse.Namespace) -> bool:
    """Accuracy table, acceptance verdict, SE coverage over seeds, amplitude scan, figure."""
    runs: dict[tuple[str, str, int, float], Run] = {}
    t0 = time.perf_counter()
    for rms in args.rms:
        seeds = range(args.seeds) if rms == 1.0 else range(1)
        for human, preset in CASES:
            for seed in seeds:
                runs[(human, preset, seed, rms)] = run_episode(
                    human,
                    preset,
                    seed,
                    rms,
                    design=args.design,
                    posture=MODELS[args.model],
                    grasp=args.grasp == "known",
                )
    wall = time.perf_counter() - t0
    band, periodic = DESIGNS[args.design]
    print(
        f"Hand impedance identification, AdmittanceHandle, passive action, design "
        f"{args.design!r}: multisine {band[0]:g}–{band[1]:g} Hz × {LINES} lines per axis"
        + (
            ", lines midway between the path's harmonics, identifier differencing over the path"
            " period"
            if periodic
            else ", random lines, no differencing"
        )
        + f"; identifier model {args.model!r}, grasp {args.grasp!r} (env wall time {wall:.0f} s)"
    )
    print("relative Frobenius error vs the time-averaged ground truth; '2SE': every entry of the")
    print("truth within 2 reported standard errors\n")
    header = (
        f"{'human':>10} {'preset':>6} {'seed':>4} {'rms N':>5} {'t s':>5} {'valid':>5} "
        + " ".join(f"{'err ' + n:>7} {'2SE':>4}" for n in ("K", "D", "M"))
    )
    print(header)
    print("-" * len(header))
    for (human, preset, seed, rms), run in runs.items():
        if seed != 0:
            continue
        for t in CHECKPOINTS:
            est, truth = run.at(t)
            sc = _scores(est, truth)
            cells = " ".join(
                f"{100 * sc[n][0]:6.1f}% {'in' if sc[n][1] else 'out':>4}" for n in ("K", "D", "M")
            )
            print(
                f"{human:>10} {preset:>6} {seed:>4} {rms:5.1f} {t:5.0f} {_yes(est.valid):>5} "
                + cells
            )
    # acceptance: 1 N, seed 0, 20 s
    print(
        "\nAcceptance at 20 s, 1 N rms, seed 0 "
        "(targets K ≤ 10 %, D ≤ 15 %, M ≤ 20 %; truth in 2 SE ≥ 3/4):"
    )
    print(f"{'matrix':>6} {'worst err':>10} {'target':>7} {'all 4':>6} {'in 2SE':>7} {'ok':>4}")
    verdict = True
    final = {c: _scores(*runs[(*c, 0, 1.0)].at(20.0)) for c in CASES}
    for n in ("K", "D", "M"):
        worst = max(final[c][n][0] for c in CASES)
        cover = sum(final[c][n][1] for c in CASES)
        ok_err = worst <= TARGETS[n]
        ok = ok_err and cover >= MIN_COVERED
        verdict &= ok
        print(
            f"{n:>6} {100 * worst:9.1f}% {100 * TARGETS[n]:6.0f}% {_yes(ok_err):>6} "
            f"{cover:>5}/4 {_yes(ok):>4}"
        )
    # every seed: median and worst error per case, 2-SE inclusion counts per seed
    if args.seeds > 1:
        print(
            f"\nOver seeds 0..{args.seeds - 1} at 20 s, 1 N: per case median / worst error (%) and"
            " valid count"
        )
        print(
            f"{'human':>10} {'preset':>6} {'valid':>6} "
            f"{'K med/worst':>12} {'D med/worst':>12} {'M med/worst':>12}"
        )
        per_seed = {
            c: [_scores(*runs[(*c, s, 1.0)].at(20.0)) for s in range(args.seeds)] for c in CASES
        }
        for c in CASES:
            nv = sum(runs[(*c, s, 1.0)].at(20.0)[0].valid for s in range(args.seeds))
            cells = []
            for n in ("K", "D", "M"):
                errs = np.array([sc[n][0] for sc in per_seed[c]])
                cells.append(f"{100 * np.median(errs):5.1f}/{100 * errs.max():5.1f}")
            print(
                f"{c[0]:>10} {c[1]:>6} {nv:>3}/{args.seeds} " + " ".join(f"{x:>12}" for x in cells)
            )
        print(
            f"{'matrix':>6} {'worst err':>10} {'target':>7} {'ok':>4} "
            f"{'seeds with ≥3/4 in 2SE':>24}"
        )
        for n in ("K", "D", "M"):
            worst = max(sc[n][0] for c in CASES for sc in per_seed[c])
            good = sum(
                sum(per_seed[c][s][n][1] for c in CASES) >= MIN_COVERED for s in range(args.seeds)
            )
            print(
                f"{n:>6} {100 * worst:9.1f}% {100 * TARGETS[n]:6.0f}% "
                f"{_yes(worst <= TARGETS[n]):>4} {good:>18}/{args.seeds}"
            )
    # honesty of the standard errors over all seeds (per entry, 20 s, 1 N)
    z = []
    for (_, _, _, rms), run in runs.items():
        if rms != 1.0:
            continue
        est, truth = run.at(20.0)
        tv = np.concatenate([[t[i, j] for i, j in ((0, 0), (0, 1), (1, 1))] for t in truth])
        z.append((est.vector - tv) / np.sqrt(np.diag(est.covariance)))
    z = np.array(z)
    cov_rate = float(np.mean(np.abs(z) <= 2.0))
    print(
        f"\nStandard errors over {len(z)} runs (4 cases × {args.seeds} seeds, 20 s, 1 N), "
        f"9 entries each: truth within 2 SE in {100 * cov_rate:.0f} % (nominal 95 %); "
        f"rms of (estimate − truth)/SE {float(np.sqrt(np.mean(z**2))):.2f} (nominal 1)"
    )
    if len(args.rms) > 1:
        print("\nExcitation amplitude scan (seed 0, 20 s): relative error K / D / M")
        for human, preset in CASES:
            cells = []
            for rms in args.rms:
                sc = _scores(*runs[(human, preset, 0, rms)].at(20.0))
                cells.append(
                    f"{rms:g} N: " + "/".join(f"{100 * sc[n][0]:.0f}" for n in ("K", "D", "M"))
                )
            print(f"{human:>10} {preset:>6}   " + "   ".join(cells) + "  (%)")
    figure([runs[(*c, 0, 1.0)] for c in CASES], args.out, band)
    print(f"\nfigure written to {args.out}")
    return verdict


def figure(runs: list[Run], path: Path, band: tuple[float, float]) -> None:
    """Estimates (xx, yy, xy entries) with 2-SE bands and the running truth, per case."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, len(runs), figsize=(4.2 * len(runs), 9.0), squeeze=False)
    entries = (
        ((0, 0), "xx", "tab:blue"),
        ((1, 1), "yy", "tab:orange"),
        ((0, 1), "xy", "tab:green"),
    )
    for col, run in enumerate(runs):
        t = np.array(run.times)
        for row, (name, attr) in enumerate((("K", "stiffness"), ("D", "damping"), ("M", "mass"))):
            ax = axes[row, col]
            for (i, j), lab, color in entries:
                val = np.array([getattr(e, attr)[i, j] for e in run.estimates])
                se = np.array([getattr(e, attr + "_se")[i, j] for e in run.estimates])
                valid = np.array([e.valid for e in run.estimates])
                tr = np.array([tt[("M", "D", "K").index(name)][i, j] for tt in run.truths])
                v = np.where(valid, val, np.nan)
                s = np.where(valid, se, np.nan)
                ax.fill_between(t, v - 2 * s, v + 2 * s, color=color, alpha=0.2, lw=0)
                ax.plot(t, v, color=color, lw=1.2, label=f"estimate {name}_{lab} ± 2 SE")
                ax.plot(t, tr, color=color, ls="--", lw=1.0, label=f"truth {name}_{lab}")
            ax.set_xlabel("time (s)")
            ax.set_ylabel(f"{name} ({UNITS[name]})")
            ax.set_title(f"{run.human}/{run.preset}: {name}", fontsize=9, loc="left")
    handles: dict[str, object] = {}
    for ax in axes.flat:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            key = lab.replace("K_", "·_").replace("D_", "·_").replace("M_", "·_")
            handles.setdefault(key, h)
    fig.suptitle(
        f"AdmittanceHandle hand identification, passive action, seed {runs[0].seed}, "
        f"{runs[0].rms:g} N rms multisine {band[0]:g}–{band[1]:g} Hz: estimates (shown once "
        "valid) with 2-SE bands against the time-averaged truth",
        fontsize=10,
    )
    fig.legend(
        list(handles.values()), list(handles), loc="lower center", ncol=6, fontsize=8, frameon=False
    )
    fig.tight_layout(rect=(0, 0.05, 1, 0.96))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)


# --- timing -----------------------------------------------------------------------------------
def _interleaved(candidate: Callable[[], float], reference: Callable[[], float], repeats: int):
    """Alternate candidate and reference; medians of each and of their ratio, ratio spread."""
    c, r = [], []
    for _ in range(repeats):
        c.append(candidate())
        r.append(reference())
    c, r = np.array(c), np.array(r)
    ratio = c / r
    return float(np.median(c)), float(np.median(r)), float(np.median(ratio)), ratio


def timing(args: argparse.Namespace) -> bool:
    """Per-sample costs against numpy lstsq of the plain regression on the same window."""
    period = 8.0 * np.pi / 2.618  # the paper path's period (s)
    env = gym.make(
        "impenv/AdmittanceHandle-v0",
        config={
            "excitation": {
                "kind": "multisine",
                "rms": 1.0,
                "band": BAND,
                "lines": LINES,
                "period": period,
            }
        },
    )
    _, info = env.reset(seed=0)
    batches = []
    for _ in range(2000):
        _, _, _, _, info = env.step(np.zeros(2, dtype=np.float32))
        batches.append(SensorBatch.of(info))
    env.close()
    cols = [
        np.concatenate([getattr(b, k) for b in batches])
        for k in ("position", "velocity", "acceleration", "force", "excitation")
    ]
    n = len(cols[0])
    phi = np.hstack([-cols[2], -cols[1], -cols[0], np.ones((n, 1))])
    cfg = env.unwrapped.config
    idf = HandImpedanceIdentifier(
        band=BAND,
        period=period,
        posture=MODELS[args.model],
        coupling=(cfg["grasp_stiffness"], cfg["grasp_damping"]) if args.grasp == "known" else None,
    )
    rows = [tuple(c[i] for c in cols) for i in range(n // 4)]
    steps = [tuple(c[i : i + 10] for c in cols) for i in range(0, n, 10)]

    def reference() -> float:
        t0 = time.process_time()
        np.linalg.lstsq(phi, cols[3], rcond=None)
        return (time.process_time() - t0) / n

    def batch() -> float:
        idf.reset()
        t0 = time.process_time()
        idf.update_batch(*cols)
        return (time.process_time() - t0) / n

    def step_batches() -> float:
        idf.reset()
        t0 = time.process_time()
        for s in steps:
            idf.update_batch(*s)
        return (time.process_time() - t0) / n

    def single() -> float:
        idf.reset()
        t0 = time.process_time()
        for r in rows:
            idf.update(*r)
        idf._flush()  # the buffered samples (not an estimate: that is timed below)
        return (time.process_time() - t0) / len(rows)

    def estimate() -> float:
        idf.reset()
        idf.update_batch(*cols)
        t0 = time.process_time()
        for _ in range(20):
            idf._cache = None  # time the computation, not the cache
            idf.estimate()
        return (time.process_time() - t0) / 20

    print(
        f"\nSpeed ({args.repeats} interleaved repeats, medians; reference = numpy lstsq of the "
        f"plain (n, 7) regression on the same {n / 1000:g} s window, per sample):"
    )
    print(
        f"{'operation':>38} {'median':>10} {'budget':>8} {'ok':>4} {'reference':>10} "
        f"{'ratio':>7} {'spread':>14}"
    )
    verdict = True
    for label, fn, budget in (
        ("update_batch, 20 s stream, per sample", batch, 20e-6),
        ("update_batch, 10-sample steps, /sample", step_batches, None),
        ("update, per sample (+ final flush)", single, 20e-6),
        ("estimate, per call", estimate, None),
    ):
        med, ref, ratio, spread = _interleaved(fn, reference, args.repeats)
        ok = True if budget is None else med <= budget
        verdict &= ok
        bud = "–" if budget is None else f"{budget * 1e6:.0f} µs"
        print(
            f"{label:>38} {med * 1e6:8.2f}µs {bud:>8} {_yes(ok) if budget else '–':>4} "
            f"{ref * 1e6:8.3f}µs {ratio:7.1f} {spread.min():6.1f}–{spread.max():<6.1f}"
        )
    return verdict


SECTIONS: dict[str, Callable[[argparse.Namespace], bool | None]] = {
    "identification": identification,
    "timing": timing,
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=4, help="seeds per case at 1 N (default 4)")
    parser.add_argument(
        "--rms", type=float, nargs="+", default=[1.0, 3.0], help="excitation rms values, N"
    )
    parser.add_argument("--repeats", type=int, default=5, help="timing repeats (default 5)")
    parser.add_argument("--out", type=Path, default=Path("out/hand_identification.png"))
    parser.add_argument(
        "--model",
        choices=tuple(MODELS),
        default="quadratic",
        help="identifier model: K quadratic and M, D affine in the position (default), all "
        "affine (posture) or constant M, D, K",
    )
    parser.add_argument(
        "--grasp",
        choices=("known", "ignored"),
        default="known",
        help="identifier told the env's grasp spring-damper (coupling=, default) or not",
    )
    parser.add_argument(
        "--design",
        choices=sorted(DESIGNS),
        default="periodic",
        help="excitation/identifier design (default periodic; legacy: the earlier setting)",
    )
    parser.add_argument(
        "--sections",
        nargs="+",
        choices=sorted(SECTIONS),
        default=list(SECTIONS),
        help="sections to run (default all)",
    )
    args = parser.parse_args()
    if args.seeds < 1 or args.repeats < 1:
        parser.error("--seeds and --repeats must be >= 1")
    if 1.0 not in args.rms:
        parser.error("--rms must include 1.0 (the acceptance amplitude)")
    verdicts = {name: SECTIONS[name](args) for name in args.sections}
    print(
        "\n" + ", ".join(f"{k}: {_yes(v) if v is not None else '–'}" for k, v in verdicts.items())
    )


if __name__ == "__main__":
    main()
