"""Reproduction of Medina et al.'s impedance-GP evaluation on the AdmittanceHandle env.

Run: ``python benchmarks/impedance_gp.py [--out out/impedance_gp] [--stride 10] [--quick]``.
All data come from ``AdmittanceHandleEnv`` episodes with zero assistance (the handle follows the
human only), sensor samples at 1 kHz, the estimator inputs stated per table. Tables:

1. Fig. 3 — exact GPs, θ = x, equilibrium prior, deterministic impedance plus k_îint with the
   naive model's learned hyperparameters (as in the paper), over a grid of μ_k × μ_d (μ_m = 3
   kg) vs the naive GP(0, SE) on ξ = [x, ẋ]; training set a subsample of the 3 repetitions of
   the paper path, test set the remaining samples.
2. Table II — local sparse GPs (5 × 5 models × 81 inducing inputs), θ = [x, ẋ], 10 repetitions of
   the flower path: (A) online, each sample predicted before it is absorbed; (B) updated during
   the first repetition only, scored on repetitions 2–10. Priors within ±20 % of the truth
   (μ_m ×1.2, μ_d ×0.8, μ_k ×1.2), the truth being the episode mean of the human's full (2, 2)
   Cartesian impedance (diagonal for the impedance human; ``J⁻ᵀ X J⁻¹`` for the two-link arm,
   read from the env's arm since ``info["human_*"]`` carries only the diagonals). For the arm
   the paper's diagonal model with the truth's diagonals is also reported ("diag").
   Naive hyperparameters learned on the first repetition.
3. Transfer — trained on a D_r = 6 Ns/m episode, tested on a D_r = 4 Ns/m episode of the same
   human: θ = t with a constant prior (exact), the state-θ sparse model, and the naive GP.
4. Intention — x_d RMSE vs the trivial x̂_d = x and 2σ coverage (Table II runs), with given
   priors and with priors learned by ``fit(optimize=True)`` from the paper's defaults (the
   default MAP-II hyperprior, pure ML, and the defaults without learning for reference).
5. Speed — update + predict_desired per sample (budget 0.2 ms, the paper's 1 kHz loop), exact
   GP refits at n = 500 / 1,000 / 2,000 and the wrapped env's steps/s, all in this run.

A Fig. 4-like PNG (arrows from x to x̂_d) is written to ``--out``. Timings use one BLAS thread.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: timings on one core
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from impenv.contracts import HandleTruth, SensorBatch
from impenv.envs.admittance_handle import AdmittanceHandleEnv
from impenv.estimators.gp import (
    ExactGP,
    GPInputs,
    ImpedanceModel,
    IntentionEstimator,
    NaiveModel,
    msll,
    smse,
)
from impenv.estimators.gp.kernels import SquaredExponential
from impenv.estimators.gp.learning import DEFAULT_HYPERPRIOR_STD
from impenv.wrappers.human_intention import HumanIntention

HUMANS = (("impedance", "low"), ("impedance", "high"), ("two_link", "low"), ("two_link", "high"))
PRIOR_FACTORS = {"mu_m": 1.2, "mu_d": 0.8, "mu_k": 1.2}  # priors within ±20 % of the truth


@dataclass
class Episode:
    """1 kHz samples of one zero-assist episode (arrays (n, 2), t and phase (n,))."""

    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    a: np.ndarray
    u: np.ndarray
    xd: np.ndarray
    phase: np.ndarray
    mass: np.ndarray  # (2, 2) episode means of the human's Cartesian hand impedance (truth)
    damping: np.ndarray
    stiffness: np.ndarray

    def diagonal(self, name: str) -> np.ndarray:
        """(2,) diagonal of a truth matrix: what ``info["human_<name>"]`` reports."""
        return np.diag(getattr(self, name)).copy()


def cartesian_impedance(human) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Full (2, 2) Cartesian mass, damping, stiffness of the env's human right now (truth).

    ``info["human_*"]`` gives only the diagonals; the two-link arm's ``J⁻ᵀ X J⁻¹`` (X = M_q,
    D_q, K_q) is strongly coupled (off-diagonal stiffness ≈ −0.45 of the diagonal on the paper
    path), so a diagonal prior misdescribes it whatever its values.
    """
    if human.kind != "two_link":
        return tuple(np.diag(v) for v in human.impedance())
    q1, q2, _, _ = human.joint_state()
    jinv = np.linalg.inv(human.jacobian(np.array(q1), np.array(q2)))
    return tuple(
        jinv.T @ x @ jinv for x in (human.mass_matrix(np.array(q2)), human.dq_gain, human.kq)
    )


def run_episode(human, preset, path, reps, robot_damping=6.0, seed=0) -> Episode:
    env = AdmittanceHandleEnv(
        human=human,
        preset=preset,
        path=path,
        config={"robot_damping": (robot_damping, robot_damping)},
    )
    _, info = env.reset(seed=seed)
    n_steps = round(reps * info["path_duration"] / env.default_config()["agent_dt"])
    rows, imp = [], []

    def grab(info):
        s, tr = SensorBatch.of(info), HandleTruth.of(info)
        dur = info["path_duration"]
        ph = info["path_phase"] - (s.t[-1] - s.t) / dur
        rows.append((s.t, s.position, s.velocity, s.acceleration, s.force, tr.x_d, ph))

    grab(info)
    zero = np.zeros(2, dtype=np.float32)
    for _ in range(n_steps):
        _, _, _, _, info = env.step(zero)
        grab(info)
        imp.append(cartesian_impedance(env.unwrapped.human))
    cols = [np.concatenate(c) for c in zip(*rows, strict=True)]
    m, d, k = (np.mean([i[j] for i in imp], axis=0) for j in range(3))
    env.close()
    return Episode(*cols, mass=m, damping=d, stiffness=k)


def priors(ep: Episode, coupled: bool = True, factors=PRIOR_FACTORS) -> dict[str, np.ndarray]:
    """Truth x factors: (2, 2) matrices (``coupled``) or their diagonals (the paper's model)."""
    get = (lambda n: getattr(ep, n)) if coupled else ep.diagonal
    names = {"mu_m": "mass", "mu_d": "damping", "mu_k": "stiffness"}
    return {mu: factors[mu] * get(name) for mu, name in names.items()}


def inputs(ep: Episode, idx) -> GPInputs:
    return GPInputs(ep.x[idx], ep.v[idx], ep.a[idx], t=ep.t[idx])


def xd_scores(mean, var, ep: Episode, idx) -> tuple[float, float, float]:
    """(RMSE of x̂_d, RMSE of the trivial x̂_d = x, 2σ coverage), over both axes, m."""
    err = mean - ep.xd[idx]
    rmse = float(np.sqrt(np.mean(err**2)))
    trivial = float(np.sqrt(np.mean((ep.x[idx] - ep.xd[idx]) ** 2)))
    cover = float(np.mean(np.abs(err) <= 2 * np.sqrt(var)))
    return rmse, trivial, cover


def table(title: str, header: list[str], rows: list[list], fmt: str = "{:>10}") -> None:
    print(f"\n{title}")
    widths = [max(len(str(h)), *(len(str(r[i])) for r in rows)) + 2 for i, h in enumerate(header)]
    print("".join(str(h).rjust(w) for h, w in zip(header, widths, strict=True)))
    for r in rows:
        print("".join(str(c).rjust(w) for c, w in zip(r, widths, strict=True)))


def f3(v: float) -> str:
    return f"{v:.3f}"


# --------------------------------------------------------------------------- 1. Fig. 3
def fig3(episodes: dict, quick: bool) -> None:
    mu_ks = [75.0, 150.0, 300.0, 600.0] if quick else [75.0, 150.0, 300.0, 600.0, 1200.0]
    mu_ds = [5.0, 10.0, 20.0, 40.0] if quick else [5.0, 10.0, 20.0, 40.0, 80.0]
    n_train = 300 if quick else 400
    for (human, preset), ep in episodes.items():
        n = ep.t.size
        tr = np.unique(np.linspace(0, n - 1, n_train).round().astype(int))
        rest = np.setdiff1d(np.arange(n), tr)
        te = rest[:: max(1, rest.size // 3000)]
        A, S = inputs(ep, tr), inputs(ep, te)
        naive = []
        for i in range(2):
            nm = NaiveModel(2, noise_variance=1e-2)
            nm.fit_hyperparameters(A, ep.u[tr, i], n_restarts=2, random_state=i)
            naive.append(nm)
        mean = np.column_stack(
            [ExactGP(m).fit(A, ep.u[tr, i]).predict(S) for i, m in enumerate(naive)]
        )
        sd = np.column_stack(
            [
                ExactGP(m).fit(A, ep.u[tr, i]).predict(S, True, include_noise=True)[1]
                for i, m in enumerate(naive)
            ]
        )
        s_naive = float(np.mean(smse(ep.u[te], mean)))
        l_naive = float(np.mean(msll(ep.u[te], mean, sd**2, ep.u[tr])))
        grid_s, grid_l = [], []
        for mk in mu_ks:
            rs, rl = [], []
            for md in mu_ds:
                mean = np.empty((te.size, 2))
                var = np.empty((te.size, 2))
                for i in range(2):
                    model = ImpedanceModel(
                        theta="position",
                        axis=i,
                        mu_m=3.0,
                        mu_d=md,
                        mu_k=mk,
                        k_xd=SquaredExponential(1e-4, [0.02, 0.02]),
                        k_hat=naive[i].kernel,
                        noise_variance=naive[i].noise_variance,
                    )
                    gp = ExactGP(model).fit(A, ep.u[tr, i])
                    mean[:, i], s = gp.predict(S, return_std=True, include_noise=True)
                    var[:, i] = s**2
                rs.append(float(np.mean(smse(ep.u[te], mean))))
                rl.append(float(np.mean(msll(ep.u[te], mean, var, ep.u[tr]))))
            grid_s.append(rs)
            grid_l.append(rl)
        hdr = ["mu_k \\ mu_d", *[f"{d:g}" for d in mu_ds]]
        table(
            f"Fig. 3 ({human}/{preset}, truth k={np.round(ep.diagonal('stiffness'), 1)} "
            f"(k_xy {ep.stiffness[0, 1]:.1f}), d={np.round(ep.diagonal('damping'), 1)}): "
            f"SMSE of the impedance GP; naive GP SMSE = {s_naive:.4f}",
            hdr,
            [[f"{k:g}", *map(lambda v: f"{v:.4f}", r)] for k, r in zip(mu_ks, grid_s, strict=True)],
        )
        table(
            f"Fig. 3 ({human}/{preset}): MSLL of the impedance GP; naive GP MSLL = {l_naive:.3f}",
            hdr,
            [[f"{k:g}", *map(f3, r)] for k, r in zip(mu_ks, grid_l, strict=True)],
        )


# --------------------------------------------------------------------------- 2. Table II
def table2(episodes: dict, stride: int) -> dict:
    """Runs (A) and (B) for both models; returns per-(human, preset) intention scores."""
    rows, intention = [], {}
    for (human, preset), ep in episodes.items():
        idx = np.arange(0, ep.t.size, stride)
        rep1 = idx[ep.phase[idx] < 1.0]
        later = idx[ep.phase[idx] >= 1.0]
        res = {}
        coupled = bool(np.any(ep.stiffness[0, 1] != 0))
        variants = {"impedance": ("impedance", priors(ep)), "naive": ("naive", {})}
        if coupled:  # the paper's diagonal model with the truth's diagonals, for comparison
            variants["impedance-diag"] = ("impedance", priors(ep, coupled=False))
        for name, (model, kw) in variants.items():
            est = IntentionEstimator(model=model, **kw)
            if model == "naive":  # hyperparameters from the first repetition (paper)
                est.fit(ep.x[rep1], ep.v[rep1], ep.a[rep1], ep.u[rep1], optimize=True)
            # (A) online: predict each sample, then absorb it; x̂_d after absorbing it
            est.reset()
            fm = np.empty((idx.size, 2))
            fv = np.empty((idx.size, 2))
            dm = np.empty((idx.size, 2))
            dv = np.empty((idx.size, 2))
            for j, k in enumerate(idx):
                m, v = est.predict_force(ep.x[k], ep.v[k], ep.a[k], include_noise=True)
                fm[j], fv[j] = m[0], v[0]
                est.update(ep.x[k], ep.v[k], ep.a[k], ep.u[k])
                if est.has_intention:
                    m, v = est.predict_desired(ep.x[k], ep.v[k])
                    dm[j], dv[j] = m[0], v[0]
            res[name, "A"] = (
                float(np.mean(smse(ep.u[idx], fm))),
                float(np.mean(msll(ep.u[idx], fm, fv, ep.u[rep1]))),
            )
            if est.has_intention:
                intention[human, preset, name, "A"] = xd_scores(dm, dv, ep, idx)
            # (B) first repetition only
            est.fit(ep.x[rep1], ep.v[rep1], ep.a[rep1], ep.u[rep1])
            fm, fv = est.predict_force(ep.x[later], ep.v[later], ep.a[later], include_noise=True)
            res[name, "B"] = (
                float(np.mean(smse(ep.u[later], fm))),
                float(np.mean(msll(ep.u[later], fm, fv, ep.u[rep1]))),
            )
            if est.has_intention:
                dm, dv = est.predict_desired(ep.x[later], ep.v[later])
                intention[human, preset, name, "B"] = xd_scores(dm, dv, ep, later)
                intention[human, preset, name, "est"] = (est, later)
        for cond in ("A", "B"):
            si, li = res["impedance", cond]
            sn, ln = res["naive", cond]
            sdiag = res.get(("impedance-diag", cond), (float("nan"),))[0]
            rows.append(
                [
                    f"{human}/{preset}",
                    cond,
                    f"{si:.4f}",
                    f"{sn:.4f}",
                    f3(li),
                    f3(ln),
                    "yes" if si <= sn else "NO",
                    f"{sdiag:.4f}" if coupled else "",
                ]
            )
    table(
        f"Table II: local sparse GPs, theta = [x, xdot], flower path x 10, samples every "
        f"{stride} ms (paper: impedance 0.08/0.10, naive 0.11/0.13); impedance priors = truth "
        "matrices x (1.2, 0.8, 1.2); SMSE imp diag: the paper's diagonal model (truth diagonals)",
        [
            "human",
            "cond",
            "SMSE imp",
            "SMSE naive",
            "MSLL imp",
            "MSLL naive",
            "imp<=naive",
            "SMSE imp diag",
        ],
        rows,
    )
    return intention


# --------------------------------------------------------------------------- 3. transfer
def transfer(pairs: dict, quick: bool) -> None:
    rows = []
    n_train = 800 if quick else 1200
    for (human, preset), (ep6, ep4) in pairs.items():
        n = ep6.t.size
        tr = np.unique(np.linspace(0, n - 1, n_train).round().astype(int))
        te = np.arange(0, ep4.t.size, 7)
        rep1 = tr[ep6.phase[tr] < 1.0]
        out = {}
        configs = {
            "impedance theta=t (exact)": dict(theta="time", sparse=False, **priors(ep6)),
            "impedance theta=[x,xdot] (sparse)": dict(**priors(ep6)),
            "naive (exact)": dict(model="naive", sparse=False),
        }
        for name, kw in configs.items():
            est = IntentionEstimator(max_points=n_train, **kw)
            if est.model == "naive":  # hyperparameters from the first repetition (paper)
                est.fit(ep6.x[rep1], ep6.v[rep1], ep6.a[rep1], ep6.u[rep1], optimize=True)
            sl = np.arange(0, n, 10) if est.sparse else tr
            est.fit(ep6.x[sl], ep6.v[sl], ep6.a[sl], ep6.u[sl], t=ep6.t[sl])  # keeps hypers
            fm, fv = est.predict_force(
                ep4.x[te], ep4.v[te], ep4.a[te], include_noise=True, t=ep4.t[te]
            )
            s = float(np.mean(smse(ep4.u[te], fm)))
            ll = float(np.mean(msll(ep4.u[te], fm, fv, ep6.u[sl])))
            ratio = cover = float("nan")
            if est.has_intention:
                dm, dv = est.predict_desired(ep4.x[te], ep4.v[te], t=ep4.t[te])
                r, triv, cover = xd_scores(dm, dv, ep4, te)
                ratio = r / triv
            out[name] = s
            rows.append([f"{human}/{preset}", name, f"{s:.4f}", f3(ll), f3(ratio), f3(cover)])
        best = out["impedance theta=t (exact)"]
        rows.append(
            [
                f"{human}/{preset}",
                "-> theta=t SMSE / naive SMSE",
                f3(best / out["naive (exact)"]),
                "",
                "",
                "",
            ]
        )
    table(
        "Transfer: trained on D_r = 6 Ns/m, tested on D_r = 4 Ns/m (same human), paper path "
        "x 3 (target: impedance SMSE <= 0.6 x naive)",
        ["human", "model", "SMSE", "MSLL", "xd RMSE/trivial", "2sigma cov"],
        rows,
    )


# --------------------------------------------------------------------------- 4. intention
def intention_table(intention: dict, episodes: dict, stride: int, quick: bool) -> None:
    rows = []
    keys = sorted({k[:3] for k in intention}, key=lambda k: (list(episodes).index(k[:2]), k[2]))
    for human, preset, name in keys:
        for cond in ("A", "B"):
            r, triv, cov = intention[human, preset, name, cond]
            target = 0.5 if human == "impedance" else 2 / 3
            met = "yes" if (r / triv <= target and cov >= 0.8) else "NO"
            label = "given diag" if name == "impedance-diag" else "given"
            rows.append(
                [
                    f"{human}/{preset}",
                    f"{label} ({cond})",
                    f"{1e3 * r:.3f}",
                    f"{1e3 * triv:.3f}",
                    f3(r / triv),
                    f3(cov),
                    f"<= {target:.2f}: {met}" if preset == "low" else "",
                ]
            )
    # learned priors: fit(optimize=True) on the first repetition from the paper's defaults, with
    # the default log-normal hyperprior (MAP-II) and without it (pure ML), next to no learning
    learned_rows = []
    for (human, preset), ep in episodes.items():
        if quick and preset == "high":
            continue
        idx = np.arange(0, ep.t.size, stride)
        rep1, later = idx[ep.phase[idx] < 1.0], idx[ep.phase[idx] >= 1.0]
        variants = (
            ("start, not learned (B)", None, False),
            ("learned ML (B)", None, True),
            (f"learned MAP-II {DEFAULT_HYPERPRIOR_STD:g} (B)", DEFAULT_HYPERPRIOR_STD, True),
        )
        for label, std, optimize in variants:
            est = IntentionEstimator(
                optimize_points=150 if quick else 400, n_restarts=0 if quick else 1,
                hyperprior_std=std,
            )  # fmt: skip
            t0 = time.perf_counter()
            est.fit(ep.x[rep1], ep.v[rep1], ep.a[rep1], ep.u[rep1], optimize=optimize)
            dt = time.perf_counter() - t0
            dm, dv = est.predict_desired(ep.x[later], ep.v[later])
            r, triv, cov = xd_scores(dm, dv, ep, later)
            rows.append(
                [
                    f"{human}/{preset}",
                    label,
                    f"{1e3 * r:.3f}",
                    f"{1e3 * triv:.3f}",
                    f3(r / triv),
                    f3(cov),
                    "",
                ]
            )
            if not optimize:
                continue
            p = est.parameters()
            learned_rows.append(
                [
                    f"{human}/{preset}",
                    "ML" if std is None else "MAP-II",
                    " / ".join(f"{q.mu_m:.2f}" for q in p)
                    + f"  ({' / '.join(f'{v:.2f}' for v in ep.diagonal('mass'))})",
                    " / ".join(f"{q.mu_d:.1f}" for q in p)
                    + f"  ({' / '.join(f'{v:.1f}' for v in ep.diagonal('damping'))})",
                    " / ".join(f"{q.mu_k:.0f}" for q in p)
                    + f"  ({' / '.join(f'{v:.0f}' for v in ep.diagonal('stiffness'))})",
                    " / ".join(f"{q.noise_variance:.2e}" for q in p),
                    " / ".join(
                        "(" + ", ".join(f"{v:.3f}" for v in q.length_scale) + ")" for q in p
                    ),
                    f"{dt:.1f}",
                ]
            )
    table(
        "Intention: RMSE of E[x_d] vs the true x_d (mm) next to the trivial x_hat_d = x; "
        "given priors = truth (2, 2) matrices x (1.2, 0.8, 1.2) for (mu_m, mu_d, mu_k) (the "
        "model runs in the principal axes of mu_k), given diag = the truth's diagonals only "
        "(info['human_*'], the paper's diagonal model); "
        "(A) online, (B) first repetition only, scored on repetitions 2-10",
        ["human", "priors", "RMSE", "trivial", "ratio", "2sigma cov", "target (low)"],
        rows,
    )
    table(
        "Learned priors (fit(optimize=True) on the first repetition, start mu = 3 / 15 / 300; the "
        "k_xd variance stays fixed at its default (0.8 N / 300 N/m)^2, since the likelihood only "
        "sees mu * sigma_xd, so the absolute mu's are set by that assumption (ML) or by the "
        f"hyperprior (MAP-II: log-normal, std {DEFAULT_HYPERPRIOR_STD:g} on log mu_m, mu_d, mu_k "
        "and the k_xd length scales, centred at the start)); the learned model is diagonal, "
        "truth diagonals in parentheses, x / y",
        [
            "human",
            "fit",
            "mu_m kg",
            "mu_d Ns/m",
            "mu_k N/m",
            "noise N^2",
            "k_xd length scales",
            "fit s",
        ],
        learned_rows,
    )


# --------------------------------------------------------------------------- Fig. 4
def fig4(ep: Episode, est: IntentionEstimator, idx: np.ndarray, path: Path) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sel = idx[:: max(1, idx.size // 300)]
    dm, _ = est.predict_desired(ep.x[sel], ep.v[sel])
    fig, ax = plt.subplots(figsize=(6, 6))
    ax.plot(ep.x[idx, 0], ep.x[idx, 1], color="0.7", lw=0.8, label="handle x")
    scale = 5.0
    ax.quiver(
        ep.x[sel, 0],
        ep.x[sel, 1],
        dm[:, 0] - ep.x[sel, 0],
        dm[:, 1] - ep.x[sel, 1],
        angles="xy",
        scale_units="xy",
        scale=1 / scale,
        color="tab:green",
        width=0.003,
        label=f"estimated x_d - x (x{scale:g})",
    )
    ax.quiver(
        ep.x[sel, 0],
        ep.x[sel, 1],
        ep.xd[sel, 0] - ep.x[sel, 0],
        ep.xd[sel, 1] - ep.x[sel, 1],
        angles="xy",
        scale_units="xy",
        scale=1 / scale,
        color="tab:red",
        width=0.002,
        alpha=0.6,
        label=f"true x_d - x (x{scale:g})",
    )
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("Desired trajectory reconstruction x_d(x, xdot) - x (cf. Fig. 4)")
    ax.legend(loc="upper right", fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return str(path)


# --------------------------------------------------------------------------- 5. speed
def per_sample_time(ep: Episode, est: IntentionEstimator) -> tuple[list, list]:
    """Wall and CPU seconds per update + predict_desired, per block of 200 samples."""
    n = min(4000, ep.t.size)
    X, V, A, U = ep.x[:n], ep.v[:n], ep.a[:n], ep.u[:n]
    for k in range(200):  # warm-up
        est.update(X[k], V[k], A[k], U[k])
        est.predict_desired(X[k], V[k])
    wall, cpu = [], []
    for block in range(200, n, 200):
        w0, c0 = time.perf_counter(), time.process_time()
        for k in range(block, min(block + 200, n)):
            est.update(X[k], V[k], A[k], U[k])
            est.predict_desired(X[k], V[k])
        m = min(block + 200, n) - block
        wall.append((time.perf_counter() - w0) / m)
        cpu.append((time.process_time() - c0) / m)
    return wall, cpu


def speed(ep: Episode, ep_coupled: Episode) -> None:
    rows = []
    for label, e in (("diagonal mu", ep), ("coupled mu_k (rotated)", ep_coupled)):
        est = IntentionEstimator(**priors(e, factors={"mu_m": 1.0, "mu_d": 1.0, "mu_k": 1.0}))
        wall, cpu = per_sample_time(e, est)
        rows += [
            [
                f"sparse 5x5x81, {label}: update + predict_desired (median of 200-sample blocks)",
                f"{1e3 * np.median(wall):.3f}",
                f"{1e3 * np.median(cpu):.3f}",
                "0.200",
                "yes" if np.median(cpu) <= 2e-4 else "NO",
            ],
            ["   (best block)", f"{1e3 * np.min(wall):.3f}", f"{1e3 * np.min(cpu):.3f}", "-", "-"],
        ]
        if label == "diagonal mu":
            n = min(4000, ep.t.size)
            n_used = np.mean(
                [
                    np.count_nonzero(
                        est.sparse_groups[0][1].weights(
                            np.hstack([ep.x[k : k + 1], ep.v[k : k + 1]])
                        )
                    )
                    for k in range(0, n, 50)
                ]
            )
            rows.append(["   mean local models touched per sample", f"{n_used:.2f}", "", "-", "-"])
    for n_ex in (500, 1000, 2000):
        idx = np.unique(np.linspace(0, ep.t.size - 1, n_ex).round().astype(int))
        ex = IntentionEstimator(
            sparse=False,
            max_points=n_ex,
            **priors(ep, factors={"mu_m": 1.0, "mu_d": 1.0, "mu_k": 1.0}),
        )
        w0, c0 = time.perf_counter(), time.process_time()
        ex.fit(ep.x[idx], ep.v[idx], ep.a[idx], ep.u[idx])
        ex.predict_desired(ep.x[-1], ep.v[-1])
        rows.append(
            [
                f"exact GP refit + predict_desired, n = {n_ex} (no budget: offline use)",
                f"{1e3 * (time.perf_counter() - w0):.1f}",
                f"{1e3 * (time.process_time() - c0):.1f}",
                "-",
                "-",
            ]
        )
    idx = np.unique(np.linspace(0, ep.t.size - 1, 1000).round().astype(int))
    learn = IntentionEstimator()  # default learning settings
    c0 = time.process_time()
    learn.fit(ep.x[idx], ep.v[idx], ep.a[idx], ep.u[idx], optimize=True)
    fit_cpu = time.process_time() - c0
    rows.append(
        [
            f"fit(optimize=True) on 1,000 samples, defaults ({learn.optimize_points} points, "
            f"{learn.n_restarts} restarts), s",
            "",
            f"{fit_cpu:.1f}",
            "10 s",
            "yes" if fit_cpu <= 10.0 else "NO",
        ]
    )
    for label, kw in (
        ("raw AdmittanceHandle", None),
        ("HumanIntention stride 10", 10),
        ("HumanIntention stride 1 (1 kHz)", 1),
    ):
        env = AdmittanceHandleEnv()
        if kw is not None:
            env = HumanIntention(env, stride=kw)
        env.reset(seed=0)
        steps = 300 if kw == 1 else 1000
        a = np.zeros(2, dtype=np.float32)
        w0, c0 = time.perf_counter(), time.process_time()
        for _ in range(steps):
            env.step(a)
        cpu_rate = steps / (time.process_time() - c0)
        rows.append(
            [
                f"{label}: steps/s",
                f"{steps / (time.perf_counter() - w0):.0f}",
                f"{cpu_rate:.0f}",
                "100 (real time)",
                "yes" if cpu_rate >= 100 else "NO",
            ]
        )
    table(
        "Speed (one BLAS thread; wall and CPU time, ms unless steps/s)",
        ["measurement", "wall", "cpu", "budget", "met"],
        rows,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="out/impedance_gp", help="directory for the PNG")
    parser.add_argument("--stride", type=int, default=10, help="ms between used samples")
    parser.add_argument(
        "--quick",
        action="store_true",
        help="low presets only, 3 flower repetitions, smaller grids and fits (<= 3 min)",
    )
    args = parser.parse_args()
    t_all = time.perf_counter()

    t0 = time.perf_counter()
    humans = tuple(h for h in HUMANS if h[1] == "low") if args.quick else HUMANS
    paper = {h: run_episode(*h, "paper", 3) for h in humans}
    flower = {h: run_episode(*h, "flower", 3 if args.quick else 10) for h in humans}
    d4 = {h: run_episode(*h, "paper", 3, robot_damping=4.0) for h in humans}
    print(f"simulated {len(humans) * 3} episodes in {time.perf_counter() - t0:.1f} s")

    t0 = time.perf_counter()
    fig3(paper, args.quick)
    print(f"[Fig. 3: {time.perf_counter() - t0:.1f} s]")
    t0 = time.perf_counter()
    intention = table2(flower, args.stride)
    print(f"[Table II: {time.perf_counter() - t0:.1f} s]")
    t0 = time.perf_counter()
    transfer({h: (paper[h], d4[h]) for h in humans}, args.quick)
    print(f"[transfer: {time.perf_counter() - t0:.1f} s]")
    t0 = time.perf_counter()
    intention_table(intention, flower, args.stride, args.quick)
    est, later = intention["impedance", "low", "impedance", "est"]
    png = fig4(flower["impedance", "low"], est, later, Path(args.out) / "fig4_intention.png")
    print(f"[intention: {time.perf_counter() - t0:.1f} s; Fig. 4-like plot: {png}]")
    t0 = time.perf_counter()
    speed(flower["impedance", "low"], flower["two_link", "low"])
    print(f"[speed: {time.perf_counter() - t0:.1f} s]")
    print(f"\ntotal runtime {time.perf_counter() - t_all:.1f} s")


if __name__ == "__main__":
    main()
