"""Accuracy and speed of impedance perception (surface normal, stiffness, friction).

Accuracy: the six paper cases on SlidingProbe (acrylic, file, sponge × 0°, 30°), zero action,
pooled over seeds, over the contact phase (true contact, excluding the first 0.2 s after each
detected contact), for the paper's weighting (halve after 1 mm or 0.1 s) and a 3 mm variant;
plus 3-D synthetic sliding (``impenv.estimators.perception.synthetic``). Speed: per-sample
update, one surface search in 2-D and 3-D, and wrapped-env steps/s, next to the real-time
budgets and to references measured in the same run. Writes a figure like the paper's Figs. 6-7.

    python benchmarks/surface_perception.py [--seeds 5] [--out out/surface_perception.png]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from impenv.envs.sliding_probe import SlidingProbeEnv
from impenv.estimators.perception import ImpedancePerception
from impenv.estimators.perception.synthetic import sliding_contact
from impenv.wrappers.surface_perception import SurfacePerception

CASES = [(s, a) for s in ("acrylic", "file", "sponge") for a in (0.0, 30.0)]
SETTINGS = {"paper 1 mm": {}, "3 mm": {"halving_distance": 3e-3}}
EVENT_TOL = 0.03  # s
SETTLE = 0.2  # s excluded after each detected contact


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
        rec["p"].append(info["sensor"]["position"][-1])
        rec["est"].append(info["surface_estimate"])
        rec["in_contact"].append(info["in_contact"])
        rec["true_events"] += info["events"]
        rec["detected"] += info["detected_events"]
    rec.update(
        normal=info["surface_normal"], stiffness=info["stiffness"], friction=info["friction"]
    )
    env.close()
    return rec


def score(recs: list[dict]) -> dict:
    """Pooled accuracy metrics of a list of episodes."""
    ne, ke, me, kc, mc = [], [], [], [], []
    n_phase = n_valid = false_valid = 0
    delays, misses, false_det = [], 0, 0
    for r in recs:
        contacts = [t for t, k in r["detected"] if k == "contact"]
        for t, est, inc in zip(r["t"], r["est"], r["in_contact"], strict=False):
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
            hits = [t - c[0] for t in det_t if any(0.0 <= t - te <= EVENT_TOL for te in c)]
            if hits:
                delays.append(min(hits))
            else:
                misses += 1
        false_det += sum(
            not any(0.0 <= t - te <= EVENT_TOL for te, _ in r["true_events"]) for t in det_t
        )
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


HEADER = (
    f"{'case':>12} {'valid':>6} {'n°med':>6} {'n°p90':>6} {'κ med':>7} {'κ p90':>6} "
    f"{'μ med':>7} {'μ p90':>6} {'κ cov':>6} {'μ cov':>6} {'val∉c':>6} "
    f"{'ev ms':>6} {'miss':>5} {'false':>5}"
)
TARGET = (
    f"{'target':>12} {'':>6} {'≤1':>6} {'≤3':>6} {'±5%':>7} {'≤15%':>6} {'±.02':>7} "
    f"{'≤.08':>6} {'≥.80':>6} {'≥.80':>6} {'0':>6} {'≤30':>6} {'0':>5} {'0':>5}"
)


def row(name: str, m: dict) -> str:
    return (
        f"{name:>12} {m['valid_frac']:6.2f} {m['ne_med']:6.2f} {m['ne_p90']:6.2f} "
        f"{100 * m['k_med']:+6.1f}% {100 * m['k_p90']:5.1f}% {m['mu_med']:+7.3f} "
        f"{m['mu_p90']:6.3f} {m['k_cov']:6.2f} {m['mu_cov']:6.2f} {m['false_valid']:6d} "
        f"{m['delay_max']:6.1f} {m['misses']:5d} {m['false_det']:5d}"
    )


def accuracy(seeds: int) -> dict[str, dict]:
    all_recs = {}
    for label, kwargs in SETTINGS.items():
        print(f"\nSlidingProbe accuracy, weighting '{label}' ({seeds} seeds pooled per case):")
        print(HEADER)
        print(TARGET)
        pooled = []
        for surface, angle in CASES:
            recs = [run_episode(surface, angle, s, kwargs) for s in range(seeds)]
            pooled += recs
            all_recs[(label, surface, angle)] = recs
            print(row(f"{surface} {int(angle)}°", score(recs)))
        print(row("all six", score(pooled)))
    return all_recs


def accuracy_3d(seeds: int) -> None:
    print("\n3-D synthetic sliding (random normal, 1 s each, search every 10 ms after 0.3 s):")
    print(
        f"{'weighting':>12} {'surface':>8} {'valid':>6} {'n° med':>7} {'target':>7} "
        f"{'κ med':>7} {'target':>7}"
    )
    for label, kwargs in SETTINGS.items():
        for name, ks, target in (("rigid", 5e4, 1.5), ("soft", 260.0, 5.0)):
            ang, kerr, n_inst = [], [], 0
            for seed in range(seeds):
                rng = np.random.default_rng(100 + seed)
                normal = rng.normal(size=3)
                run = sliding_contact(normal / np.linalg.norm(normal), ks, 0.41, seed=seed)
                est = ImpedancePerception(3, run.dt, detect=False, **kwargs)
                for i, (p, f) in enumerate(zip(run.position, run.force, strict=False)):
                    est.update(p, f)
                    if i >= 150 and i % 5 == 0:
                        n_inst += 1
                        s = est.surface()
                        if s.valid:
                            ang.append(_angle(s.normal, run.normal))
                            kerr.append(s.stiffness / run.stiffness - 1.0)
            print(
                f"{label:>12} {name:>8} {len(ang) / n_inst:6.2f} {np.median(ang):7.2f} "
                f"{'≤' + str(target):>7} {100 * np.median(kerr):+6.1f}% {'±5%':>7}"
            )


def _time(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(repeat):
            fn()
        best = min(best, (time.perf_counter() - t0) / repeat)
    return best


def speed() -> None:
    print("\nSpeed (best of 3; one core shared with other processes):")
    print(f"{'operation':>34} {'measured':>11} {'budget':>10} {'reference (same run)':>36}")
    env = SlidingProbeEnv(surface="sponge")
    _, info = env.reset(seed=0)
    pos, frc = [info["sensor"]["position"]], [info["sensor"]["force"]]
    for _ in range(300):
        _, _, _, _, info = env.step(np.zeros(2))
        pos.append(info["sensor"]["position"])
        frc.append(info["sensor"]["force"])
    pos, frc = np.concatenate(pos), np.concatenate(frc)
    est = ImpedancePerception(2, 2e-3)

    def feed() -> None:
        est.reset()
        for p, f in zip(pos, frc, strict=False):
            est.update(p, f)

    t_upd = _time(feed, 1) / len(pos)
    g = np.zeros((9, 9))
    z = np.ones(9)

    def ref_outer() -> None:
        nonlocal g
        for _ in range(len(pos)):
            g += np.outer(z, z)

    t_ref = _time(ref_outer, 1) / len(pos)
    print(
        f"{'update() per sample, 2-D':>34} {1e6 * t_upd:9.1f}µs {'20 µs':>10} "
        f"{'np.outer + add per sample: ' + f'{1e6 * t_ref:.1f} µs':>36}"
    )
    est.reset()
    for p, f in zip(pos[: len(pos) * 9 // 10], frc[: len(pos) * 9 // 10], strict=False):
        est.update(p, f)  # ends in sliding contact
    assert est.surface().valid
    t_s2 = _time(est.surface, 200)
    r7 = np.eye(7) + 0.1
    t_solve = _time(lambda: np.linalg.solve(r7, np.ones((7, 4))), 2000)
    print(
        f"{'surface() 2-D (fit + search)':>34} {1e6 * t_s2:9.1f}µs {'1000 µs':>10} "
        f"{'np.linalg.solve 7×7: ' + f'{1e6 * t_solve:.1f} µs':>36}"
    )
    run = sliding_contact(np.array([0.2, 0.3, 1.0]), 260.0, 0.41, seed=0, duration=0.5)
    est3 = ImpedancePerception(3, run.dt, detect=False)
    for p, f in zip(run.position, run.force, strict=False):
        est3.update(p, f)
    t_s3 = _time(est3.surface, 100)
    print(
        f"{'surface() 3-D (fit + search)':>34} {1e6 * t_s3:9.1f}µs {'5000 µs':>10} "
        f"{'(same reference)':>36}"
    )
    wrapped = SurfacePerception(SlidingProbeEnv(surface="sponge"))
    raw = SlidingProbeEnv(surface="sponge")

    def episode(e) -> None:
        e.reset(seed=0)
        for _ in range(500):
            e.step(np.zeros(2))

    sps = 500 / _time(lambda: episode(wrapped), 1)
    sps_raw = 500 / _time(lambda: episode(raw), 1)
    print(
        f"{'wrapped SlidingProbe steps/s':>34} {sps:11.0f} {'≥ 1000':>10} "
        f"{'unwrapped env: ' + f'{sps_raw:.0f} steps/s':>36}"
    )


def figure(recs: dict, path: Path) -> None:
    """Figs. 6-7 analogue: trajectory with normals; κ̂ and μ̂ with bound bands and events."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(CASES), 3, figsize=(15, 3.0 * len(CASES)))
    for i, (surface, angle) in enumerate(CASES):
        r = recs[("paper 1 mm", surface, angle)][0]
        t = np.array(r["t"])
        p = np.array(r["p"])
        valid = np.array([e["valid"] for e in r["est"]])
        kap = np.array([e["stiffness"] for e in r["est"]])
        kb = np.array([e["stiffness_bound"] for e in r["est"]])
        mu = np.array([e["friction"] for e in r["est"]])
        mb = np.array([e["friction_bound"] for e in r["est"]])
        ax = axes[i, 0]
        ax.plot(p[:, 0], p[:, 1], "k-", lw=1)
        idx = np.where(valid)[0][::4]
        nrm = np.array([r["est"][j]["normal"] for j in idx]).reshape(-1, 2)
        ax.quiver(
            p[idx, 0], p[idx, 1], nrm[:, 0], nrm[:, 1], color="tab:red", scale=25, width=0.004
        )
        ax.set_aspect("equal")
        ax.set_title(f"{surface} {int(angle)}°: trajectory and n̂")
        for ax, val, bnd, truth, name in (
            (axes[i, 1], kap, kb, r["stiffness"], "κ̂ (N/m)"),
            (axes[i, 2], mu, mb, r["friction"], "μ̂"),
        ):
            v = np.where(valid, val, np.nan)
            b = np.where(valid, bnd, np.nan)
            ax.fill_between(t, v - b, v + b, color="0.8", step="mid")
            ax.plot(t, v, "k-", lw=1)
            ax.axhline(truth, color="tab:blue", ls="--", lw=1)
            for te, kind in r["detected"]:
                ax.axvline(te, color="tab:green" if kind == "contact" else "tab:orange", lw=0.8)
            ax.set_ylim(0, 2 * truth)
            ax.set_xlim(2.0, 4.7)
            ax.set_ylabel(name)
        axes[i, 2].set_xlabel("t (s)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    print(f"\nfigure written to {path}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--out", type=Path, default=Path("out/surface_perception.png"))
    args = parser.parse_args()
    recs = accuracy(args.seeds)
    accuracy_3d(args.seeds)
    speed()
    figure(recs, args.out)


if __name__ == "__main__":
    main()
