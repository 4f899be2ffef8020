"""Static press test of the SlidingProbe physics: the surface's stiffness as the sensors see it.

Used by ``tests/envs/test_sliding_probe.py`` and ``benchmarks/sliding_probe_physics.py``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from impenv.contracts import SensorBatch
from impenv.envs.surface_force import SurfaceForceEnv
from impenv.envs.surfaces import Surface


def press_test(
    surface: str | Surface,
    angle: float,
    depth: float,
    config: dict[str, Any] | None = None,
    seed: int = 0,
) -> tuple[float, float]:
    """Static press: drive the PD target ``depth`` m below the surface along −n and hold it.

    The target approaches at ``target_speed`` (SurfaceForce's velocity action along −n), then
    rests for 1.5 s; the last 0.8 s are averaged. Returns the normal force (N, from the filtered
    force sensor, the force by the probe on the surface: positive when pressing) and the
    penetration (m, from the filtered encoder position and the surface geometry), so
    force / penetration is the surface's static stiffness as the sensors measure it.
    """
    env = SurfaceForceEnv(surface=surface, angle=angle, config=config)
    _, info = env.reset(seed=seed)
    n, q, radius = info["surface_normal"], info["surface_point"], env.config["probe_radius"]
    travel = (info["target"] - q) @ n - radius + depth
    per_step = env.config["target_speed"] * env.config["agent_dt"]  # m per step at |action| = 1
    while travel > 1e-12:
        frac = min(1.0, travel / per_step)
        env.step(-frac * n)
        travel -= frac * per_step
    f, p = [], []
    for k in range(150):
        *_, info = env.step(np.zeros(2))
        if k >= 70:
            f.append(SensorBatch.of(info).force)
            p.append(SensorBatch.of(info).position)
    f_n = float(-np.concatenate(f).mean(axis=0) @ n)
    penetration = float(-((np.concatenate(p).mean(axis=0) - q) @ n - radius))
    return f_n, penetration
