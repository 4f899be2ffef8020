"""The perception task's scripted PD target: a semicircular stroke over the surface.

The target follows the lower half of a circle of radius ``path_radius`` centred at the world
origin, in the surface frame (unit tangent ``t``, outward normal ``n``): from ``-R t`` through
``-R n`` to ``+R t``, with a cosine speed profile over ``stroke_duration`` s between two holds
of ``hold_duration`` s (config keys of :data:`impenv.envs.probe_config.PROBE_CONFIG`).
Positions m, velocities m/s, times s.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np


def stroke_target(
    c: Mapping[str, Any], tangent: np.ndarray, normal: np.ndarray, t: float
) -> tuple[float, float, float, float]:
    """Target position x, y (m) and velocity vx, vy (m/s) at time ``t`` (s)."""
    tau = (t - c["hold_duration"]) / c["stroke_duration"]
    if tau <= 0.0:
        tau, dphi = 0.0, 0.0
    elif tau >= 1.0:
        tau, dphi = 1.0, 0.0
    else:
        dphi = 0.5 * math.pi**2 * math.sin(math.pi * tau) / c["stroke_duration"]
    phi = math.pi + 0.5 * math.pi * (1.0 - math.cos(math.pi * tau))
    radius = c["path_radius"]
    (tx, ty), (nx, ny) = tangent, normal
    cp, sp = math.cos(phi), math.sin(phi)
    x = radius * (cp * tx + sp * nx)
    y = radius * (cp * ty + sp * ny)
    vx = radius * dphi * (-sp * tx + cp * nx)
    vy = radius * dphi * (-sp * ty + cp * ny)
    return x, y, vx, vy


def stroke_outline(
    c: Mapping[str, Any], tangent: np.ndarray, normal: np.ndarray, points: int = 80
) -> np.ndarray:
    """``points`` target positions (points, 2) m evenly spaced in time over the episode's
    script (hold, stroke, hold)."""
    duration = 2 * c["hold_duration"] + c["stroke_duration"]
    times = np.linspace(0.0, duration, points)
    return np.array([stroke_target(c, tangent, normal, s)[:2] for s in times])
