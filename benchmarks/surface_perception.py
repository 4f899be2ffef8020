"""Accuracy and speed of impedance perception (surface normal, stiffness, friction).

Accuracy: the six paper cases on SlidingProbe (acrylic, file, sponge × 0°, 30°), zero action,
pooled over seeds, over the contact phase (true contact, excluding the first 0.2 s after each
detected contact), at the default settings and, for comparison, with the paper's weighting
exactly (halve after 1 mm or 0.1 s, ``min_halving_samples=0``); plus 3-D synthetic sliding
(``impenv.estimators.perception.synthetic``) on rigid and soft surfaces. ``--seed-offset``
draws an independent seed set. Every row ends in a yes/no column (all targets met) and names
the targets it misses.

Speed: per-sample update, one surface search in 2-D and 3-D, and wrapped-env steps/s, each
interleaved with a reference operation measured in the same run (repeated; medians and the
spread of the ratio), next to the real-time budgets with a yes/no column. The vector row runs
the batched SurfaceForce env (N = 64, ``vectorization_mode="vector_entry_point"``) under
``BatchedSurfacePerception`` against the single SurfaceForce env under ``SurfacePerception``,
both on a pressing slide (a constant PD-target velocity into the surface, so the estimates are
valid most of the time); its budget is the median ratio of env-steps/s, ≥ 5×. Times are CPU time
of this process (``time.process_time``), so other processes on a shared machine inflate them
less than wall time; the budget is judged on the best repeat.

Writes a figure (``--out``): per case, the normal error against the truth (deg), κ̂ and μ̂
against the truth with their bounds, and the detected and true contact/release events, for
the default settings.

    python benchmarks/surface_perception.py [--seeds 5] [--seed-offset 0] [--out PATH]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np

import impenv  # noqa: F401  (registers the envs)
from impenv.contracts import SensorBatch
from impenv.envs.sliding_probe import SlidingProbeEnv
from impenv.estimators.perception import ImpedancePerception
from impenv.estimators.perception.synthetic import sliding_contact
from impenv.wrappers.batched_perception import BatchedSurfacePerception
from impenv.wrappers.surface_perception import SurfacePerception

CASES = [(s, a) for s in ("acrylic", "file", "sponge") for a in (0.0, 30.0)]
DEFAULT = "default"
SETTINGS = {DEFAULT: {}, "paper 1 mm": {"min_halving_samples": 0}}
EVENT_TOL = 0.03  # s, latest accepted detection after a true event
# s, earliest: one sensor sample before the interpolated true time (a lift-off's force falls to
# the noise level while the penetration is still vanishing)
EVENT_EARLY = 2e-3
SETTLE = 0.2  # s excluded after each detected contact
VECTOR_ENVS = 64  # sub-envs of the batched row
VECTOR_SPEEDUP = 5.0  # budget: batched env-steps/s over the single wrapped env's
PRESS = np.array([0.2, -0.1])  # SurfaceForce action of the speed rows: slide while pressing

# (column, label, test on the pooled metric)
TARGETS: list[tuple[str, str, Callable[[float], bool]]] = [
    ("valid_frac", "valid ≥.90", lambda v: v >= 0.90),
    ("ne_med", "n° med ≤1", lambda v: v <= 1.0),
    ("ne_p90", "n° p90 ≤3", lambda v: v <= 3.0),
    ("k_med", "κ med ±5%", lambda v: abs(v) <= 0.05),
    ("k_p90", "κ p90 ≤15%", lambda v: v <= 0.15),
    ("mu_med", "μ med ±.02", lambda v: abs(v) <= 0.02),
    ("mu_p90", "μ p90 ≤.08", lambda v: v <= 0.08),
    ("k_cov", "κ cov ≥.80", lambda v: v >= 0.80),
    ("mu_cov", "μ cov ≥.80", lambda v: v >= 0.80),
    ("false_valid", "val∉c 0", lambda v: v == 0),
    ("delay_max", "ev ≤30 ms", lambda v: v <= 30.0),
    ("misses", "miss 0", lambda v: v == 0),
    ("false_det", "false 0", lambda v: v == 0),
]
TARGETS_3D = {"rigid": 1.5, "soft": 5.0}  # median normal error (deg)


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between lines (deg)."""
    c = abs(float(a @ b)) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(min(1.0, c))))


def run_episode(surface: str, angle: float, seed: int, kwargs: dict) -> dict:
    """One zero-action episode through the wrapper; per-step records and events."""
    env = SurfacePerception(SlidingProbeEnv(surface=surface, angle=angle), **kwargs)
    _, info = env.reset(seed=seed)
    rec = {"t": [], "p": [], "est": [], "in_contact": [], "true_events": [], "detected": []}
    steps = round(env.unwrapped.config["stroke_duration"] / 0.01) + 100
    for _ in range(steps):
        _, _, _, _, info = env.step(np.zeros(2))
        rec["t"].append(info["time"])
        rec["p"].append(SensorBatch.of(info).position[-1])
        rec["est"].append(info["surface_estimate"])
        rec["in_contact"].append(info["in_contact"])
        rec["true_events"] += info["events"]
        rec["detected"] += info["detected_events"]
    rec.update(
        normal=np.asarray(info["surface_normal"]),
        stiffness=float(info["stiffness"]),
        friction=float(info["friction"]),
        case=f"{surface} {int(angle)}°",
        seed=seed,
    )
    env.close()
    return rec


def _near(detected: float, true: float) -> bool:
    """A detection at ``detected`` (s) reports the true event at ``true`` (s)."""
    return -EVENT_EARLY <= detected - true <= EVENT_TOL


def score(recs: list[dict]) -> dict:
    """Pooled accuracy metrics of a list of episodes."""
    ne, ke, me, kc, mc = [], [], [], [], []
    n_phase = n_valid = false_valid = 0
    delays, misses, false_det = [], 0, 0
    for r in recs:
        contacts = [t for t, k in r["detected"] if k == "contact"]
        for t, est, inc in zip(r["t"], r["est"], r["in_contact"], strict=True):
            if est["valid"] and not inc:
                false_valid += 1
            prev = [c for c in contacts if c <= t]
            if not inc or not prev or t - prev[-1] < SETTLE:
                continue
            n_phase += 1
            if not est["valid"]:
                continue
            n_valid += 1
            ne.append(_angle(est["normal"], r["normal"]))
            ke.append((est["stiffness"] - r["stiffness"]) / r["stiffness"])
            me.append(est["friction"] - r["friction"])
            kc.append(abs(est["stiffness"] - r["stiffness"]) <= est["stiffness_bound"])
            mc.append(abs(est["friction"] - r["friction"]) <= est["friction_bound"])
        clusters: list[list[float]] = []  # true events closer than EVENT_TOL (bounces) merge
        for te, _ in r["true_events"]:
            if clusters and te - clusters[-1][-1] < EVENT_TOL:
                clusters[-1].append(te)
            else:
                clusters.append([te])
        det_t = [t for t, _ in r["detected"]]
        for c in clusters:
            hits = [t - c[0] for t in det_t if any(_near(t, te) for te in c)]
            if hits:
                delays.append(max(min(hits), 0.0))
            else:
                misses += 1
        false_det += sum(not any(_near(t, te) for te, _ in r["true_events"]) for t in det_t)
    ne, ke, me = np.array(ne), np.array(ke), np.array(me)
    nan = float("nan")
    return {
        "n": n_valid,
        "valid_frac": n_valid / max(n_phase, 1),
        "ne_med": float(np.median(ne)) if ne.size else nan,
        "ne_p90": float(np.percentile(ne, 90)) if ne.size else nan,
        "k_med": float(np.median(ke)) if ke.size else nan,
        "k_p90": float(np.percentile(np.abs(ke), 90)) if ke.size else nan,
        "mu_med": float(np.median(me)) if me.size else nan,
        "mu_p90": float(np.percentile(np.abs(me), 90)) if me.size else nan,
        "k_cov": float(np.mean(kc)) if kc else nan,
        "mu_cov": float(np.mean(mc)) if mc else nan,
        "false_valid": false_valid,
        "delay_max": 1e3 * max(delays) if delays else nan,
        "misses": misses,
        "false_det": false_det,
    }


def missed(m: dict) -> list[str]:
    """Labels of the targets a row misses (NaN misses)."""
    return [label for key, label, ok in TARGETS if not ok(m[key])]


HEADER = (
    f"{'case':>12} {'valid':>6} {'n°med':>6} {'n°p90':>6} {'κ med':>7} {'κ p90':>6} "
    f"{'μ med':>7} {'μ p90':>6} {'κ cov':>6} {'μ cov':>6} {'val∉c':>6} "
    f"{'ev ms':>6} {'miss':>5} {'false':>5} {'ok':>4}  missed"
)
TARGET_ROW = (
    f"{'target':>12} {'≥.90':>6} {'≤1':>6} {'≤3':>6} {'±5%':>7} {'≤15%':>6} {'±.02':>7} "
    f"{'≤.08':>6} {'≥.80':>6} {'≥.80':>6} {'0':>6} {'≤30':>6} {'0':>5} {'0':>5}"
)


def _yes(ok: bool) -> str:
    return "yes" if ok else "no"


def row(name: str, m: dict) -> str:
    miss = missed(m)
    return (
        f"{name:>12} {m['valid_frac']:6.2f} {m['ne_med']:6.2f} {m['ne_p90']:6.2f} "
        f"{100 * m['k_med']:+6.1f}% {100 * m['k_p90']:5.1f}% {m['mu_med']:+7.3f} "
        f"{m['mu_p90']:6.3f} {m['k_cov']:6.2f} {m['mu_cov']:6.2f} {m['false_valid']:6d} "
        f"{m['delay_max']:6.1f} {m['misses']:5d} {m['false_det']:5d} {_yes(not miss):>4}  "
        + ", ".join(miss)
    )


def accuracy(seeds: range) -> tuple[dict, dict[str, bool]]:
    """Tables per weighting; (records, {setting: every row meets every target})."""
    all_recs, verdict = {}, {}
    for label, kwargs in SETTINGS.items():
        print(
            f"\nSlidingProbe accuracy, weighting '{label}' "
            f"(seeds {seeds.start}-{seeds.stop - 1} pooled per case):"
        )
        print(HEADER)
        print(TARGET_ROW)
        pooled, ok = [], True
        for surface, angle in CASES:
            recs = [run_episode(surface, angle, s, kwargs) for s in seeds]
            pooled += recs
            all_recs[(label, surface, angle)] = recs
            m = score(recs)
            ok &= not missed(m)
            print(row(f"{surface} {int(angle)}°", m))
        m = score(pooled)
        ok &= not missed(m)
        print(row("all six", m))
        verdict[label] = ok
    return all_recs, verdict


def accuracy_3d(seeds: range) -> dict[str, bool]:
    """3-D synthetic sliding table; {setting: all rows meet their targets}."""
    print(
        f"\n3-D synthetic sliding (random normal, 1 s each, search every 10 ms after 0.3 s, "
        f"seeds {seeds.start}-{seeds.stop - 1}):"
    )
    print(
        f"{'weighting':>12} {'surface':>8} {'valid':>6} {'target':>6} {'n° med':>7} "
        f"{'target':>7} {'κ med':>7} {'target':>7} {'ok':>4}"
    )
    verdict = {}
    for label, kwargs in SETTINGS.items():
        verdict[label] = True
        for name, ks in (("rigid", 5e4), ("soft", 260.0)):
            ang, kerr, n_inst = [], [], 0
            for seed in seeds:
                rng = np.random.default_rng(100 + seed)
                normal = rng.normal(size=3)
                run = sliding_contact(normal / np.linalg.norm(normal), ks, 0.41, seed=seed)
                est = ImpedancePerception(3, run.dt, detect=False, **kwargs)
                for i, (p, f) in enumerate(zip(run.position, run.force, strict=True)):
                    est.update(p, f)
                    if i >= 150 and i % 5 == 0:
                        n_inst += 1
                        s = est.surface()
                        if s.valid:
                            ang.append(_angle(s.normal, run.normal))
                            kerr.append(s.stiffness / run.stiffness - 1.0)
            valid = len(ang) / n_inst
            ne = float(np.median(ang)) if ang else float("nan")
            ke = float(np.median(kerr)) if kerr else float("nan")
            ok = valid >= 0.90 and ne <= TARGETS_3D[name] and abs(ke) <= 0.05
            verdict[label] &= ok
            print(
                f"{label:>12} {name:>8} {valid:6.2f} {'≥.90':>6} {ne:7.2f} "
                f"{'≤' + str(TARGETS_3D[name]):>7} {100 * ke:+6.1f}% {'±5%':>7} {_yes(ok):>4}"
            )
    return verdict


def _interleaved(
    candidate: Callable[[], float], reference: Callable[[], float], repeats: int
) -> tuple[np.ndarray, np.ndarray]:
    """Run candidate and reference alternately ``repeats`` times; their times per operation
    (s), each callable returning its own."""
    c, r = [], []
    for _ in range(repeats):
        c.append(candidate())
        r.append(reference())
    return np.array(c), np.array(r)


def _per_call(fn: Callable[[], object], calls: int) -> Callable[[], float]:
    def timed() -> float:
        t0 = time.process_time()
        for _ in range(calls):
            fn()
        return (time.process_time() - t0) / calls

    return timed


def _timing_row(name, cand, ref, ref_name, budget, rate: bool = False) -> tuple[str, bool]:
    """One table row. Times in s per operation; ``rate``: report and budget in operations/s.
    The budget is judged on the least-disturbed repeat (the machine is shared); the ratio to
    the reference (median over repeats, min-max spread) is what compares across machines."""
    ratio = cand / ref
    if rate:
        best, med, ref_med = 1.0 / cand.min(), 1.0 / np.median(cand), 1.0 / np.median(ref)
        ok, text, unit = best >= budget, f"≥ {budget:g}/s", "/s"
        ratio, fmt = 1.0 / ratio, "{:9.0f}"
    else:
        best, med, ref_med = 1e6 * cand.min(), 1e6 * np.median(cand), 1e6 * np.median(ref)
        ok, text, unit = best <= 1e6 * budget, f"{1e6 * budget:g} µs", "µs"
        fmt = "{:9.1f}"
    line = (
        f"{name:>30} {fmt.format(best)}{unit:>2} {fmt.format(med)}{unit:>2} {text:>9} "
        f"{_yes(ok):>4}   {ref_name + ': ' + fmt.format(ref_med).strip() + ' ' + unit:>34} "
        f"{np.median(ratio):8.2f}× {f'{ratio.min():.2f}-{ratio.max():.2f}':>12}"
    )
    return line, ok


def speed(repeats: int = 7) -> bool:
    """Timing table; True when every budget is met."""
    print(
        f"\nSpeed (candidate and reference interleaved, {repeats} repeats; budget judged on the "
        "best repeat; ratio = candidate / reference, median and min-max over repeats):"
    )
    print(
        f"{'operation':>30} {'best':>11} {'median':>11} {'budget':>9} {'ok':>4}   "
        f"{'reference (same run, median)':>34} {'ratio':>9} {'spread':>12}"
    )
    env = SlidingProbeEnv(surface="sponge")
    _, info = env.reset(seed=0)
    batches = [SensorBatch.of(info)]
    for _ in range(300):
        _, _, _, _, info = env.step(np.zeros(2))
        batches.append(SensorBatch.of(info))
    pos = np.concatenate([b.position for b in batches])
    frc = np.concatenate([b.force for b in batches])
    est = ImpedancePerception(2, 2e-3)
    n = len(pos)

    def feed() -> float:
        est.reset()
        t0 = time.process_time()
        for p, f in zip(pos, frc, strict=True):
            est.update(p, f)
        return (time.process_time() - t0) / n

    g, z = np.zeros((9, 9)), np.ones(9)

    def outer() -> float:
        t0 = time.process_time()
        for _ in range(n):
            g.__iadd__(np.outer(z, z))
        return (time.process_time() - t0) / n

    rows = [
        _timing_row(
            "update() per sample, 2-D", *_interleaved(feed, outer, repeats), "np.outer + add", 20e-6
        )
    ]
    est.reset()
    for p, f in zip(pos[: n * 9 // 10], frc[: n * 9 // 10], strict=True):
        est.update(p, f)  # ends in sliding contact
    if not est.surface().valid:
        raise RuntimeError("the 2-D timing stream must end in a valid estimate")
    r7 = np.eye(7) + 0.1
    solve = _per_call(lambda: np.linalg.solve(r7, np.ones((7, 4))), 2000)
    times = _interleaved(_per_call(est.surface, 100), solve, repeats)
    rows.append(_timing_row("surface() 2-D (fit + search)", *times, "np.linalg.solve 7×7", 1e-3))
    run = sliding_contact(np.array([0.2, 0.3, 1.0]), 260.0, 0.41, seed=0, duration=0.5)
    est3 = ImpedancePerception(3, run.dt, detect=False)
    for p, f in zip(run.position, run.force, strict=True):
        est3.update(p, f)
    times = _interleaved(_per_call(est3.surface, 50), solve, repeats)
    rows.append(_timing_row("surface() 3-D (fit + search)", *times, "np.linalg.solve 7×7", 5e-3))

    def episode(e) -> Callable[[], float]:
        def timed() -> float:
            e.reset(seed=0)
            t0 = time.process_time()
            for _ in range(300):
                e.step(np.zeros(2))
            return (time.process_time() - t0) / 300

        return timed

    wrapped = SurfacePerception(SlidingProbeEnv(surface="sponge"))
    raw = SlidingProbeEnv(surface="sponge")
    times = _interleaved(episode(wrapped), episode(raw), max(3, repeats // 2))
    rows.append(
        _timing_row("wrapped SlidingProbe steps/s", *times, "unwrapped env", 1000.0, rate=True)
    )
    rows.append(_vector_row(max(3, repeats // 2)))
    print("\n".join(line for line, _ in rows))
    return all(ok for _, ok in rows)


def _vector_row(repeats: int) -> tuple[str, bool]:
    """Batched SurfaceForce (N = 64) + BatchedSurfacePerception against the single wrapped env,
    interleaved: env-steps/s; ratio = speed-up (median, min-max), budget ≥ 5× on the median."""

    def run(env, n: int, steps: int) -> Callable[[], float]:
        action = np.tile(PRESS, (n, 1)) if n > 1 else PRESS

        def timed() -> float:
            env.reset(seed=0)
            t0 = time.process_time()
            for _ in range(steps):
                env.step(action)
            return (time.process_time() - t0) / (steps * n)

        return timed

    n = VECTOR_ENVS
    batched = BatchedSurfacePerception(
        gym.make_vec("impenv/SurfaceForce-v0", num_envs=n, vectorization_mode="vector_entry_point")
    )
    single = SurfacePerception(gym.make("impenv/SurfaceForce-v0"))
    cand, ref = _interleaved(run(batched, n, 150), run(single, 1, 300), repeats)
    speedup = ref / cand
    med = float(np.median(speedup))
    ok = med >= VECTOR_SPEEDUP
    name = f"batched N={n} + batched SurfacePerception / single wrapped, env-steps/s"
    line = (
        f"{name}\n{'':>30} {1.0 / cand.min():9.0f}/s {1.0 / np.median(cand):9.0f}/s "
        f"{'≥ ' + format(VECTOR_SPEEDUP, 'g') + '×':>9} {_yes(ok):>4}   "
        f"{'single wrapped: ' + format(1.0 / np.median(ref), '.0f') + ' /s':>34} "
        f"{med:8.2f}× {f'{speedup.min():.2f}-{speedup.max():.2f}':>12}"
    )
    return line, ok


def figure(recs: list[dict], path: Path, setting: str = DEFAULT):
    """Per case (one episode each): normal error (deg), κ̂ and μ̂ against the truth with their
    bounds, detected and true contact/release events. Returns the matplotlib Figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(recs), 3, figsize=(15, 2.6 * len(recs) + 1.2), squeeze=False)
    for i, r in enumerate(recs):
        t = np.array(r["t"])
        est = r["est"]
        valid = np.array([e["valid"] for e in est])
        err = np.full(len(est), np.nan)
        for j in np.flatnonzero(valid):
            err[j] = max(_angle(np.asarray(est[j]["normal"]), r["normal"]), 1e-3)
        ax = axes[i, 0]
        ax.semilogy(t, err, "k-", lw=1, label="normal error ∠(n̂, n), valid samples")
        ax.set_ylim(1e-2, 30.0)
        ax.set_ylabel("normal error (deg)")
        ax.set_title(f"{r['case']}: normal", fontsize=9, loc="left")
        panels = (
            (axes[i, 1], "stiffness", "stiffness_bound", r["stiffness"], "κ (N/m)", "κ"),
            (axes[i, 2], "friction", "friction_bound", r["friction"], "μ (–)", "μ"),
        )
        for ax, key, bkey, truth, ylabel, sym in panels:
            v = np.where(valid, [e[key] for e in est], np.nan)
            b = np.where(valid, [e[bkey] for e in est], np.nan)
            name = "κ̂ ± bound of eq. (20)" if sym == "κ" else "μ̂ ± its bound (half-width)"
            ax.fill_between(t, v - b, v + b, color="0.8", step="mid", label=name)
            ax.plot(t, v, "k-", lw=1, label="estimate (valid samples)")
            ax.axhline(truth, color="tab:blue", ls="--", lw=1, label="truth")
            ax.set_ylim(0.0, 2.0 * truth)
            ax.set_ylabel(ylabel)
            ax.set_title(f"{r['case']}: {sym} (true {truth:.3g})", fontsize=9, loc="left")
        on = [te for te, k in r["true_events"] if k == "contact"]
        off = [te for te, k in r["true_events"] if k == "separation"]
        for ax in axes[i]:
            for te, kind in r["detected"]:
                color = "tab:green" if kind == "contact" else "tab:orange"
                ax.axvline(te, color=color, lw=1.2, label=f"detected {kind}")
            for te, kind in r["true_events"]:
                ax.axvline(te, color="tab:red", ls=":", lw=1.0, label=f"true {kind}")
            if on and off:
                ax.set_xlim(min(on) - 0.2, max(off) + 0.2)
            ax.set_xlabel("time (s)")
    handles: dict[str, object] = {}
    for ax in axes.flat:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            handles.setdefault(lab, h)
    fig.suptitle(
        f"SlidingProbe impedance perception, zero action, '{setting}' weighting, "
        f"seed {recs[0]['seed']}: normal error, stiffness κ and friction μ against the truth",
        fontsize=11,
    )
    fig.legend(
        list(handles.values()),
        list(handles),
        loc="lower center",
        ncol=5,
        fontsize=8,
        frameon=False,
    )
    fig.tight_layout(rect=(0, 0.05, 1, 0.97))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    return fig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5, help="seeds per case (default 5)")
    parser.add_argument(
        "--seed-offset", type=int, default=0, help="first seed (default 0; e.g. 100: independent)"
    )
    parser.add_argument("--out", type=Path, default=Path("out/surface_perception.png"))
    parser.add_argument("--no-speed", action="store_true", help="skip the timing table")
    args = parser.parse_args()
    if args.seeds < 1:
        parser.error("--seeds must be >= 1")
    seeds = range(args.seed_offset, args.seed_offset + args.seeds)
    recs, verdict = accuracy(seeds)
    verdict_3d = accuracy_3d(seeds)
    fast = True if args.no_speed else speed()
    fig = figure([recs[(DEFAULT, s, a)][0] for s, a in CASES], args.out)
    print(f"\nfigure written to {args.out}")
    del fig
    print(
        f"\nAt the default settings: all SlidingProbe targets {_yes(verdict[DEFAULT])}, "
        f"3-D targets {_yes(verdict_3d[DEFAULT])}, "
        f"budgets {'not measured' if args.no_speed else _yes(fast)}."
    )


if __name__ == "__main__":
    main()
