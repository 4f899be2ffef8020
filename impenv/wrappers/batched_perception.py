"""BatchedSurfacePerception: :class:`~impenv.wrappers.surface_perception.SurfacePerception` for
a vector env, with the N impedance-perception estimators updated together in numpy.

Sub-env ``i``'s observation gains the same features as a single env wrapped in
``SurfacePerception`` with the same arguments (to float rounding, see
:mod:`impenv.estimators.perception.batched`), and ``info`` the same ``surface_estimate`` and
``detected_events`` entries, batched as :class:`gymnasium.vector.SyncVectorEnv` batches the
single wrapper's infos (arrays with a leading axis N and ``_``-prefixed masks).

It reads either sensor format of a vector env: an :class:`impenv.contracts.RecordBatch` in
``info["sensor"]`` (a batched env) or the object array of per-sub-env
:class:`impenv.contracts.SensorBatch` that ``SyncVectorEnv``/``AsyncVectorEnv`` build.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv, VectorWrapper
from gymnasium.vector.utils import batch_space

from impenv.contracts import RecordBatch, SensorBatch, observation_layout
from impenv.estimators.perception.batched import (
    BatchedImpedancePerception,
    BatchedSurfaceEstimate,
)
from impenv.wrappers.surface_perception import SurfacePerception

__all__ = ["BatchedSurfacePerception"]

_FIELDS = (
    "normal",
    "tangent",
    "stiffness",
    "stiffness_bound",
    "friction",
    "friction_bound",
    "in_contact",
    "valid",
    "criterion",
    "distance",
    "gate",
)


class _SubEnv(gym.Env):
    """A spaces-and-config stand-in for one sub-env (builds the single wrapper's spaces).

    The layout and ``config`` are the vector env's, else its first sub-env's (``get_attr``)."""

    def __init__(self, venv: VectorEnv) -> None:
        self.observation_space = venv.single_observation_space
        self.action_space = venv.single_action_space
        size = venv.single_observation_space.shape[0]
        layout = getattr(venv, "observation_layout", None) or _sub_env_attr(
            venv, "observation_layout"
        )
        self.observation_layout = observation_layout(_Holder(layout), size)
        cfg = getattr(venv.unwrapped, "config", None) or _sub_env_attr(venv, "config")
        if isinstance(cfg, dict):
            self.config = cfg


class _Holder:
    def __init__(self, layout: Any) -> None:
        self.observation_layout = layout


def _sub_env_attr(venv: VectorEnv, name: str) -> Any:
    """Attribute ``name`` of the first sub-env, or None."""
    try:
        return venv.get_attr(name)[0] if hasattr(venv, "get_attr") else None
    except AttributeError:
        return None


def _sensor_rows(info: dict[str, Any], envs: np.ndarray) -> tuple[np.ndarray, ...]:
    """(count (E,), position (E, n, d), force (E, n, d)) of sub-envs ``envs``."""
    value = info.get("sensor") if isinstance(info, dict) else None
    if isinstance(value, RecordBatch):
        return value.count[envs], value.position[envs], value.force[envs]
    if not (isinstance(value, np.ndarray) and value.dtype == object):
        raise ValueError(
            "info['sensor'] must hold an impenv RecordBatch or the vector env's array of "
            f"SensorBatch, got {type(value).__name__}"
        )
    batches = [SensorBatch.of({"sensor": value[i]}) for i in envs]
    count = np.array([len(b.t) for b in batches], dtype=np.intp)
    d = batches[0].dim if batches else 0
    n = int(count.max(initial=0))
    pos, frc = np.full((len(batches), n, d), np.nan), np.full((len(batches), n, d), np.nan)
    for j, b in enumerate(batches):
        if b.dim != d:
            raise ValueError("the sub-envs' info['sensor'] must have one dimension")
        pos[j, : count[j]] = b.position
        frc[j, : count[j]] = b.force
    return count, pos, frc


class BatchedSurfacePerception(VectorWrapper):
    """Feed every sub-env's ``info["sensor"]`` samples to a
    :class:`~impenv.estimators.perception.batched.BatchedImpedancePerception`; append the
    estimates to the observations.

    Observations (N, obs + d + 6) float32: each sub-env's observation followed by
    SurfacePerception's d + 6 features (its class docstring has the table);
    ``single_observation_space`` and ``observation_layout`` are SurfacePerception's. Each step
    feeds each sub-env's samples in order (one sample of every sub-env per estimator update),
    then runs the surface search once for all sub-envs. Follows the env's autoreset mode: a
    sub-env's estimator is reset when its episode restarts; in ``SAME_STEP`` mode
    ``info["final_obs"]`` gets the final features and ``info["final_info"]`` the final
    ``surface_estimate`` and ``detected_events``.

    Args:
        env: a vector env whose sub-envs follow the sensor contract (SlidingProbe,
            SurfaceForce) with a 1-D Box single observation space.
        dim, dt, **estimator_kwargs: as :class:`SurfacePerception` (``dt`` default: the env's
            ``config["sensor_dt"]`` if present, else 2e-3 s).
    """

    def __init__(
        self, env: VectorEnv, dim: int = 2, dt: float | None = None, **estimator_kwargs: Any
    ) -> None:
        super().__init__(env)
        if not isinstance(env.single_observation_space, spaces.Box):
            raise ValueError("BatchedSurfacePerception needs a Box single observation space")
        proto = SurfacePerception(_SubEnv(env), dim=dim, dt=dt, **estimator_kwargs)
        self.single_observation_space = proto.observation_space
        self.observation_space = batch_space(self.single_observation_space, env.num_envs)
        self.observation_layout = proto.observation_layout
        self._low, self._high = proto._low, proto._high
        est = proto.estimator
        self.dim = est.dim
        self.estimator = BatchedImpedancePerception(
            env.num_envs, est.dim, est.dt, **estimator_kwargs
        )
        self._estimate = BatchedSurfaceEstimate.invalid(env.num_envs, est.dim)
        self._new_events: list[list[tuple[float, str]]] = [[] for _ in range(env.num_envs)]
        self._autoreset = np.zeros(env.num_envs, dtype=bool)

    # ------------------------------------------------------------------ gym API
    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        mask = None if options is None else options.get("reset_mask")
        obs, info = self.env.reset(seed=seed, options=options)
        envs = np.arange(self.num_envs) if mask is None else np.flatnonzero(mask)
        self.estimator.reset(envs)
        self._consume(info, envs)
        self._autoreset[envs] = False
        return self._observe(obs), self._with_entries(info, envs)

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(actions)
        N = self.num_envs
        everyone = np.arange(N)
        mode = self.env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        if mode == AutoresetMode.NEXT_STEP and self._autoreset.any():
            self.estimator.reset(np.flatnonzero(self._autoreset))
        if mode == AutoresetMode.SAME_STEP and "final_info" in info:
            ended = np.asarray(info["_final_info"], dtype=bool)
            idx = np.flatnonzero(ended)
            self._consume(info["final_info"], idx)
            info = dict(info)
            final = np.array(info["final_obs"], dtype=object)
            for i in idx:
                final[i] = np.concatenate(
                    [np.asarray(final[i], dtype=np.float32), self._features(np.array([i]))[0]]
                )
            info["final_obs"] = final
            info["final_info"] = self._with_entries(info["final_info"], idx)
            self.estimator.reset(idx)
            self._consume(info, idx)
            self._consume(info, np.flatnonzero(~ended))
        else:
            self._consume(info, everyone)
        done = np.logical_or(terminated, truncated)
        self._autoreset = done if mode == AutoresetMode.NEXT_STEP else np.zeros(N, dtype=bool)
        return self._observe(obs), reward, terminated, truncated, self._with_entries(info, everyone)

    # ------------------------------------------------------------------ internals
    def _consume(self, info: dict[str, Any], envs: np.ndarray) -> None:
        """Feed sub-envs ``envs`` their samples in order, then search their surfaces."""
        if envs.size == 0:
            return
        count, pos, frc = _sensor_rows(info, envs)
        d = self.dim
        if pos.shape[2] != d:
            raise ValueError(f"info['sensor'] has {pos.shape[2]} axes, the estimator has dim={d}")
        est = self.estimator
        N = self.num_envs
        before = [len(est.events[i]) for i in envs]
        p_full, f_full = np.zeros((N, d)), np.zeros((N, d))
        active = np.zeros(N, dtype=bool)
        for j in range(pos.shape[1]):
            on = j < count
            active[:] = False
            active[envs[on]] = True
            p_full[envs] = pos[:, j]
            f_full[envs] = frc[:, j]
            est.update(p_full, f_full, active)
        s = est.surface(envs)
        for name in _FIELDS:
            getattr(self._estimate, name)[envs] = getattr(s, name)[envs]
        for i, b in zip(envs, before, strict=True):
            self._new_events[i] = [(e.time, e.kind) for e in est.events[i][b:]]

    def _features(self, envs: np.ndarray) -> np.ndarray:
        """SurfacePerception's d + 6 features of sub-envs ``envs`` (E, d + 6) float32."""
        s, d = self._estimate, self.dim
        extra = np.zeros((envs.size, d + 6))
        ok = s.valid[envs]
        extra[:, :d] = np.where(ok[:, None], s.normal[envs], 0.0)
        for j, name in enumerate(("stiffness", "friction", "stiffness_bound", "friction_bound")):
            extra[:, d + j] = np.where(ok, getattr(s, name)[envs], 0.0)
        extra[:, d + 4] = s.in_contact[envs]
        extra[:, d + 5] = ok
        return np.clip(extra.astype(np.float32), self._low, self._high)

    def _observe(self, obs: np.ndarray) -> np.ndarray:
        feats = self._features(np.arange(self.num_envs))
        return np.concatenate([np.asarray(obs, dtype=np.float32), feats], axis=1)

    def _with_entries(self, info: dict[str, Any], envs: np.ndarray) -> dict[str, Any]:
        """``info`` plus ``surface_estimate`` and ``detected_events`` of sub-envs ``envs``."""
        info = dict(info)
        N = self.num_envs
        mask = np.zeros(N, dtype=bool)
        mask[envs] = True
        est: dict[str, Any] = {}
        for name in _FIELDS:
            value = getattr(self._estimate, name)
            est[name] = np.where(mask.reshape(-1, *([1] * (value.ndim - 1))), value, 0).astype(
                value.dtype
            )
            est[f"_{name}"] = mask.copy()
        events = np.full(N, None, dtype=object)
        for i in envs:
            events[i] = list(self._new_events[i])
        info["surface_estimate"], info["_surface_estimate"] = est, mask
        info["detected_events"], info["_detected_events"] = events, mask.copy()
        return info
