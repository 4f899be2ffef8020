"""Per-sample cost of ``update`` + ``predict_desired`` with identification (issue 9 timing).

Run: ``python benchmarks/intention_speed.py [--repeats 7] [--block 500] [--profile]``.

One zero-assist AdmittanceHandle episode per human (impedance and two_link, low preset, the
paper path, seed 0) with the periodic excitation of ``benchmarks/intention_identified.py``
(1 N rms multisine, 2–8 Hz, 12 lines per axis, lines between the path's harmonics), 25 s of
1 kHz samples. Estimators (one BLAS thread, CPU time per sample):

- deployed, prior / identified: ``IntentionEstimator(impedance="identify")`` with its default
  ``gp_every`` (the slow stream's GP rows every 10 ms: every 10th sample), x_d once per 10
  samples (as ``HumanIntention`` runs it), timed from 1 s (the identifier's isotropic prior:
  one model group) and from 20 s (valid identification, a non-isotropic impedance: one sparse
  GP per model axis, updated and queried together by ``FusedLocalGPs``);
- deployed, x_d every sample, prior / identified: the default estimator, ``update`` and
  ``predict_desired`` after every sample (the configuration
  ``benchmarks/intention_identified.py`` scores): nine of ten x_d queries are at a state the
  GP has not just absorbed, so they cannot reuse the update's rows;
- strict, prior / identified: ``gp_every=1`` (not the default), the GP absorbs every sample
  and x_d is predicted after every sample;
- reference: the given-impedance strict path (``IntentionEstimator(mu_*=truth)``, no split),
  the reference of ``intention_identified.py``'s timing section.

The identifier settings are the ones ``HumanIntention`` passes from such an env (band, period,
the posture model, the grasp coupling). Blocks of ``--block`` samples (default one
identifier read, ``check_time`` 0.5 s, per block: the amortised cost of ``estimate()`` is in
every block; repeats × block must fit in the 5 s after the warm-up, or the stream wraps and
the identifier sees a jump) are interleaved over the cases and repeated; the table gives
the median and the fastest block, the ratio to the reference's median and the budget
(0.25 ms per sample, every row but the reference). ``--profile`` prints the cProfile top
functions (by own time) of the strict identified path.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: timings on one core
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import cProfile
import io
import pstats
import time
from dataclasses import dataclass

import numpy as np

from impenv.contracts import SensorBatch
from impenv.envs.admittance_handle import AdmittanceHandleEnv
from impenv.estimators.gp import IntentionEstimator

BUDGET = 2.5e-4  # s per 1 kHz sample
SECONDS = 25.0
WARM_PRIOR, WARM_VALID = 1000, 20000  # samples fed before timing


@dataclass
class Stream:
    """The episode's 1 kHz samples and the identifier settings the wrapper would pass."""

    X: np.ndarray
    V: np.ndarray
    A: np.ndarray
    U: np.ndarray
    E: np.ndarray
    truth: tuple[np.ndarray, np.ndarray, np.ndarray]  # episode-mean M, D, K
    ident: dict


def simulate(human: str) -> Stream:
    period = AdmittanceHandleEnv(path="paper").path.duration
    exc = {"kind": "multisine", "rms": 1.0, "band": (2.0, 8.0), "lines": 12, "period": period}
    env = AdmittanceHandleEnv(human=human, preset="low", path="paper", config={"excitation": exc})
    _, info = env.reset(seed=0)
    batches, mats = [SensorBatch.of(info)], []
    zero = np.zeros(2, dtype=np.float32)
    for _ in range(round(SECONDS / env.config["agent_dt"])):
        _, _, _, _, info = env.step(zero)
        batches.append(SensorBatch.of(info))
        mats.append([info[f"human_{n}_matrix"] for n in ("mass", "damping", "stiffness")])
    env.close()

    def cat(f):
        return np.concatenate([f(b) for b in batches])

    truth = tuple(np.mean([m[i] for m in mats], axis=0) for i in range(3))
    return Stream(
        cat(lambda b: b.position),
        cat(lambda b: b.velocity),
        cat(lambda b: b.acceleration),
        cat(lambda b: b.force),
        cat(lambda b: b.excitation_or_zeros()),
        truth,
        {
            "band": (2.0, 8.0),
            "period": float(period),
            "posture": True,
            "coupling": (float(env.config["grasp_stiffness"]), float(env.config["grasp_damping"])),
        },
    )


class Case:
    """One estimator fed the stream from ``start``, x_d predicted after every ``every``-th."""

    def __init__(self, est: IntentionEstimator, s: Stream, start: int, every: int) -> None:
        self.est, self.s, self.every = est, s, every
        self.k = 0
        self.start = start
        self.feed(start)

    def feed(self, n: int) -> float:
        """CPU seconds per sample of the next ``n`` samples (the stream wraps after its end:
        the timing does not depend on the values)."""
        s, est, every = self.s, self.est, self.every
        N = s.X.shape[0]
        c0 = time.process_time()
        for _ in range(n):
            k = self.k if self.k < N else self.start + (self.k - self.start) % (N - self.start)
            est.update(s.X[k], s.V[k], s.A[k], s.U[k], excitation=s.E[k])
            self.k += 1
            if self.k % every == 0:
                x, v, _, _ = est.last_state
                est.predict_desired(x, v)
        return (time.process_time() - c0) / max(n, 1)


def cases(s: Stream) -> dict[str, Case]:
    mu = dict(zip(("mu_m", "mu_d", "mu_k"), s.truth, strict=True))
    ident = s.ident
    return {
        "strict, prior": Case(
            IntentionEstimator(impedance="identify", identifier_kwargs=ident, gp_every=1),
            s,
            WARM_PRIOR,
            1,
        ),
        "strict, identified": Case(
            IntentionEstimator(impedance="identify", identifier_kwargs=ident, gp_every=1),
            s,
            WARM_VALID,
            1,
        ),
        "deployed, prior": Case(
            IntentionEstimator(impedance="identify", identifier_kwargs=ident),
            s,
            WARM_PRIOR,
            10,
        ),
        "deployed, identified": Case(
            IntentionEstimator(impedance="identify", identifier_kwargs=ident),
            s,
            WARM_VALID,
            10,
        ),
        "deployed, x_d every sample, prior": Case(
            IntentionEstimator(impedance="identify", identifier_kwargs=ident),
            s,
            WARM_PRIOR,
            1,
        ),
        "deployed, x_d every sample, identified": Case(
            IntentionEstimator(impedance="identify", identifier_kwargs=ident),
            s,
            WARM_VALID,
            1,
        ),
        "reference (given, strict)": Case(IntentionEstimator(**mu), s, WARM_PRIOR, 1),
    }


def measure(human: str, repeats: int, block: int) -> list[list[str]]:
    s = simulate(human)
    cs = cases(s)
    per: dict[str, list[float]] = {k: [] for k in cs}
    for rep in range(repeats):
        order = list(cs) if rep % 2 == 0 else list(cs)[::-1]
        for name in order:
            per[name].append(cs[name].feed(block))
    ref = float(np.median(per["reference (given, strict)"]))
    rows = []
    for name, c in cs.items():
        med, best = float(np.median(per[name])), float(np.min(per[name]))
        budget = not name.startswith("reference")
        groups = len(c.est.sparse_groups)
        ok = ("yes" if med <= BUDGET else "NO") if budget else "-"
        rows.append(
            [
                f"{human}: {name}",
                f"{groups}",
                "yes" if c.est.impedance_estimate is not None and c.est.impedance_estimate.valid
                else "no",
                f"{1e3 * med:.3f}",
                f"{1e3 * best:.3f}",
                f"{med / ref:.2f}",
                f"{1e3 * BUDGET:.3f}" if budget else "-",
                ok,
            ]
        )  # fmt: skip
    return rows


def profile(human: str, n: int) -> str:
    s = simulate(human)
    c = cases(s)["strict, identified"]
    pr = cProfile.Profile()
    pr.enable()
    c.feed(n)
    pr.disable()
    out = io.StringIO()
    pstats.Stats(pr, stream=out).sort_stats("tottime").print_stats(25)
    return out.getvalue()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--block", type=int, default=500)
    parser.add_argument("--profile", action="store_true")
    args = parser.parse_args()
    if args.repeats < 1 or args.block < 1:
        parser.error("--repeats and --block must be >= 1")
    t0 = time.perf_counter()
    header = ["case", "groups", "valid", "median ms", "best ms", "/ ref", "budget", "met"]
    rows = [r for h in ("impedance", "two_link") for r in measure(h, args.repeats, args.block)]
    widths = [max(len(h), *(len(r[i]) for r in rows)) + 2 for i, h in enumerate(header)]
    print("update + predict_desired per 1 kHz sample (CPU time, one BLAS thread)")
    print("".join(h.rjust(w) for h, w in zip(header, widths, strict=True)))
    for r in rows:
        print("".join(c.rjust(w) for c, w in zip(r, widths, strict=True)))
    print(f"load average at the end: {os.getloadavg()[0]:.1f} (2 cores shared)")
    if args.profile:
        print(profile("two_link", 2000))
    print(f"total runtime {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
