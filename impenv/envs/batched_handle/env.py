"""The batched AdmittanceHandle vector env (see :mod:`impenv.envs.batched_handle`)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv

from impenv._checks import check_choice
from impenv.contracts import HandleTruth, RecordBatch, SensorBatch
from impenv.envs.admittance_handle import AdmittanceHandleEnv
from impenv.envs.batched_handle.autoreset import AutoresetStep, remask
from impenv.envs.batched_handle.humans import BATCHED_HUMANS
from impenv.envs.batched_handle.path_table import PathTable, rows_of
from impenv.envs.batched_handle.physics import HandleBatch
from impenv.envs.batched_handle.randomness import (
    DRAWS_PER_PHYSICS_STEP,
    NOISE_CHUNK,
    SubEnvRandom,
)
from impenv.envs.batched_handle.viewing import RendersSubEnvZero


class BatchedAdmittanceHandleEnv(AutoresetStep, RendersSubEnvZero, VectorEnv):
    """N AdmittanceHandle sub-envs stepped together (see :mod:`impenv.envs.batched_handle`).

    **Constructor**: ``BatchedAdmittanceHandleEnv(num_envs=1, render_mode=None,
    human="impedance", preset="low", path="paper", config=None, max_episode_steps=None,
    autoreset_mode="NextStep")``; ``human``, ``preset``, ``path`` and ``config`` are those of
    :class:`~impenv.envs.admittance_handle.AdmittanceHandleEnv` and validated by it.

    **Spaces**: ``single_observation_space`` ``Box(float32, (6,))`` and
    ``single_action_space`` ``Box(-1, 1, (2,), float32)`` are the single env's (its docstring
    has the tables: position m, velocity m/s, measured force N; assistive force ×
    ``max_assist_force`` N); ``observation_space`` (N, 6) and ``action_space`` (N, 2) batch them.
    Finite actions outside [-1, 1] are clipped, non-finite ones raise ``ValueError``.

    **Reward, episode, info**: per sub-env those of the single env; ``observation_layout`` is
    the single env's (per row). ``render()`` (``render_mode="rgb_array"``) draws sub-env 0 as
    the single env draws its frame; :meth:`render_view` is the single env's world-to-pixel map.

    **Reset options**: the single env's (``{"human_params": {...}}``, applied to every sub-env
    being reset) and ``"reset_mask"`` (bool (N,)) to reset only some sub-envs.
    """

    render_title: ClassVar[str] = "impenv AdmittanceHandle (sub-env 0)"
    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["rgb_array"],
        "render_fps": 100,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        render_mode: str | None = None,
        human: str = "impedance",
        preset: str = "low",
        path: str | np.ndarray = "paper",
        config: dict[str, Any] | None = None,
        max_episode_steps: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
    ) -> None:
        # the single env validates human, preset, path and config and owns path and human model
        N = self._setup_vector(
            lambda: AdmittanceHandleEnv(human=human, preset=preset, path=path, config=config),
            num_envs,
            render_mode,
            max_episode_steps,
            autoreset_mode,
        )
        check_choice("human (batched)", human, tuple(BATCHED_HUMANS))
        cfg = self.config
        self.human_name = human
        self.preset = preset
        self.path = self.single.path
        self.human = self.single.human  # parameter draws and (two_link) kinematics

        self._dt = float(cfg["physics_dt"])
        self._n = round(cfg["agent_dt"] / cfg["physics_dt"])
        self._sub = np.arange(self._n + 1, dtype=np.float64)
        self._obs_high = self.single_observation_space.high.astype(np.float64)
        self._obs_low = self.single_observation_space.low.astype(np.float64)
        self._x0, self._v0, self._a0, _ = self.path.evaluate(0.0)
        self._excite = cfg.get("excitation") is not None
        per_step = False
        if self._excite:
            from impenv.envs.excitation import Excitation, ExcitationConfig

            ex_cfg = ExcitationConfig.parse(
                cfg["excitation"], self._dt, float(cfg["max_assist_force"])
            )
            self._excitations = [Excitation(ex_cfg, self._dt) for _ in range(N)]
            per_step = ex_cfg.kind == "noise"  # it draws from the sub-env's generator too
        self._random = SubEnvRandom(
            N, (self._n, DRAWS_PER_PHYSICS_STEP), chunk=1 if per_step else NOISE_CHUNK
        )
        self._humans = BATCHED_HUMANS[human](self.human, N, cfg, self._x0, self._v0, self._dt)
        self._handles = HandleBatch(cfg, N, self._dt)
        self._path_table = PathTable(self.path, self._dt, self._humans.table)
        self._viewer: Any = None
        self._started = False
        self._all_true = np.ones(N, dtype=bool)
        self._all_true.flags.writeable = False  # one shared mask for the keys of a full info
        self._durations = np.full(N, self.path.duration)

    # ------------------------------------------------------------------ reset
    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset all sub-envs (or those of ``options["reset_mask"]``); see the class docstring."""
        mask, idx, seeds, options = self._reset_request(seed, options)
        raw = self._reset_raw(idx, seeds, options) if self._started else None
        if raw is None:
            self._alloc()
            raw = self._reset_raw(idx, seeds, options)
            self._started = True
        self.episodes.restart(idx)
        obs, _, info = self._finish(raw)
        return obs, remask(info, mask)

    def _alloc(self) -> None:
        N, n = self.num_envs, self._n
        self._k = np.zeros(N, dtype=np.int64)
        self._U = np.zeros((N, 2))
        self._A = np.zeros((N, 2))
        self._E = np.zeros((N, 2))  # last excitation sample
        self.human_params: list[dict[str, Any]] = [{} for _ in range(N)]
        self._hp: dict[str, np.ndarray] = {}  # the same, stacked (N, ...) per key
        # per-step raw results (filled by step / reset)
        self._raw = {
            "samples": np.zeros((N, n, 8)),
            "noise": np.zeros((N, n, 2)),
            "t": np.zeros((N, n)),
            "xd": np.zeros((N, n, 2)),
            "vd": np.zeros((N, n, 2)),
            "ad": np.zeros((N, n, 2)),
            "assist": np.zeros((N, n, 2)),
            "excitation": np.zeros((N, n, 2)) if self._excite else None,
            "count": np.full(N, n, dtype=np.intp),
        }

    def _reset_raw(
        self, idx: np.ndarray, seeds: list[int | None], options: dict[str, Any]
    ) -> dict[str, Any]:
        """Reset sub-envs ``idx``: draw their episode (as the single env's reset) and write
        their reset sample as row 0 of the raw step arrays (count 1)."""
        unknown = sorted(set(options) - {"human_params"})
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; allowed: ['human_params']")
        overrides = dict(options.get("human_params") or {})
        std = self.config["force_noise_std"]
        raw = self._raw
        x0, v0, a0 = self._x0, self._v0, self._a0
        noises, exs = [], []
        for i, s in zip(idx, seeds, strict=True):
            rng = self._random.generator(int(i), s)
            params = self.human.sample_params(rng, overrides)
            self.single._check_stability(self.human.hand_bounds(params), "human_params")
            self.human_params[i] = params
            self._humans.reset(int(i), params)
            noises.append(rng.normal(0.0, std, size=(1, 2))[0])
            if self._excite:
                exs.append(self._excitations[i].reset(rng)[0])
        if not self._hp:  # first reset (of all sub-envs): stack the parameters
            self._hp = {
                key: np.array([p[key] for p in self.human_params], dtype=np.float64)
                for key in self.human_params[0]
            }
        else:
            for i in idx:
                for key, v in self.human_params[i].items():
                    self._hp[key][i] = v
        self._k[idx] = 0
        self._U = self._U.copy()  # earlier infos hold views of these
        self._A = self._A.copy()
        self._U[idx] = 0.0
        self._A[idx] = 0.0
        ex = np.array(exs) if self._excite else np.zeros((idx.size, 2))
        first = self._handles.reset(idx, x0, v0, self._humans, ex if self._excite else None)
        self._E[idx] = ex
        values = {
            "samples": first,
            "xd": x0,
            "vd": v0,
            "ad": a0,
            "assist": ex,
            "excitation": ex if self._excite else None,
            "noise": np.array(noises),
            "t": 0.0,
        }
        for key, v in values.items():
            if v is None:
                continue
            arr = np.array(raw[key])  # a fresh array: earlier infos keep their views
            arr[idx] = np.nan
            arr[idx, 0] = v
            raw[key] = arr
        raw["count"] = raw["count"].copy()
        raw["count"][idx] = 1
        return raw

    # ------------------------------------------------------------------ step
    def _autoreset(self, idx: np.ndarray, raw: dict[str, Any]) -> None:
        """Unseeded reset of sub-envs ``idx`` at an autoreset."""
        self._reset_raw(idx, [None] * idx.size, {})

    def _observe(self, raw: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
        return self._finish(raw)

    def _simulate(self, a: np.ndarray, active: np.ndarray) -> dict[str, Any]:
        """Advance the ``active`` sub-envs by one agent step (all are integrated; the others'
        results are overwritten by their reset). Fills the raw step arrays.

        Arrays indexed by substep are time-major and contiguous, (n + 1, N, 2), so that a
        substep's operands are plain (N, 2) arrays."""
        N, n, dt = self.num_envs, self._n, self._dt
        cfg = self.config
        raw = self._raw
        if active.size == N:
            self._A = a
            self._U = a * cfg["max_assist_force"]
        else:
            self._A = self._A.copy()
            self._U = self._U.copy()
            self._A[active] = a[active]
            self._U[active] = a[active] * cfg["max_assist_force"]
        U = self._U  # replaced, never modified in place: the info's assist arrays are views
        k = self._k
        tab = self._path_table.rows(k, n + 1)
        xd, vd, ad = (rows_of(t, N) for t in tab[:3])
        rnd = self._random.step(active)
        ex = np.zeros((N, n, 2)) if self._excite else None
        if self._excite:
            for i in active:
                ex[i] = self._excitations[i].advance(n, self._random.rngs[i])
            assist = U[None] + np.concatenate([self._E[None], ex.transpose(1, 0, 2)], axis=0)
            self._E[active] = ex[active, -1]
        else:
            assist = np.broadcast_to(U[None], (n + 1, N, 2))
        assist = np.ascontiguousarray(assist)
        self._humans.prepare((xd, vd, ad), tab[3:], rnd[:, :, :2])
        raw["samples"] = self._handles.advance(self._humans, assist, active)
        self._k = k + n
        raw["noise"] = rnd[:, :, 2:] * cfg["force_noise_std"]
        raw["t"] = (k[:, None] + self._sub[None, 1:]) * dt
        for key, arr in (("xd", xd), ("vd", vd), ("ad", ad), ("assist", assist)):
            raw[key] = arr[1:].transpose(1, 0, 2)
        if self._excite:
            raw["excitation"] = ex
        raw["count"] = np.full(N, n, dtype=np.intp)
        return raw

    # ------------------------------------------------------------------ outputs
    def _finish(self, raw: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
        """Observations, rewards and the vector info of all sub-envs from the raw arrays."""
        N = self.num_envs
        cfg = self.config
        count = raw["count"].copy()
        samples = raw["samples"]
        ft = samples[:, :, 6:8]
        pos = samples[:, :, 0:2]
        force = ft + raw["noise"]
        xd = raw["xd"]
        dev = pos - xd
        full = bool(np.all(count == samples.shape[1]))
        if full:
            e2 = (ft * ft).sum(axis=(1, 2))
            d2 = (dev * dev).sum(axis=(1, 2))
        else:
            valid = (np.arange(samples.shape[1])[None, :] < count[:, None])[:, :, None]
            e2 = np.where(valid, ft * ft, 0.0).sum(axis=(1, 2))
            d2 = np.where(valid, dev * dev, 0.0).sum(axis=(1, 2))
        effort = cfg["w_effort"] * e2 / count
        deviation = cfg["w_deviation"] * d2 / count
        act = cfg["w_action"] * (self._A * self._A).sum(axis=1)
        reward = -(effort + deviation + act)
        if full:
            last_row = samples[:, -1]
            obs_f = force[:, -1]
            x_d, xdot_d, xddot_d = xd[:, -1], raw["vd"][:, -1], raw["ad"][:, -1]
        else:
            rows, last = np.arange(N), count - 1
            last_row = samples[rows, last]
            obs_f = force[rows, last]
            x_d, xdot_d, xddot_d = xd[rows, last], raw["vd"][rows, last], raw["ad"][rows, last]
        obs = np.clip(
            np.concatenate([last_row[:, 0:4], obs_f], axis=1), self._obs_low, self._obs_high
        ).astype(np.float32)
        mass_m, damping_m, stiffness_m, diags = self._humans.impedance_matrices()
        hand, _ = self._humans.hand(self._handles.R, self._handles.RV)
        t_now = self._k * self._dt
        # the raw arrays are fresh every step (a reset copies before writing), so the records
        # hold views
        sensor = RecordBatch(
            SensorBatch,
            count,
            t=raw["t"],
            position=pos,
            velocity=samples[:, :, 2:4],
            acceleration=samples[:, :, 4:6],
            force=force,
            excitation=raw["excitation"],
            assist=raw["assist"],
        )
        truth = RecordBatch(HandleTruth, count, x_d=xd, xdot_d=raw["vd"], force_true=ft)
        info: dict[str, Any] = {
            "sensor": sensor,
            "truth": truth,
            "x_d": np.array(x_d),
            "xdot_d": np.array(xdot_d),
            "xddot_d": np.array(xddot_d),
            "human_mass": diags[0],
            "human_damping": diags[1],
            "human_stiffness": diags[2],
            "human_mass_matrix": mass_m,
            "human_damping_matrix": damping_m,
            "human_stiffness_matrix": stiffness_m,
            "force_true": last_row[:, 6:8].copy(),
            "u_assist": self._U.copy(),
            "hand_position": np.array(hand, dtype=np.float64),
            "reward_terms": {"effort": -effort, "deviation": -deviation, "action": -act},
            "path_phase": t_now / self.path.duration,
            "path_duration": self._durations.copy(),
            "human_params": {key: v.copy() for key, v in self._hp.items()},
        }
        if self._excite:
            info["excitation_lines"] = np.array([e.frequencies for e in self._excitations])
        self._last_draw = (last_row[0, 0:2].copy(), np.array(x_d[0]), last_row[0, 6:8].copy())
        return obs, reward, remask(info, self._all_true)

    # ------------------------------------------------------------------ rendering
    def _draw(self, canvas: Any) -> None:
        from impenv.envs.rendering import draw_handle_scene

        pos, xd, force = self._last_draw
        draw_handle_scene(
            canvas,
            half_width=self._handles.half_width,
            outline=self.path.outline(),
            position=pos,
            x_d=xd,
            force=force,
            assist=self._U[0],
            draw_human=lambda c: self._humans.draw(c, pos),
        )
