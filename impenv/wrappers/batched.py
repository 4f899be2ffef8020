"""Batched estimator wrappers for :class:`~impenv.envs.batched_handle.BatchedAdmittanceHandleEnv`.

:class:`BatchedHumanIntention` is :class:`~impenv.wrappers.human_intention.HumanIntention` for a
vector env: sub-env ``i``'s observation gains the same features, to float rounding, as a single
env wrapped in ``HumanIntention`` with the same arguments. It reads the batched sensor contract
(``info["sensor"]``, a :class:`~impenv.contracts.RecordBatch`).

Two engines give the features:

- ``"batched"``: the N local sparse online GPs of the paper's configuration (impedance model,
  θ = state, sparse, given impedance without uncertainty, no split excitation, no k_îint term:
  the configuration whose closed-form rows the model offers) stacked and updated together,
  :class:`BatchedLocalSparseGP`: one set of array operations per sample round for all
  sub-envs instead of N Python loops. With ``calibrate`` (the estimator's default) the x_d
  variance carries each sub-env's model-error scale ρ, :class:`BatchedModelErrorScale`, fed
  the copies' innovations.
- ``"loop"``: N single-env ``HumanIntention`` consumers, one per sub-env (every other
  configuration: naive model, θ = position / time, exact GP, identification, …, and a
  pre-fitted calibrated estimator that keeps learning without reset: its ρ continues a
  batch-means history the estimator does not expose).

``engine="auto"`` (default) takes ``"batched"`` wherever it applies.
"""

from __future__ import annotations

import copy
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv, VectorWrapper
from gymnasium.vector.utils import batch_space
from scipy.linalg.blas import dger

from impenv.contracts import RecordBatch, observation_layout
from impenv.estimators.gp.calibration import LongRunVariance
from impenv.estimators.gp.estimator import IntentionEstimator
from impenv.estimators.gp.sparse import projected_variance
from impenv.estimators.gp.stream import RHO_REFRESH
from impenv.wrappers.human_intention import HumanIntention

__all__ = ["ENGINES", "BatchedHumanIntention", "BatchedLocalSparseGP", "BatchedModelErrorScale"]

ENGINES = ("auto", "batched", "loop")


class BatchedLocalSparseGP:
    """N independent copies of one :class:`~impenv.estimators.gp.sparse.LocalSparseGP`
    (same models, grid and K_UU; own α, C per copy), updated and queried together.

    Pure numpy. Built from a template whose covariance model offers closed-form rows
    (``models[0].row_evaluator()``, the state-θ impedance kernel, without k_îint); the
    per-sample math is the template's (KRLS-T rank-one update, weighted local averaging),
    batched over copies: state ``alpha`` (N, L, B, P), ``C`` (N, L, B, B).
    """

    def __init__(self, template: Any, n: int, weight_lengthscale: float) -> None:
        ev = _row_evaluator(template)
        if ev is None or ev.k_hat is not None:
            raise ValueError("BatchedLocalSparseGP needs closed-form rows without k_hat")
        self.n = int(n)
        self.dim = int(ev.dim)
        self.mu = tuple(float(v) for v in ev.mu)  # (μ_k, μ_d, μ_m)
        self.var = float(ev.var)  # prior variance of x_d, m²
        self.w = np.asarray(ev.w, dtype=float)  # SE weights on θ = [x, ẋ]
        self.centres = np.asarray(template.centres, dtype=float)
        self.inducing = np.asarray(template.inducing, dtype=float)
        self.weight_columns = np.asarray(template.weight_columns)
        p = self.centres.shape[1]
        lw = np.broadcast_to(np.asarray(weight_lengthscale, dtype=float), (p,))
        self.inv_lw = 1.0 / lw
        self.threshold = float(template.threshold)
        self.forgetting = float(template.forgetting)
        self.noise_var = float(template.noise_var)
        #: the template's x_d variance rule (``desired_variance="projected"``: inducing-span
        #: variances and the local models combined as a mixture)
        self.projected = bool(getattr(template, "projected", False))
        self.axes = np.array([int(m.axis) for m in template.models])
        self._template = template
        L, B = self.inducing.shape[:2]
        # K_UU⁻¹ per local model (L, B, B), shared by the copies; filled lazily like the
        # template's, the first time a model absorbs data (the template's own factorisation)
        self.Q = np.zeros((L, B, B))
        self._ready = np.zeros(L, dtype=bool)
        self.beta = ev.beta(self.inducing)  # (L, B)
        P = len(template.models)
        self.alpha = np.zeros((self.n, L, B, P))
        self.C = np.zeros((self.n, L, B, B))
        self._post: tuple | None = None  # products of the last update (see update)

    def reset(self, envs: np.ndarray | None = None) -> None:
        """Back to the prior (all copies, or copies ``envs``)."""
        if envs is None:
            self.alpha[...] = 0.0
            self.C[...] = 0.0
        else:
            self.alpha[envs] = 0.0
            self.C[envs] = 0.0
        self._post = None

    def load(self, template: Any) -> None:
        """Every copy takes the template's current state (a pre-fitted estimator)."""
        self.alpha[...] = template.alpha
        self.C[...] = template.C
        self._post = None

    def _prepare(self, models: np.ndarray) -> None:
        """K_UU⁻¹ of the local models ``models`` that do not have it yet."""
        todo = np.unique(models)
        todo = todo[~self._ready[todo]]
        if todo.size:
            self.Q[todo] = self._template.kuu_inverse(todo)
            self._ready[todo] = True

    def _touched(self, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(row, model, normalised weight) of every used (sample, local model) pair."""
        d = (self.centres[None] - Z[:, None, self.weight_columns]) * self.inv_lw
        logw = -0.5 * np.sum(d * d, axis=2)
        w = np.exp(logw - logw.max(axis=1, keepdims=True))
        rows, models = np.nonzero(w >= self.threshold)
        return rows, models, w[rows, models]

    def _rows(self, models: np.ndarray, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Kernel rows k (M, B), prior variances k(z, z) (M,), x_d cross rows (M, B) of
        sample Z[m] against local model models[m] (the evaluator's closed form, batched)."""
        D = self.dim
        w, wp = self.w, self.w[:D]
        U = self.inducing[models]
        r = U[..., : 2 * D] - Z[:, None, : 2 * D]
        f = self.var * np.exp(-(r * r) @ w)
        a = U[..., D : 2 * D]
        b = Z[:, D : 2 * D]
        rp = r[..., :D] * wp
        al = -2.0 * (a * rp).sum(2)
        alp = 2.0 * np.einsum("mbd,md->mb", rp, b)
        be = self.beta[models]
        bb = (b * b) @ wp
        bep = (-2.0 * bb)[:, None]
        ga = 2.0 * np.einsum("mbd,md->mb", a, wp * b)
        mk, md, mm = self.mu
        cross = mk + md * al + mm * (al * al + be)
        other = mk + md * alp + mm * (alp * alp + bep)
        k = cross * other + ga * (
            md * md + mm * (2.0 * md * (al + alp) + mm * (4.0 * al * alp + 2.0 * ga))
        )
        bw = 2.0 * bb
        kzz = self.var * (
            mk * mk + md * md * bw + mm * mk * (-2.0 * bw) + mm * mm * (bw * bw + 2.0 * bw * bw)
        )
        return f * k, kzz, f * cross

    def _times_c(self, e: np.ndarray, models: np.ndarray, kc: np.ndarray) -> np.ndarray:
        """C[e_m, l_m] @ kc[m] for every pair (M, B, r), without copying the C blocks."""
        out = np.empty_like(kc)
        C = self.C
        for m in range(e.size):
            np.matmul(C[e[m], models[m]], kc[m], out=out[m])
        return out

    def _times_q(self, models: np.ndarray, k: np.ndarray) -> np.ndarray:
        """Q[l_m] @ k[m] (M, B), one product per distinct local model (Q is symmetric)."""
        out = np.empty_like(k)
        for l_ in np.unique(models):
            sel = np.flatnonzero(models == l_)
            out[sel] = k[sel] @ self.Q[l_]
        return out

    def update(self, envs: np.ndarray, Z: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """One observation per listed copy: rows ``Z`` (n, D) = [x, ẋ] (model frame), forces
        ``Y`` (n, P) N; ``envs`` (n,) distinct copy indices. O(B²) per used local model.

        Returns the standardised one-step-ahead innovations (n, P) of the observations,
        ``(y − E[y | past]) / sd[y | past]`` of each one's nearest local model (weight 1), as
        the template's ``pop_innovations``."""
        self._post = None
        P = self.alpha.shape[-1]
        if envs.size == 0:
            return np.empty((0, P))
        rows, models, wn = self._touched(Z)
        self._prepare(models)
        e = envs[rows]
        k, kzz, c = self._rows(models, Z[rows])
        lam = self.forgetting
        if lam < 1.0:
            for m in range(e.size):
                self.C[e[m], models[m]] *= lam
            self.alpha[e, models] *= np.sqrt(lam)
        kc = np.stack([k, c], axis=-1)  # (M, B, 2)
        ckc = self._times_c(e, models, kc)  # [C k, C c] before the update
        ck = ckc[:, :, 0]
        v = self._times_q(models, k) - ck
        s = self.noise_var + np.maximum(kzz - np.einsum("mi,mi->m", k, ck), 0.0)
        al = self.alpha[e, models]
        resid = Y[rows] - np.einsum("mi,mip->mp", k, al)  # y − E[y | past] of each model
        near = np.flatnonzero(wn == 1.0)  # (row-major pairs: the first per row, as the template)
        near = near[np.r_[True, rows[near][1:] != rows[near][:-1]]]
        innov = np.full((envs.size, P), np.nan)
        innov[rows[near]] = resid[near] / np.sqrt(s[near])[:, None]
        r = resid / s[:, None]
        al += v[:, :, None] * r[:, None, :]
        self.alpha[e, models] = al
        C = self.C
        for m in range(e.size):  # C ← C + v vᵀ / s, in place
            dger(1.0 / s[m], v[m], v[m], a=C[e[m], models[m]].T, overwrite_a=1)
        # the updated products at the same input, for a prediction there (kept until the
        # next update or reset): C' [k c] = C [k c] + v (vᵀ [k c]) / s
        vkc = np.einsum("mi,mir->mr", v, kc) / s[:, None]
        ckc_new = ckc + v[:, :, None] * vkc[:, None, :]
        self._post = (envs, Z.copy(), rows, models, wn, kzz, k, c, ckc_new, al)
        return innov

    def predict(
        self, envs: np.ndarray, Z: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Posteriors of copies ``envs`` (n,) at one row each ``Z`` (n, D): force mean (n, P)
        N, variance (n,) N², x_d mean (n, P) m, variance (n,) m² (the template's ``predict``
        and ``predict_desired``)."""
        n, P = Z.shape[0], self.alpha.shape[-1]
        parts = []
        todo = np.ones(n, dtype=bool)
        post = self._post
        if post is not None:
            p_envs, p_Z, p_rows, p_models, wn, kzz, k, c, ckc, al = post
            pos = np.full(self.n, -1)
            pos[envs] = np.arange(n)
            where = pos[p_envs]  # update row -> query row
            same = (where >= 0) & np.all(p_Z == Z[np.maximum(where, 0)], axis=1)
            if same.any():
                keep = same[p_rows]
                parts.append(
                    (where[p_rows[keep]], p_models[keep], wn[keep], kzz[keep], k[keep], c[keep],
                     ckc[keep], al[keep])
                )  # fmt: skip
                todo[where[same]] = False
        if todo.any():
            q_rows = np.flatnonzero(todo)
            rows, models, wn = self._touched(Z[q_rows])
            e = envs[q_rows][rows]
            k, kzz, c = self._rows(models, Z[q_rows][rows])
            kc = np.stack([k, c], axis=-1)
            parts.append(
                (q_rows[rows], models, wn, kzz, k, c, self._times_c(e, models, kc),
                 self.alpha[e, models])
            )  # fmt: skip
        out = np.zeros((n, 2 * P + 3))
        wsum = np.zeros(n)
        kzz_z = np.zeros(n)
        for rows, models, wn, kzz, k, c, ckc, al in parts:
            quad_k = np.einsum("mi,mi->m", k, ckc[:, :, 0])
            quad_c = np.einsum("mi,mi->m", c, ckc[:, :, 1])
            x_l = np.einsum("mi,mip->mp", c, al)  # each local model's x_d − prior mean
            if self.projected:
                self._prepare(models)  # Q of models without data
                top = np.einsum("mi,mi->m", c, self._times_q(models, c))  # cᵀ Q c
                x_v = projected_variance(top, quad_c, self.var)
                second = np.mean(x_l * x_l, axis=1)
            else:
                x_v, second = self.var - quad_c, np.zeros(rows.size)
            contrib = np.concatenate(
                [
                    wn[:, None] * np.einsum("mi,mip->mp", k, al),
                    (wn * (kzz - quad_k))[:, None],
                    wn[:, None] * x_l,
                    (wn * x_v)[:, None],
                    (wn * second)[:, None],
                ],
                axis=1,
            )
            np.add.at(out, rows, contrib)
            np.add.at(wsum, rows, wn)
            kzz_z[rows] = kzz  # k(z, z) depends on z only
        out /= wsum[:, None]
        f_var = np.maximum(out[:, P], 1e-12 * np.maximum(kzz_z, 1e-300))
        x_dev = out[:, P + 1 : 2 * P + 1]
        x_mean = Z[:, self.axes] + x_dev
        x_var = out[:, 2 * P + 1]
        if self.projected:  # + the spread of the local means (the template's mixture)
            x_var = x_var + np.maximum(out[:, 2 * P + 2] - np.mean(x_dev * x_dev, axis=1), 0.0)
        x_var = np.maximum(x_var, 1e-12 * max(self.var, 1e-300))
        return out[:, :P], f_var, x_mean, x_var


class BatchedModelErrorScale:
    """N copies of the estimator's model-error scale ρ (``model_error_scale``), kept together.

    Per copy: the batch-means long-run variance of its standardised innovations
    (:class:`~impenv.estimators.gp.calibration.LongRunVariance`: block lengths ``horizons``,
    ``prior_blocks`` prior blocks at 1, non-finite rows ignored) and the estimator's lazy
    refresh: ρ is re-read from the accumulated blocks on the first query after a reset and
    whenever at least ``refresh`` innovations arrived since the last read. Innovations are
    accumulated into running block sums as they arrive (the same blocks as the estimator's
    deferred batches, so the same ρ to rounding).
    """

    def __init__(
        self, n: int, dim: int, horizons: tuple[int, ...], prior_blocks: float, refresh: int
    ) -> None:
        self.n, self.dim = int(n), int(dim)
        self.horizons = np.asarray(horizons, dtype=np.int64)
        self.prior_blocks = float(prior_blocks)
        self.refresh = int(refresh)
        nh = self.horizons.size
        self._part = np.zeros((self.n, nh, self.dim))  # sums of the open block per horizon
        self._part_n = np.zeros((self.n, nh), dtype=np.int64)
        self._ss = np.zeros((self.n, nh, self.dim))  # Σ_b S_b² / h
        self._nb = np.zeros((self.n, nh))  # closed blocks
        self._pending = np.zeros(self.n, dtype=np.int64)
        self._rho = np.ones((self.n, self.dim))
        self._valid = np.zeros(self.n, dtype=bool)

    def reset(self, envs: np.ndarray | None = None) -> None:
        """Forget every innovation (all copies, or copies ``envs``)."""
        sel = slice(None) if envs is None else envs
        for a in (self._part, self._part_n, self._ss, self._nb, self._pending):
            a[sel] = 0
        self._rho[sel] = 1.0
        self._valid[sel] = False

    def load(self, rho: np.ndarray) -> None:
        """Every copy takes the scale ``rho`` (dim,) as read (a pre-fitted, frozen estimator)."""
        self._rho[...] = rho
        self._valid[...] = True

    def add(self, envs: np.ndarray, z: np.ndarray) -> None:
        """One innovation row ``z`` (n, dim) per listed copy ``envs`` (n,) (distinct)."""
        self._pending[envs] += 1
        ok = np.all(np.isfinite(z), axis=1)
        envs, z = envs[ok], z[ok]
        if envs.size == 0:
            return
        part = self._part[envs] + z[:, None, :]
        count = self._part_n[envs] + 1
        full = count == self.horizons[None, :]
        if full.any():
            e, k = np.nonzero(full)
            S = part[e, k]
            self._ss[envs[e], k] += S * S / self.horizons[k, None]
            self._nb[envs[e], k] += 1.0
            part[e, k] = 0.0
            count[e, k] = 0
        self._part[envs] = part
        self._part_n[envs] = count

    def scale(self, envs: np.ndarray) -> np.ndarray:
        """ρ (n, dim) of copies ``envs`` (n,), refreshed where the estimator would be."""
        todo = envs[~self._valid[envs] | (self._pending[envs] >= self.refresh)]
        if todo.size:
            n0 = self.prior_blocks
            ratio = (n0 + self._ss[todo]) / (n0 + self._nb[todo][:, :, None])
            self._rho[todo] = ratio.max(axis=1)
            self._pending[todo] = 0
            self._valid[todo] = True
        return self._rho[envs]


class _SingleSpaces(gym.Env):
    """A spaces-only stand-in for one sub-env (constructs the per-sub-env wrappers)."""

    def __init__(self, venv: VectorEnv) -> None:
        self.observation_space = venv.single_observation_space
        self.action_space = venv.single_action_space
        self.observation_layout = observation_layout(venv, venv.single_observation_space.shape[0])


def _fast_groups(est: IntentionEstimator) -> list | None:
    """The estimator's sparse GP groups if the batched engine applies, else None."""
    if not (
        est.model == "impedance"
        and est.theta == "state"
        and est.sparse
        and getattr(est, "impedance", "given") == "given"
        and not getattr(est, "split_excitation", False)
        and not np.any(np.asarray(getattr(est, "impedance_rel_var", 0.0)) > 0)
    ):
        return None
    if getattr(est, "calibrate", False) and _calibration(est) is None:
        return None
    groups = est.sparse_groups
    if not groups:
        return None
    for _, sp in groups:
        ev = _row_evaluator(sp)
        if ev is None or ev.k_hat is not None:
            return None
    return groups


def _calibration(est: IntentionEstimator) -> tuple[tuple[int, ...], float] | None:
    """Block lengths and prior blocks of the estimator's model-error scale, None if unknown."""
    cal = est.model_error_estimator
    if not isinstance(cal, LongRunVariance):
        return None
    return tuple(cal.horizons), float(cal.prior_blocks)


def _row_evaluator(sp: Any) -> Any:
    """The closed-form row evaluator of a LocalSparseGP's covariance model, or None."""
    return sp.models[0].row_evaluator()


class BatchedHumanIntention(VectorWrapper):
    """:class:`~impenv.wrappers.human_intention.HumanIntention` for a batched vector env.

    Takes HumanIntention's arguments (``model``, ``update``, ``stride``, ``estimator``,
    ``reset_estimator``, ``until_phase``, ``until_time``, ``max_offset``, ``max_force``,
    ``**estimator_kwargs``) and ``engine`` in :data:`ENGINES` (see the module docstring);
    ``estimator`` (pre-fitted) is copied into every sub-env. Observation: the env's (N, n)
    followed by HumanIntention's ``4·d`` features per sub-env (its class docstring has the
    table); ``single_observation_space`` and ``observation_layout`` are HumanIntention's.
    Follows the env's autoreset mode: a sub-env's estimator is reset (unless
    ``reset_estimator=False``) when its episode restarts; in ``SAME_STEP`` mode
    ``info["final_obs"]`` gets the final features.
    """

    def __init__(
        self,
        env: VectorEnv,
        model: str = "impedance",
        update: str = "online",
        stride: int = 10,
        estimator: IntentionEstimator | None = None,
        reset_estimator: bool = True,
        until_phase: float = 1.0,
        until_time: float | None = None,
        max_offset: float = 0.3,
        max_force: float = 500.0,
        engine: str = "auto",
        **estimator_kwargs: Any,
    ) -> None:
        super().__init__(env)
        if engine not in ENGINES:
            raise ValueError(f"engine must be one of {ENGINES}, got {engine!r}")
        if not isinstance(env.single_observation_space, spaces.Box):
            raise ValueError("BatchedHumanIntention needs a Box single observation space")
        N = env.num_envs

        # the single wrapper validates every argument and defines the features
        def single(est: IntentionEstimator | None) -> HumanIntention:
            return HumanIntention(
                _SingleSpaces(env),
                model=model,
                update=update,
                stride=stride,
                estimator=est,
                reset_estimator=reset_estimator,
                until_phase=until_phase,
                until_time=until_time,
                max_offset=max_offset,
                max_force=max_force,
                **estimator_kwargs,
            )

        proto = single(estimator)
        self.single_observation_space = proto.observation_space
        self.observation_space = batch_space(self.single_observation_space, N)
        self.observation_layout = proto.observation_layout
        self.update_mode = proto.update_mode
        self.stride = proto.stride
        self.reset_estimator = proto.reset_estimator
        self.until_phase, self.until_time = proto.until_phase, proto.until_time
        self._low, self._high = proto._low, proto._high
        est = proto.estimator
        self.dim = est.dim
        groups = _fast_groups(est) if engine != "loop" else None
        calibrate = groups is not None and bool(getattr(est, "calibrate", False))
        if calibrate and estimator is not None and proto.update_mode != "frozen":
            if not proto.reset_estimator:
                # ρ of a pre-fitted estimator that keeps learning continues its batch-means
                # history, which the estimator does not expose
                groups = None
        if engine == "batched" and groups is None:
            raise ValueError(
                "engine='batched' needs the local sparse impedance GP with θ = state and a "
                "given, exact impedance (no identification, split excitation or k_îint) and, "
                "with calibrate, a pre-fitted estimator only frozen or reset; use "
                "engine='loop' or 'auto'"
            )
        self.engine = "batched" if groups is not None else "loop"
        if self.engine == "batched":
            self._est = est
            self._rotation = est.rotation if est.rotated else None
            self._gps = [
                (axes, BatchedLocalSparseGP(sp, N, est.weight_lengthscale)) for axes, sp in groups
            ]
            self._scale = None
            if calibrate:
                horizons, prior_blocks = _calibration(est)
                self._scale = BatchedModelErrorScale(
                    N, self.dim, horizons, prior_blocks, RHO_REFRESH
                )
            if estimator is not None:
                for (_, bgp), (_, sp) in zip(self._gps, groups, strict=True):
                    bgp.load(sp)
                if self._scale is not None:
                    self._scale.load(est.model_error_scale)
        else:
            # fresh estimators (a given, pre-fitted one is copied)
            self._single = [proto] + [
                single(None if estimator is None else copy.deepcopy(estimator))
                for _ in range(N - 1)
            ]
        self._count = np.zeros(N, dtype=np.int64)
        self._features = np.zeros((N, 4 * self.dim), dtype=np.float32)
        self._autoreset = np.zeros(N, dtype=bool)

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        mask = None if options is None else options.get("reset_mask")
        obs, info = self.env.reset(seed=seed, options=options)
        envs = np.arange(self.num_envs) if mask is None else np.flatnonzero(mask)
        self._restart(envs)
        self._consume(RecordBatch.of(info), info, envs)
        self._autoreset[envs] = False
        return self._observe(obs), info

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(actions)
        N = self.num_envs
        done = np.logical_or(terminated, truncated)
        mode = self.env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        if mode == AutoresetMode.NEXT_STEP and self._autoreset.any():
            restarted = np.flatnonzero(self._autoreset)
            self._restart(restarted)
        if mode == AutoresetMode.SAME_STEP and "final_info" in info:
            ended = np.asarray(info["_final_info"], dtype=bool)
            last = _merge(RecordBatch.of(info["final_info"]), RecordBatch.of(info), ended)
            self._consume(last, _merge_info(info["final_info"], info, ended), np.arange(N))
            final = np.array(info["final_obs"], dtype=object)
            for i in np.flatnonzero(ended):
                final[i] = np.concatenate(
                    [np.asarray(final[i], dtype=np.float32), self._features[i]]
                )
            info = dict(info)
            info["final_obs"] = final
            idx = np.flatnonzero(ended)
            self._restart(idx)
            self._consume(RecordBatch.of(info), info, idx)
        else:
            self._consume(RecordBatch.of(info), info, np.arange(N))
        self._autoreset = done if mode == AutoresetMode.NEXT_STEP else np.zeros(N, dtype=bool)
        return self._observe(obs), reward, terminated, truncated, info

    def _observe(self, obs: np.ndarray) -> np.ndarray:
        return np.concatenate([np.asarray(obs, dtype=np.float32), self._features], axis=1)

    # ------------------------------------------------------------------ internals
    def _restart(self, envs: np.ndarray) -> None:
        """Sub-envs ``envs`` start a new episode: count from 0, forget (unless kept)."""
        if envs.size == 0:
            return
        self._count[envs] = 0
        if not self.reset_estimator:
            return
        if self.engine == "batched":
            sel = None if envs.size == self.num_envs else envs
            for _, bgp in self._gps:
                bgp.reset(sel)
            if self._scale is not None:
                self._scale.reset(sel)
        else:
            for i in envs:
                self._single[i].estimator.reset()

    def _consume(self, sensor: RecordBatch, info: dict[str, Any], envs: np.ndarray) -> None:
        """Absorb the listed sub-envs' samples and refresh their features."""
        if envs.size == 0:
            return
        if self.engine == "loop":
            for i in envs:
                w = self._single[i]
                w._count = int(self._count[i])
                w._consume(
                    {
                        "sensor": sensor[i],
                        "path_phase": float(info["path_phase"][i]),
                        "path_duration": float(info["path_duration"][i]),
                    }
                )
                self._count[i] = w._count
                self._features[i] = w._features
            return
        d = self.dim
        if sensor.position.shape[2] != d:
            raise ValueError(
                f"info['sensor'] has {sensor.position.shape[2]} axes, the estimator has dim={d}"
            )
        count = sensor.count[envs]
        n_max = sensor.position.shape[1]
        j = np.arange(n_max)[None, :]
        first = (-self._count[envs]) % self.stride
        used = ((j - first[:, None]) % self.stride == 0) & (j < count[:, None])
        self._count[envs] += count
        X = sensor.position[envs]
        V = sensor.velocity[envs] if sensor.velocity is not None else np.zeros_like(X)
        F = sensor.force[envs]
        if self.update_mode == "frozen":
            used[:] = False
        elif self.update_mode == "first_repetition":
            used &= self._before_limit(info, sensor.t[envs], count, envs)
        ok = np.isfinite(X).all(2) & np.isfinite(V).all(2) & np.isfinite(F).all(2)
        used &= ok
        rank = np.cumsum(used, axis=1) - 1
        for r in range(int(used.sum(axis=1).max(initial=0))):
            e_loc, jj = np.nonzero(used & (rank == r))
            self._update(envs[e_loc], X[e_loc, jj], V[e_loc, jj], F[e_loc, jj])
        last = count - 1
        rows = np.arange(envs.size)
        self._features[envs] = self._estimate(envs, X[rows, last], V[rows, last])

    def _before_limit(
        self, info: dict[str, Any], t: np.ndarray, count: np.ndarray, envs: np.ndarray
    ) -> np.ndarray:
        if self.until_time is not None:
            return t < self.until_time
        if "path_phase" not in info or "path_duration" not in info:
            raise ValueError(
                "update='first_repetition' needs info['path_phase'] and info['path_duration'] "
                "or until_time=..."
            )
        t_last = t[np.arange(envs.size), count - 1]
        phase = (
            np.asarray(info["path_phase"], dtype=float)[envs, None]
            - (t_last[:, None] - t) / np.asarray(info["path_duration"], dtype=float)[envs, None]
        )
        return phase < self.until_phase

    def _model_frame(self, a: np.ndarray) -> np.ndarray:
        return a if self._rotation is None else a @ self._rotation.T

    def _update(self, envs: np.ndarray, x: np.ndarray, v: np.ndarray, u: np.ndarray) -> None:
        Z = np.concatenate([self._model_frame(x), self._model_frame(v)], axis=1)
        Y = self._model_frame(u)
        innov = np.empty((envs.size, self.dim))
        for axes, bgp in self._gps:
            innov[:, axes] = bgp.update(envs, Z, Y[:, axes])
        if self._scale is not None:
            self._scale.add(envs, innov)

    def _estimate(self, envs: np.ndarray, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        n, d = x.shape
        ok = np.isfinite(x).all(1) & np.isfinite(v).all(1)
        xs, vs = np.where(ok[:, None], x, 0.0), np.where(ok[:, None], v, 0.0)
        Z = np.concatenate([self._model_frame(xs), self._model_frame(vs)], axis=1)
        fm, fv, dm, dv = (np.empty((n, d)) for _ in range(4))
        for axes, bgp in self._gps:
            f_mean, f_var, x_mean, x_var = bgp.predict(envs, Z)
            fm[:, axes], dm[:, axes] = f_mean, x_mean
            fv[:, axes], dv[:, axes] = f_var[:, None], x_var[:, None]
        if self._scale is not None and ok.any():  # ρ is read for valid queries only
            dv[ok] *= self._scale.scale(envs[ok])
        if self._rotation is not None:
            R = self._rotation
            fm, dm = fm @ R, dm @ R
            fv, dv = fv @ R**2, dv @ R**2
        feats = np.concatenate(
            [dm - x, np.sqrt(np.maximum(dv, 0.0)), fm, np.sqrt(np.maximum(fv, 0.0))], axis=1
        )
        feats[~ok] = 0.0
        feats = np.nan_to_num(feats, nan=0.0, posinf=0.0, neginf=0.0)
        return np.clip(feats, self._low, self._high).astype(np.float32)


def _merge(a: RecordBatch, b: RecordBatch, take_a: np.ndarray) -> RecordBatch:
    """Per sub-env: ``a``'s record where ``take_a``, else ``b``'s (same field set)."""
    n = max(next(iter(a.arrays.values())).shape[1], next(iter(b.arrays.values())).shape[1])
    out = {}
    for name, va in a.arrays.items():
        vb = b.arrays[name]
        shape = (va.shape[0], n, *va.shape[2:])
        pa, pb_ = np.full(shape, np.nan), np.full(shape, np.nan)
        pa[:, : va.shape[1]] = va
        pb_[:, : vb.shape[1]] = vb
        sel = take_a.reshape(-1, *([1] * (len(shape) - 1)))
        out[name] = np.where(sel, pa, pb_)
    return RecordBatch(a.kind, np.where(take_a, a.count, b.count), **out)


def _merge_info(a: dict[str, Any], b: dict[str, Any], take_a: np.ndarray) -> dict[str, Any]:
    """The per-sub-env scalars the wrapper reads (path phase, duration), merged like ``_merge``."""
    return {
        key: np.where(take_a, np.asarray(a[key], dtype=float), np.asarray(b[key], dtype=float))
        for key in ("path_phase", "path_duration")
        if key in a and key in b
    }
