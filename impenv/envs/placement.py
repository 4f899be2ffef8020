"""Surface geometry and placement for the SlidingProbe envs (pure functions of the config).

The surface frame of an inclination ``angle`` (deg): unit tangent ``t = (cos θ, sin θ)`` and
outward unit normal ``n = (-sin θ, cos θ)``. The perception task places the surface so that the
quasi-static peak contact force magnitude with zero action is ``peak_force``; the static normal
balance ``P (z_T - z) + W_n - k_s z = 0`` with ``f_n = -k_s z`` and ``|f| = f_n sqrt(1 + μ²)``
while sliding gives the PD target's depth ``z_T`` below the surface (:func:`placement_depth`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from impenv.envs.surfaces import Surface


def surface_frame(angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit tangent t = (cos θ, sin θ) and outward normal n = (-sin θ, cos θ)."""
    a = math.radians(angle_deg)
    return np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])


def contact_params(surface: Surface, cfg: Mapping[str, Any]) -> tuple[float, float]:
    """Simulated normal stiffness (N/m) and damping (Ns/m) of the contact: the material's, or
    for a rigid surface the penalty ``rigid_contact_stiffness`` with the damping of
    ``rigid_contact_damping_ratio`` for the probe's mass."""
    if surface.rigid:
        k = float(cfg["rigid_contact_stiffness"])
        damp = 2.0 * cfg["rigid_contact_damping_ratio"] * math.sqrt(k * cfg["probe_mass"])
        return k, damp
    return float(surface.stiffness), float(surface.damping)  # type: ignore[arg-type]


def weight_force(cfg: Mapping[str, Any]) -> np.ndarray:
    """Net uncompensated weight on the probe (N, world frame)."""
    if cfg["gravity_compensation"]:
        return np.zeros(2)
    return np.array([0.0, -cfg["probe_mass"] * cfg["gravity"]])


def placement_depth(cfg: Mapping[str, Any], k_s: float, mu: float, angle: float) -> float:
    """Target gap z_T (m, < 0) at which the static contact force magnitude is ``peak_force``."""
    _, n = surface_frame(angle)
    w_n = float(weight_force(cfg) @ n)
    f_n = cfg["peak_force"] / math.sqrt(1.0 + mu * mu)
    p = cfg["p_gain"]
    return -(f_n * (p + k_s) / k_s + w_n) / p
