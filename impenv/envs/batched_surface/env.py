"""The batched SurfaceForce vector env (see :mod:`impenv.envs.batched_surface`)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv

from impenv.contracts import ProbeTruth, RecordBatch, SensorBatch
from impenv.envs.batched_handle.autoreset import AutoresetStep, remask
from impenv.envs.batched_handle.randomness import SubEnvRandom
from impenv.envs.batched_handle.viewing import RendersSubEnvZero
from impenv.envs.batched_surface.physics import ProbeBatch
from impenv.envs.config import NonFiniteStateError
from impenv.envs.sensors import ActuatorRipple, ButterworthLowPass, quantise
from impenv.envs.surface_force import SurfaceForceEnv
from impenv.envs.surfaces import Surface

#: per-sample arrays of a step: SensorBatch fields, then ProbeTruth fields ("truth_" prefix)
_SENSOR = ("t", "position", "force", "position_raw", "force_raw")
_TRUTH = ("position", "velocity", "force", "gap", "target")
#: per-episode info keys (fixed at the sub-env's reset)
_EPISODE_KEYS = (
    "surface_normal",
    "surface_tangent",
    "surface_point",
    "stiffness",
    "surface_stiffness",
    "contact_stiffness",
    "friction",
    "material",
    "angle",
)


def _empty_lists(n: int) -> np.ndarray:
    """An object array of ``n`` new empty lists (a step's events per sub-env)."""
    out = np.empty(n, dtype=object)
    for i in range(n):
        out[i] = []
    return out


class BatchedSurfaceForceEnv(AutoresetStep, RendersSubEnvZero, VectorEnv):
    """N SurfaceForce sub-envs stepped together (see :mod:`impenv.envs.batched_surface`).

    **Constructor**: ``BatchedSurfaceForceEnv(num_envs=1, render_mode=None, surface=None,
    angle=None, config=None, max_episode_steps=None, autoreset_mode="NextStep")``;
    ``surface``, ``angle`` and ``config`` are those of
    :class:`~impenv.envs.surface_force.SurfaceForceEnv` and validated by it (``None``: drawn
    per episode and sub-env).

    **Spaces**: ``single_observation_space`` ``Box(float32, (8,))`` (filtered position m,
    velocity m/s, filtered force N, PD target m) and ``single_action_space``
    ``Box(-1, 1, (2,), float32)`` (PD-target velocity command × ``target_speed`` m/s) are the
    single env's (its docstring has the tables); ``observation_space`` (N, 8) and
    ``action_space`` (N, 2) batch them. Finite actions outside [-1, 1] are clipped, non-finite
    ones raise ``ValueError``.

    **Reward, episode, info**: per sub-env those of the single env; ``observation_layout`` is
    the single env's (per row). ``render()`` (``render_mode="rgb_array"``) draws sub-env 0 as
    the single env draws its frame; :meth:`render_view` is the single env's world-to-pixel map.

    **Reset options**: none of the single env's; ``"reset_mask"`` (bool (N,)) resets only
    some sub-envs.
    """

    render_title: ClassVar[str] = "impenv SurfaceForce (sub-env 0)"
    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["rgb_array"],
        "render_fps": 100,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        render_mode: str | None = None,
        surface: str | Surface | None = None,
        angle: float | None = None,
        config: dict[str, Any] | None = None,
        max_episode_steps: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
    ) -> None:
        # the single env validates surface, angle and config and resets each sub-env (it draws
        # the episode's surface and the filters' start from the sub-env's generator)
        N = self._setup_vector(
            lambda: SurfaceForceEnv(surface=surface, angle=angle, config=config),
            num_envs,
            render_mode,
            max_episode_steps,
            autoreset_mode,
        )
        cfg = self.config

        self._n = self.single._n_sub  # physics steps per agent step
        self._per_sample = self.single._n_per_sample  # physics steps per sensor sample
        self._ns = self.single._n_samples  # sensor samples per agent step
        n, ns = self._n, self._ns
        self._ripple_draws = 2 * n if cfg["ripple_std"] > 0.0 else 0
        noise_draws = 2 * ns if cfg["force_noise_std"] > 0.0 else 0
        self._random = SubEnvRandom(N, (self._ripple_draws + noise_draws,))
        self._probes = ProbeBatch(cfg, N)
        # the N ripples and sensor filters as one filter each, channels sub-env-major
        self._ripple = ActuatorRipple(
            cfg["ripple_std"], cfg["ripple_cutoff"], 1.0 / cfg["physics_dt"], axes=2 * N
        )
        self._sensor_filter = ButterworthLowPass(
            cfg["filter_order"], cfg["filter_cutoff"], 1.0 / cfg["sensor_dt"], channels=4 * N
        )
        self._sub = np.arange(n + 1, dtype=np.float64)
        self._sample_rows = np.arange(self._per_sample - 1, n, self._per_sample)
        self._obs_high = self.single_observation_space.high.astype(np.float64)
        self._viewer: Any = None
        self._started = False
        self._all_true = np.ones(N, dtype=bool)
        self._all_true.flags.writeable = False  # one shared mask for the keys of a full info

    # ------------------------------------------------------------------ reset
    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset all sub-envs (or those of ``options["reset_mask"]``); see the class docstring."""
        mask, idx, seeds, options = self._reset_request(seed, options)
        unknown = sorted(str(k) for k in options)
        if unknown:
            raise ValueError(
                f"unknown reset option(s) {unknown}; allowed: ['reset_mask'] (vector env)"
            )
        if not self._started:
            self._alloc()
        raw = self._blank_raw() if not self._started else self._raw
        self._reset_envs(idx, seeds, raw)
        self._started = True
        self.episodes.restart(idx)
        obs, _, info = self._finish(raw, mask)
        return obs, info

    def _alloc(self) -> None:
        N = self.num_envs
        self._target = np.zeros((N, 2))
        self._gap = np.zeros(N)  # the reported gap (reset: the single env's dot product)
        self._time = np.zeros(N)
        self._force_true = np.zeros((N, 2))
        self._last_filtered = np.zeros((N, 2))
        self._episode: dict[str, np.ndarray] = {
            key: np.zeros((N, 2)) for key in ("surface_normal", "surface_tangent", "surface_point")
        }
        for key in ("stiffness", "surface_stiffness", "contact_stiffness", "friction", "angle"):
            self._episode[key] = np.zeros(N)
        self._episode["material"] = np.full(N, None, dtype=object)

    def _blank_raw(self) -> dict[str, Any]:
        """Per-step arrays of all sub-envs, NaN (each step fills them anew)."""
        N, ns = self.num_envs, self._ns
        raw: dict[str, Any] = {}
        for key in _SENSOR:
            raw[key] = np.full((N, ns) if key == "t" else (N, ns, 2), np.nan)
        for key in _TRUTH:
            raw["truth_" + key] = np.full((N, ns) if key == "gap" else (N, ns, 2), np.nan)
        raw["count"] = np.full(N, ns, dtype=np.intp)
        raw["stepped"] = np.zeros(N, dtype=bool)
        raw["events"] = _empty_lists(N)
        raw["contact_event"] = np.zeros(N, dtype=bool)
        raw["separation_event"] = np.zeros(N, dtype=bool)
        raw["obs"] = np.zeros((N, 8), dtype=np.float32)
        raw["reward"] = np.zeros(N)
        raw["terms"] = {k: np.zeros(N) for k in ("force", "speed", "action")}
        return raw

    def _reset_envs(self, idx: np.ndarray, seeds: list[int | None], raw: dict[str, Any]) -> None:
        """Reset sub-envs ``idx`` through the single env's own episode start, drawn from each
        sub-env's generator, and write their reset sample as row 0 of ``raw`` (count 1)."""
        single, probes, ep = self.single, self._probes, self._episode
        for key, value in raw.items():  # fresh arrays: earlier infos keep their views
            if isinstance(value, np.ndarray):
                raw[key] = value.copy()
            elif isinstance(value, dict):
                raw[key] = {k: v.copy() for k, v in value.items()}
        for key in ep:
            ep[key] = ep[key].copy()
        for arr in ("_target", "_gap", "_time", "_force_true", "_last_filtered"):
            setattr(self, arr, getattr(self, arr).copy())
        rip_zi, sen_zi = self._ripple.filter.zi, self._sensor_filter.zi
        for i, s in zip(idx, seeds, strict=True):
            single.np_random = self._random.generator(int(i), s)
            obs, info = single._start_episode({})
            for key in _EPISODE_KEYS:
                ep[key][i] = info[key]
            sensor, truth = SensorBatch.of(info), ProbeTruth.of(info)
            probes.place(
                int(i),
                info["surface_tangent"],
                info["surface_normal"],
                info["contact_stiffness"],
                single._c,
                info["friction"],
                np.array(single._body.position),
                np.array(single._body.velocity),
            )
            rip_zi[:, :, 2 * i : 2 * i + 2] = single._ripple.filter.zi
            sen_zi[:, :, 4 * i : 4 * i + 4] = single._sensors.filter.zi
            self._target[i] = info["target"]
            self._gap[i] = info["gap"]
            self._time[i] = info["time"]
            self._force_true[i] = info["force_true"]
            self._last_filtered[i] = sensor.position[-1]
            raw["obs"][i] = obs
            for key in _SENSOR:
                raw[key][i] = np.nan
                raw[key][i, 0] = getattr(sensor, key)[0]
            for key in _TRUTH:
                raw["truth_" + key][i] = np.nan
                raw["truth_" + key][i, 0] = getattr(truth, key)[0]
            raw["events"][i] = []
        raw["count"][idx] = 1
        for key in ("stepped", "contact_event", "separation_event"):
            raw[key][idx] = False
        raw["reward"][idx] = 0.0
        self._raw = raw

    # ------------------------------------------------------------------ step
    def _autoreset(self, idx: np.ndarray, raw: dict[str, Any]) -> None:
        """Unseeded reset of sub-envs ``idx`` at an autoreset."""
        self._reset_envs(idx, [None] * idx.size, raw)

    def _observe(self, raw: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
        return self._finish(raw, self._all_true)

    def _targets(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """SurfaceForce's PD target over the step: the commanded end point on its leash around
        the probe, reached at constant velocity; targets at the n + 1 sub-step boundaries
        (n + 1, 2, N) m and the velocity (2, N) m/s."""
        c = self.config
        agent_dt, dt, leash = c["agent_dt"], c["physics_dt"], c["max_target_offset"]
        start = self._target
        end = start + a * c["target_speed"] * agent_dt
        probe = self._probes.X.T
        off = end - probe
        # np.linalg.norm of each row, through the same BLAS dot product as the single env's
        dist = np.sqrt(np.matmul(off[:, None, :], off[:, :, None])[:, 0, 0])
        far = dist > leash
        if far.any():
            end[far] = probe[far] + off[far] * (leash / dist[far])[:, None]
        end = np.clip(end, -0.9, 0.9)
        v = (end - start) / agent_dt
        targets = start.T[None] + v.T[None] * self._sub[:, None, None] * dt
        return targets, np.ascontiguousarray(v.T)

    def _simulate(self, a: np.ndarray, active: np.ndarray) -> dict[str, Any]:
        """Advance all sub-envs by one agent step (the ``active`` ones draw their noise; the
        others are reset afterwards) and return the step's arrays."""
        N, n, ns = self.num_envs, self._n, self._ns
        c = self.config
        dt = c["physics_dt"]
        targets, v_target = self._targets(a)
        draws = self._random.step(active)
        nr = self._ripple_draws
        if nr:  # (N, n, 2) white noise -> one (n, 2N) filter input, sub-env-major channels
            white = draws[:, :nr].reshape(N, n, 2).transpose(1, 0, 2).reshape(n, 2 * N)
            ripple = self._ripple.shape(white).reshape(n, N, 2).transpose(0, 2, 1)
        else:
            ripple = np.zeros((n, 2, N))
        gap0, t0 = self._gap, self._time
        xs, vs, cfs, zs = self._probes.advance(targets, v_target, ripple)
        rows = self._sample_rows
        # (ns, 2, N) -> (N, ns, 2)
        pos = xs[rows].transpose(2, 0, 1)
        vel = vs[rows].transpose(2, 0, 1)
        force = -cfs[rows].transpose(2, 0, 1)
        state = np.concatenate([pos, vel, force], axis=2)[active]
        if not np.isfinite(state).all():
            bad = active[~np.isfinite(state).all(axis=(1, 2))]
            raise NonFiniteStateError(
                f"the physics diverged in sub-env(s) {bad.tolist()} (non-finite probe state); "
                "the config lies outside the validated ranges"
            )
        t_end = t0[:, None] + np.arange(1, n + 1) * dt  # (N, n)
        raw: dict[str, Any] = {
            "t": t_end[:, rows],
            "truth_position": pos,
            "truth_velocity": vel,
            "truth_force": force,
            "truth_gap": zs[rows].T,
            "truth_target": targets[rows + 1].transpose(2, 0, 1),
        }
        # touchdown / lift-off between physics steps, times interpolated from the gap
        gaps = np.concatenate([gap0[None], zs], axis=0).T  # (N, n + 1)
        side = gaps >= 0.0
        cross = side[:, :-1] != side[:, 1:]
        events = _empty_lists(N)
        touch = cross & (gaps[:, 1:] < 0.0)
        raw["contact_event"] = touch.any(axis=1)
        raw["separation_event"] = (cross & ~touch).any(axis=1)
        for i, j in np.argwhere(cross):
            g, g_new = gaps[i, j], gaps[i, j + 1]
            t_ev = t_end[i, j] - dt + dt * g / (g - g_new)
            events[i].append((float(t_ev), "contact" if g_new < 0.0 else "separation"))
        raw["events"] = events
        # sensors: quantised encoder and noisy force, through the shared filter
        p_raw = quantise(pos, c["encoder_resolution"])
        if draws.shape[1] > nr:
            f_raw = force + c["force_noise_std"] * draws[:, nr:].reshape(N, ns, 2)
        else:
            f_raw = force
        x = np.concatenate([p_raw, f_raw], axis=2).transpose(1, 0, 2).reshape(ns, 4 * N)
        y = self._sensor_filter(x).reshape(ns, N, 4).transpose(1, 0, 2)
        raw.update(position=y[:, :, :2], force=y[:, :, 2:], position_raw=p_raw, force_raw=f_raw)
        raw["count"] = np.full(N, ns, dtype=np.intp)
        raw["stepped"] = np.ones(N, dtype=bool)
        # state at the step's end
        self._time = t0 + n * dt
        self._gap = zs[-1]
        self._force_true = -cfs[-1].T
        self._target = targets[-1].T.copy()
        # observation: filtered position, its last difference, filtered force, target
        last = y[:, -1, :2]
        prev = y[:, -2, :2] if ns >= 2 else self._last_filtered
        vel_obs = (last - prev) / c["sensor_dt"]
        self._last_filtered = last
        obs = np.concatenate([last, vel_obs, y[:, -1, 2:], self._target], axis=1)
        raw["obs"] = np.clip(obs, -self._obs_high, self._obs_high).astype(np.float32)
        raw["reward"], raw["terms"] = self._reward(a, force[:, -1], vel[:, -1])
        self._raw = raw
        return raw

    def _reward(
        self, a: np.ndarray, force: np.ndarray, velocity: np.ndarray
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """SurfaceForce's reward from the last sample's true force (N) and velocity (m/s),
        the dot products through the single env's BLAS calls (bit-identical)."""
        c = self.config
        probes = self._probes
        neg = -force
        f_n = np.matmul(neg[:, None, :], np.ascontiguousarray(probes.normal.T)[:, :, None])
        v_t = np.matmul(velocity[:, None, :], np.ascontiguousarray(probes.tangent.T)[:, :, None])
        a2 = np.matmul(a[:, None, :], a[:, :, None])[:, 0, 0]
        fs, vs = c["force_setpoint"], c["speed_setpoint"]
        terms = {
            "force": -c["force_weight"] * np.abs(f_n[:, 0, 0] - fs) / fs,
            "speed": -c["speed_weight"] * np.abs(v_t[:, 0, 0] - vs) / vs,
            "action": -c["action_weight"] * a2,
        }
        return terms["force"] + terms["speed"] + terms["action"], terms

    # ------------------------------------------------------------------ outputs
    def _finish(
        self, raw: dict[str, Any], mask: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
        """Observations, rewards and the vector info (keys present where ``mask``) of all
        sub-envs from the step's arrays (rows of reset sub-envs: their reset sample)."""
        count, stepped = raw["count"], raw["stepped"]
        obs = raw["obs"].copy()
        reward = np.where(stepped, raw["reward"], 0.0)
        info: dict[str, Any] = {key: value.copy() for key, value in self._episode.items()}
        info.update(
            gap=self._gap.copy(),
            in_contact=self._gap < 0.0,
            contact_event=raw["contact_event"].copy(),
            separation_event=raw["separation_event"].copy(),
            events=raw["events"],
            force_true=self._force_true.copy(),
            target=self._target.copy(),
            time=self._time.copy(),
            sensor=RecordBatch(SensorBatch, count, **{k: raw[k] for k in _SENSOR}),
            truth=RecordBatch(
                ProbeTruth, count, t=raw["t"], **{k: raw["truth_" + k] for k in _TRUTH}
            ),
        )
        info = remask(info, mask)
        # a reset's reward_terms are empty: only stepped sub-envs have the terms (as
        # gymnasium's SyncVectorEnv batches the single env's infos)
        has_terms = stepped & mask
        terms: dict[str, Any] = {}
        if has_terms.any():
            for key, value in raw["terms"].items():
                terms[key] = np.where(has_terms, value, 0.0)
                terms[f"_{key}"] = has_terms.copy()
        info["reward_terms"] = terms
        info["_reward_terms"] = mask if not mask.flags.writeable else mask.copy()
        return obs, reward, info

    # ------------------------------------------------------------------ rendering
    def _draw(self, canvas: Any) -> None:
        from impenv.envs.rendering import draw_probe_scene

        ep, raw = self._episode, self._raw
        draw_probe_scene(
            canvas,
            material=ep["material"][0],
            tangent=ep["surface_tangent"][0],
            normal=ep["surface_normal"][0],
            point=ep["surface_point"][0],
            target=self._target[0],
            position=self._probes.X[:, 0].copy(),
            radius=self.config["probe_radius"],
            force=raw["force"][0, raw["count"][0] - 1],
        )
