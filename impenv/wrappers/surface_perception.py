"""SurfacePerception: append impedance-perception surface estimates to the observation."""

from __future__ import annotations

import dataclasses
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import RecordConstructorArgs

from impenv.contracts import SensorBatch, observation_layout
from impenv.estimators.perception import ImpedancePerception, SurfaceEstimate

#: names and sizes of the appended observation blocks (``None``: d entries), in order
FEATURES = (
    ("surface_normal", None),
    ("surface_stiffness", 1),
    ("surface_friction", 1),
    ("stiffness_bound", 1),
    ("friction_bound", 1),
    ("in_contact", 1),
    ("estimate_valid", 1),
)


class SurfacePerception(gym.ObservationWrapper, RecordConstructorArgs):
    """Feed every ``info["sensor"]`` sample to :class:`ImpedancePerception`; append its estimate.

    Works with any env that follows the sensor contract: ``info["sensor"]`` in both ``reset``
    and ``step`` infos holds ``position`` (n, d) m and ``force`` (n, d) N (the force applied BY
    the end-effector ON the environment, already low-pass filtered, the same filter on both)
    for every sensor sample since the previous step. Each step feeds all n samples in order,
    then runs the surface search once (the agent period, 10 ms on SlidingProbe).

    ## Observation space
    The wrapped observation followed by d + 6 float32 entries (d = ``dim``):

    | idx (after the env's)  | entry                                    | unit | bounds      |
    |------------------------|------------------------------------------|------|-------------|
    | 0 .. d-1               | estimated unit surface normal n̂         | -    | [-1, 1]     |
    | d                      | stiffness κ̂ through the soft finger     | N/m  | [-10 K_v, 10 K_v] |
    | d+1                    | friction coefficient μ̂                  | -    | [-10, 10]   |
    | d+2                    | stiffness bound (half-width, eq. 20)     | N/m  | [0, 10 K_v] |
    | d+3                    | friction bound (half-width)              | -    | [0, 10]     |
    | d+4                    | in_contact (1.0 / 0.0)                   | -    | [0, 1]      |
    | d+5                    | valid (1.0 / 0.0)                        | -    | [0, 1]      |

    ``observation_layout`` extends the env's layout by the blocks ``surface_normal`` (d),
    ``surface_stiffness``, ``surface_friction``, ``stiffness_bound``, ``friction_bound``,
    ``in_contact`` and ``estimate_valid``; consumers index by these names.

    Entries 0 .. d+3 are 0 while the estimate is not ``valid``; values are clipped to the
    bounds. ``info`` gains ``surface_estimate`` (the :class:`SurfaceEstimate` fields as a dict)
    and
    ``detected_events`` (list of (time s, "contact"|"separation") found during this step).

    Args:
        env: the env to wrap.
        dim: spatial dimension d of the sensor data (2 for SlidingProbe).
        dt: sensor period (s); default: ``env.unwrapped.config["sensor_dt"]`` if present, else
            2e-3 s.
        **estimator_kwargs: passed to :class:`ImpedancePerception` (e.g. soft_finger_stiffness).
    """

    def __init__(
        self, env: gym.Env, dim: int = 2, dt: float | None = None, **estimator_kwargs: Any
    ) -> None:
        RecordConstructorArgs.__init__(self, dim=dim, dt=dt, **estimator_kwargs)
        gym.ObservationWrapper.__init__(self, env)
        if dt is None:
            cfg = getattr(env.unwrapped, "config", None)
            dt = float(cfg["sensor_dt"]) if isinstance(cfg, dict) and "sensor_dt" in cfg else 2e-3
        self.estimator = ImpedancePerception(dim, dt, **estimator_kwargs)
        base = env.observation_space
        if not isinstance(base, spaces.Box) or len(base.shape) != 1:
            raise ValueError(f"env.observation_space must be a 1-D Box, got {base!r}")
        kv = self.estimator.soft_finger_stiffness
        d = self.estimator.dim
        low = np.concatenate([-np.ones(d), [-10 * kv, -10.0, 0.0, 0.0, 0.0, 0.0]])
        high = np.concatenate([np.ones(d), [10 * kv, 10.0, 10 * kv, 10.0, 1.0, 1.0]])
        self._low = low.astype(np.float32)
        self._high = high.astype(np.float32)
        self.observation_space = spaces.Box(
            np.concatenate([base.low, self._low]).astype(np.float32),
            np.concatenate([base.high, self._high]).astype(np.float32),
            dtype=np.float32,
        )
        self.observation_layout = observation_layout(env, base.shape[0]).extend(
            (name, d if size is None else size) for name, size in FEATURES
        )
        self._estimate = SurfaceEstimate.invalid(d)

    def _feed(self, info: dict[str, Any]) -> list[tuple[float, str]]:
        sensor = SensorBatch.of(info)
        d = self.estimator.dim
        if sensor.dim != d:
            raise ValueError(f"info['sensor'] has {sensor.dim} axes, the estimator has dim={d}")
        pos, frc = sensor.position, sensor.force
        est = self.estimator
        n_before = len(est.events)
        for p, f in zip(pos, frc, strict=False):
            est.update(p, f)
        self._estimate = est.surface()
        info["surface_estimate"] = dataclasses.asdict(self._estimate)
        events = [(e.time, e.kind) for e in est.events[n_before:]]
        info["detected_events"] = events
        return events

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self.estimator.reset()
        self._feed(info)
        return self.observation(obs), info

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._feed(info)
        return self.observation(obs), reward, terminated, truncated, info

    def observation(self, observation: np.ndarray) -> np.ndarray:
        """The env's observation followed by the latest surface estimate (see class doc)."""
        s = self._estimate
        d = self.estimator.dim
        extra = np.zeros(d + 6)
        if s.valid:
            extra[:d] = s.normal
            extra[d : d + 4] = (s.stiffness, s.friction, s.stiffness_bound, s.friction_bound)
        extra[d + 4] = float(s.in_contact)
        extra[d + 5] = float(s.valid)
        extra = np.clip(extra.astype(np.float32), self._low, self._high)
        return np.concatenate([np.asarray(observation, dtype=np.float32), extra])
