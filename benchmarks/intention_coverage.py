"""x_d bands in every documented mode (issue 9 item 4): RMSE / trivial and 2σ coverage.

Run: ``python benchmarks/intention_coverage.py [--seeds 0 1] [--seconds 30] [--stride 25]
[--max-points 500] [--humans impedance/low ...] [--modes exact-time ...]``.

Zero-assist AdmittanceHandle episodes on the paper path (``benchmarks/intention_identified.py``
simulates them and builds the identifier's settings; the episode seed draws the human's
parameters, noise and excitation phases) for the impedance and two-link humans × low/high.
Every 1 kHz sample goes to an :class:`IntentionEstimator` on the slow stream
(``split_excitation``, mass observer, the GP absorbs every 10th sample), in each mode the
estimator documents:

- ``sparse-state`` (θ = [x, ẋ], local sparse GP, the wrapper's mode) with the x_d variance
  ``"fitc"`` and ``"projected"``;
- ``exact-state``, ``exact-position`` (θ = x), ``exact-time`` (θ = t): exact GPs on the
  ``--max-points`` most recent GP rows;

× impedance knowledge: ``true`` (the episode-mean truth matrices, ``impedance_rel_std=0``)
and ``given ±20 %`` (the truth × (1.2, 0.8, 1.2), ``impedance_rel_std=0.2``) and ``given
posture ±20 %`` (``PostureImpedance.fit`` of the per-step truth × the same factors, declared
0.2, as in ``intention_identified``) on the episode without excitation; ``identified``
(``impedance="identify"``) on the episode with the periodic 1 N rms excitation. x̂_d is
predicted every ``--stride`` 10 ms steps at the estimator's slow state (every mode on the
same steps) and scored from ``max(T / 3, t_valid)`` to the end
(``t_valid``: the first step with a valid identification on that human's excited episode).
Target (yes/no): 2σ coverage in [0.85, 0.99] for the given and identified rows; the true rows
are the reference (the two-link arm's impedance varies with posture: its episode mean is not
exact). The ``sparse-state fitc`` rows are marked "(paper's bound)" instead: the paper's FITC
x_d variance keeps the local conditional's data-independent residual, a floor of the sparse
approximation that the estimator documents as too wide wherever the impedance model is right
(:mod:`impenv.estimators.gp.sparse`); it is kept for comparison with the paper, not as a
calibrated band, so it is not judged. ``z rms`` is the RMS of the standardised errors (1 for a
calibrated Gaussian band).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: timings on one core
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from intention_identified import (  # benchmarks/ on sys.path
    HUMANS,
    Episode,
    estimator,
    excitation,
    identifier_kwargs,
    path_period,
    simulate,
    table,
)

from impenv.estimators.gp import IntentionEstimator

PATH = "paper"
#: mode -> (theta, sparse, extra estimator arguments)
MODES: dict[str, tuple[str, bool, dict[str, Any]]] = {
    "sparse-state fitc": ("state", True, {"desired_variance": "fitc"}),
    "sparse-state projected": ("state", True, {"desired_variance": "projected"}),
    "exact-state": ("state", False, {}),
    "exact-position": ("position", False, {}),
    "exact-time": ("time", False, {}),
}
KNOWLEDGE = ("true", "given ±20 %", "given posture ±20 %", "identified")
COVERAGE = (0.85, 0.99)
#: modes whose x_d variance is the paper's conservative bound (module doc): not judged
BOUND_MODES = ("sparse-state fitc",)


def build(
    knowledge: str, mode: str, ep: Episode, ident: dict[str, Any], max_points: int
) -> IntentionEstimator:
    """The estimator of one row (the settings of ``intention_identified.estimator`` plus the
    mode's θ, sparse/exact and window)."""
    theta, sparse, extra = MODES[mode]
    return estimator(
        knowledge, ep, ident, theta=theta, sparse=sparse, max_points=max_points, **extra
    )


def run(ep: Episode, est: IntentionEstimator, stride: int) -> dict[str, np.ndarray | float]:
    """Feed the episode; every ``stride`` steps the x̂_d error, trivial error and variance."""
    err, triv, var, ts = [], [], [], []
    t_valid = None
    for i, s in enumerate(ep.batches):
        est.update_batch(
            s.position, s.velocity, s.acceleration, s.force, t=s.t,
            excitation=s.excitation_or_zeros(),
        )  # fmt: skip
        h = est.impedance_estimate
        if t_valid is None and h is not None and h.valid:
            t_valid = float(s.t[-1])
        if i % stride or est.last_state is None:
            continue
        x, v, _, t = est.last_state
        tq = np.array([t]) if est.uses_time else None
        m, vv = est.predict_desired(x[None], v[None], t=tq)
        err.append(m[0] - ep.xd[i])
        triv.append(s.position[-1] - ep.xd[i])
        var.append(vv[0])
        ts.append(float(s.t[-1]))
    out: dict[str, Any] = {k: np.array(v) for k, v in
                           (("err", err), ("triv", triv), ("var", var), ("t", ts))}  # fmt: skip
    out["t_valid"] = t_valid
    return out


def score(r: dict[str, Any], lo: float) -> tuple[float, float, float]:
    """(RMSE / trivial RMSE, 2σ coverage, RMS of the standardised errors) from ``lo`` s."""
    w = r["t"] >= lo
    e, tr, v = r["err"][w], r["triv"][w], r["var"][w]
    z = e / np.sqrt(v)
    return (
        float(np.sqrt(np.mean(e**2) / np.mean(tr**2))),
        float(np.mean(np.abs(z) <= 2.0)),
        float(np.sqrt(np.mean(z**2))),
    )


def human_rows(
    human: str, preset: str, seed: int, seconds: float, modes: list[str], stride: int,
    max_points: int,
) -> list[list[str]]:  # fmt: skip
    """Rows of one human × preset × seed: every mode × knowledge."""
    quiet = simulate(human, preset, PATH, seconds, None, seed)
    exc = excitation("periodic", path_period(PATH))
    excited = simulate(human, preset, PATH, seconds, exc, seed)
    ident = identifier_kwargs(exc, excited.config)
    results = {}
    for mode in modes:
        for know in KNOWLEDGE:
            ep = excited if know == "identified" else quiet
            t0 = time.process_time()
            results[mode, know] = run(ep, build(know, mode, ep, ident, max_points), stride)
            results[mode, know]["cpu"] = time.process_time() - t0
    valid = [r["t_valid"] for (_, k), r in results.items() if k == "identified"]
    t_valid = valid[0] if valid and valid[0] is not None else None
    lo = max(seconds / 3.0, t_valid if t_valid is not None else 0.0)
    rows = []
    for (mode, know), r in results.items():
        ratio, cover, zrms = score(r, lo)
        if know == "true":
            verdict = "(reference)"
        elif mode in BOUND_MODES:
            verdict = "(paper's bound)"
        else:
            ok = COVERAGE[0] <= cover <= COVERAGE[1]
            verdict = "yes" if ok else "NO"
        note = ""
        if know == "identified":
            note = "never valid" if r["t_valid"] is None else f"valid {r['t_valid']:.1f} s"
        rows.append(
            [f"{human}/{preset}", str(seed), mode, know, f"{lo:.1f}-{seconds:g} s",
             f"{ratio:.3f}", f"{cover:.3f}", f"{zrms:.2f}", verdict,
             f"{r['cpu']:.1f}", note]
        )  # fmt: skip
    print(f"[{human}/{preset} seed {seed} done]", flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    parser.add_argument("--seconds", type=float, default=30.0, help="episode length (s)")
    parser.add_argument("--stride", type=int, default=25, help="10 ms steps between x_d reads")
    parser.add_argument("--max-points", type=int, default=500, help="exact GP window (rows)")
    parser.add_argument(
        "--humans", nargs="+", default=[f"{h}/{p}" for h, p in HUMANS],
        choices=[f"{h}/{p}" for h, p in HUMANS],
    )  # fmt: skip
    parser.add_argument("--modes", nargs="+", default=list(MODES), choices=list(MODES))
    args = parser.parse_args()
    t_all = time.perf_counter()
    rows: list[list[str]] = []
    for seed in args.seeds:
        for hp in args.humans:
            human, preset = hp.split("/")
            rows += human_rows(
                human, preset, seed, args.seconds, args.modes, args.stride, args.max_points
            )
    header = ["human", "seed", "mode", "impedance", "scored", "RMSE/trivial", "2sigma cov",
              "z rms", "cov in [0.85, 0.99]", "cpu s", "identified"]  # fmt: skip
    table(
        f"x_d bands ({PATH} path, {args.seconds:g} s episodes, GP every 10th 1 kHz sample, "
        f"x_d read every {args.stride} steps = {args.stride * 10} ms, exact window "
        f"{args.max_points} rows = {args.max_points / 100:g} s)",
        header,
        rows,
    )
    summary = []
    for hp in args.humans:
        for mode in args.modes:
            for know in KNOWLEDGE:
                sel = [r for r in rows if r[0] == hp and r[2] == mode and r[3] == know]
                cov, rat = [float(r[6]) for r in sel], [float(r[5]) for r in sel]
                n_in = sum(r[8] == "yes" for r in sel)
                summary.append(
                    [hp, mode, know, f"{min(cov):.3f}-{max(cov):.3f}",
                     f"{min(rat):.3f}-{max(rat):.3f}",
                     "-" if know == "true" or mode in BOUND_MODES else f"{n_in}/{len(sel)}"]
                )  # fmt: skip
    table(
        "Summary over the seeds",
        ["human", "mode", "impedance", "2sigma cov", "RMSE/trivial", "in [0.85, 0.99]"],
        summary,
    )
    judged = [r for r in rows if r[8] in ("yes", "NO")]
    n_ok = sum(r[8] == "yes" for r in judged)
    print(
        f"\ncoverage in [0.85, 0.99]: {n_ok} of {len(judged)} given/identified rows "
        "(the paper's FITC bound not judged)"
    )
    print(f"\ntotal runtime {time.perf_counter() - t_all:.1f} s")


if __name__ == "__main__":
    main()
