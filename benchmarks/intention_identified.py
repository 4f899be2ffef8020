"""Intention without oracle knowledge (issue 9): identified vs given ±20 % vs true impedance.

Run: ``python benchmarks/intention_identified.py [--quick]``.

For the impedance and two-link humans × low/high presets, zero-assist AdmittanceHandle
episodes on the flower path, with the env's excitation on (``excitation`` config: 1 N rms
multisine, 12 lines per axis in 2–15 Hz, whole episode) and off. Every 1 kHz sensor sample
(with ``SensorBatch.excitation``) goes to an :class:`IntentionEstimator` with the excitation
split on (the GP absorbs every 10th sample, as the wrapper does); x̂_d is evaluated every step
at the estimator's slow state and scored after the first third of the episode:

- identified: ``impedance="identify"`` (default priors 3 kg / 15 Ns/m / 300 N/m as the
  identifier's vague prior);
- given ±20 %: the episode-mean truth matrices × (1.2, 0.8, 1.2), ``impedance_rel_std=0.2``;
- true: the episode-mean truth matrices (``info["human_*_matrix"]``), ``impedance_rel_std=0``.

Targets (yes/no): identified and given with excitation: x_d RMSE ≤ 0.35 × trivial (impedance
human) / 0.45 × (two-link), 2σ coverage in [0.85, 0.99]; given without excitation: the same;
no knowledge (identified) without excitation: coverage ≥ 0.85. Timing: update +
predict_desired per 1 kHz sample with identification, strict (GP and x_d on every sample) and
deployed (GP every 10th sample, x_d once per 10 ms step, as the rows above), against the
given-impedance strict path in the same run, interleaved blocks, median of repeats; budget
0.25 ms (CPU, one thread).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: timings on one core
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import time
from dataclasses import dataclass

import numpy as np

from impenv.contracts import HandleTruth, SensorBatch
from impenv.envs.admittance_handle import AdmittanceHandleEnv
from impenv.estimators.gp import IntentionEstimator

HUMANS = (("impedance", "low"), ("impedance", "high"), ("two_link", "low"), ("two_link", "high"))
EXCITATION = {"kind": "multisine", "rms": 1.0, "band": (2.0, 15.0), "lines": 12}
FACTORS = (1.2, 0.8, 1.2)  # (mass, damping, stiffness): priors within ±20 % of the truth


@dataclass
class Episode:
    """Per-step sensor batches and truth of one zero-assist episode."""

    batches: list[SensorBatch]
    xd: list[np.ndarray]  # true x_d at the step's last sample
    truth: tuple[np.ndarray, np.ndarray, np.ndarray]  # episode-mean M, D, K (2, 2)


def simulate(human: str, preset: str, seconds: float, excited: bool, seed: int = 0) -> Episode:
    cfg = {"excitation": dict(EXCITATION)} if excited else None
    env = AdmittanceHandleEnv(human=human, preset=preset, path="flower", config=cfg)
    _, info = env.reset(seed=seed)
    batches, xd, mats = [SensorBatch.of(info)], [HandleTruth.of(info).x_d[-1]], []
    zero = np.zeros(2, dtype=np.float32)
    for _ in range(round(seconds / 0.01)):
        _, _, _, _, info = env.step(zero)
        batches.append(SensorBatch.of(info))
        xd.append(HandleTruth.of(info).x_d[-1])
        mats.append([info[f"human_{n}_matrix"] for n in ("mass", "damping", "stiffness")])
    env.close()
    m, d, k = (np.mean([x[i] for x in mats], axis=0) for i in range(3))
    return Episode(batches, xd, (m, d, k))


def estimator(mode: str, truth: tuple[np.ndarray, ...]) -> IntentionEstimator:
    if mode == "identified":
        return IntentionEstimator(impedance="identify", gp_every=10)
    f = FACTORS if mode == "given ±20 %" else (1.0, 1.0, 1.0)
    mu = {n: c * t for n, c, t in zip(("mu_m", "mu_d", "mu_k"), f, truth, strict=True)}
    rel = 0.2 if mode == "given ±20 %" else 0.0
    return IntentionEstimator(split_excitation=True, gp_every=10, impedance_rel_std=rel, **mu)


def score(ep: Episode, est: IntentionEstimator) -> tuple[float, float]:
    """(x̂_d RMSE / trivial RMSE, 2σ coverage) over the last two thirds of the steps."""
    err, triv, hit = [], [], []
    start = len(ep.batches) // 3
    for i, s in enumerate(ep.batches):
        est.update_batch(
            s.position,
            s.velocity,
            s.acceleration,
            s.force,
            t=s.t,
            excitation=s.excitation_or_zeros(),
        )
        if i < start or est.last_state is None:
            continue
        x, v, _, _ = est.last_state
        m, var = est.predict_desired(x, v)
        e = m[0] - ep.xd[i]
        err.append(e)
        triv.append(s.position[-1] - ep.xd[i])
        hit.append(np.abs(e) <= 2.0 * np.sqrt(var[0]))
    err, triv = np.array(err), np.array(triv)
    return float(np.sqrt(np.mean(err**2) / np.mean(triv**2))), float(np.mean(hit))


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


def _per_sample(est, X, V, A, U, E, lo: int, n: int, every: int) -> float:
    """CPU seconds per sample of ``update`` on samples lo..lo+n and ``predict_desired`` at the
    estimator's slow state after every ``every``-th."""
    c0 = time.process_time()
    for k in range(lo, lo + n):
        est.update(X[k], V[k], A[k], U[k], excitation=E[k])
        if (k + 1) % every == 0:
            x, v, _, _ = est.last_state
            est.predict_desired(x, v)
    return (time.process_time() - c0) / n


def timing(ep: Episode, repeats: int) -> list[list[str]]:
    """CPU time per 1 kHz sample of update + predict_desired with identification, interleaved
    blocks of 500 samples against the given-impedance reference, median over repeats:

    - strict: the GP absorbs every sample and x_d is predicted after every sample;
    - deployed: as the wrapper and the rows above run it (GP every 10th sample, x_d predicted
      once per 10 ms env step); the split and the identifier see every sample in both.
    """
    s = ep.batches
    X = np.concatenate([b.position for b in s])
    V = np.concatenate([b.velocity for b in s])
    A = np.concatenate([b.acceleration for b in s])
    U = np.concatenate([b.force for b in s])
    E = np.concatenate([b.excitation_or_zeros() for b in s])
    mu = dict(zip(("mu_m", "mu_d", "mu_k"), ep.truth, strict=True))
    cases = {
        "strict": (IntentionEstimator(impedance="identify"), 1),
        "reference": (IntentionEstimator(**mu), 1),
        "deployed": (IntentionEstimator(impedance="identify", gp_every=10), 10),
    }
    per = {k: [] for k in cases}
    n0 = 500
    for rep in range(repeats):
        order = list(cases) if rep % 2 == 0 else list(cases)[::-1]
        for name in order:
            est, every = cases[name]
            per[name].append(_per_sample(est, X, V, A, U, E, n0 + rep * 500, 500, every))
    med = {k: float(np.median(v)) for k, v in per.items()}
    ref = med["reference"]

    def row(label: str, key: str, budget: bool) -> list[str]:
        ms = med[key]
        met = ("yes" if ms <= 2.5e-4 else "NO") if budget else "-"
        return [label, f"{1e3 * ms:.3f}", f"{ms / ref:.2f}", "0.250" if budget else "-", met]

    return [
        row("identify, GP + x_d every sample (strict)", "strict", True),
        row("identify, GP every 10th, x_d per 10 ms step (deployed)", "deployed", True),
        row("given impedance, GP + x_d every sample (reference)", "reference", False),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="20 s episodes instead of 30 s")
    args = parser.parse_args()
    seconds = 20.0 if args.quick else 30.0
    t_all = time.perf_counter()
    rows = []
    keep = None
    for human, preset in HUMANS:
        for excited in (True, False):
            ep = simulate(human, preset, seconds, excited)
            if keep is None and excited:
                keep = ep
            for mode in ("identified", "given ±20 %", "true"):
                est = estimator(mode, ep.truth)
                ratio, cover = score(ep, est)
                extra = ""
                if mode == "identified":
                    h = est.impedance_estimate
                    k_true = ep.truth[2]
                    k_err = np.linalg.norm(est.impedance_matrices[2] - k_true) / np.linalg.norm(
                        k_true
                    )
                    extra = f"{'valid' if h.valid else 'invalid'}, K err {k_err:.2f}"
                rows.append(
                    [
                        f"{human}/{preset}",
                        "on" if excited else "off",
                        mode,
                        f"{ratio:.3f}",
                        f"{cover:.3f}",
                        target(mode, excited, human, ratio, cover),
                        extra,
                    ]
                )
            print(f"[{human}/{preset} excitation {'on' if excited else 'off'} done]", flush=True)
    table(
        f"Intention (flower path, {seconds:g} s, scored on the last two thirds; x_d RMSE / "
        "trivial x_hat_d = x, 2 sigma coverage)",
        ["human", "excitation", "impedance", "RMSE/trivial", "2sigma cov", "target", "identified"],
        rows,
    )
    table(
        "Timing (CPU, one BLAS thread; ms per 1 kHz sample, ratio to the reference in this run)",
        ["measurement", "ms", "ratio", "budget ms", "met"],
        timing(keep, 3 if args.quick else 5),
    )
    print(f"\ntotal runtime {time.perf_counter() - t_all:.1f} s")


if __name__ == "__main__":
    main()
