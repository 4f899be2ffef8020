"""Configuration of the SlidingProbe envs: the declarative parameter tables and the checks
that span several keys or the task arguments (SI units; bounds in the rules).

:data:`SHARED_CONFIG` holds the physics, control and sensor keys of both probe envs
(:class:`~impenv.envs.sliding_probe.SlidingProbeEnv` and
:class:`~impenv.envs.surface_force.SurfaceForceEnv`), :data:`PROBE_CONFIG` the perception
task's own keys. :func:`check_probe_config` adds the Nyquist limits and the explicit PD
integrator's stability on top of the tables' per-key rules; :func:`check_perception_task`
checks a perception task's surface and inclination against the stroke.
"""

from __future__ import annotations

import math
from typing import Any

from impenv._checks import check_range
from impenv.envs.config import Flag, Integer, Param, Real
from impenv.envs.placement import contact_params, placement_depth
from impenv.envs.surfaces import Surface, get_surface

MIN_CUTOFF_HZ = 0.1  # lowest filter/ripple cutoff: bounds the ripple's burn-in and response

#: Config keys shared by SlidingProbe and SurfaceForce (SI units; bounds in the rules).
SHARED_CONFIG: dict[str, Param] = {
    "probe_mass": Param(0.1, Real(1e-3, 100.0), "kg, effective mass of the probe/robot"),
    "probe_radius": Param(0.019, Real(1e-3, 0.5), "m (38 mm ball)"),
    "p_gain": Param(200.0, Real(0.0, 1e6, low_open=True), "N/m, Cartesian PD stiffness"),
    "d_gain": Param(2.0, Real(0.0, 1e4), "Ns/m, Cartesian PD damping"),
    "gravity": Param(9.81, Real(0.0, 100.0), "m/s², along -y (vertical plane)"),
    "gravity_compensation": Param(True, Flag(), "the controller cancels m g exactly"),
    "physics_dt": Param(1e-3, Real(1e-5, 1e-3), "s"),
    "sensor_dt": Param(2e-3, Real(1e-5, 0.1), "s (impedance-perception period)"),
    "agent_dt": Param(1e-2, Real(1e-5, 1.0), "s (surface-estimation period)"),
    "rigid_contact_stiffness": Param(
        5e4, Real(0.0, 1e8, low_open=True), "N/m, penalty stiffness of rigid surfaces"
    ),
    "rigid_contact_damping_ratio": Param(0.3, Real(0.0, 10.0), "of the rigid penalty contact"),
    "ripple_std": Param(0.02, Real(0.0, 10.0), "N per axis, actuator force ripple"),
    "ripple_cutoff": Param(20.0, Real(MIN_CUTOFF_HZ, 1e5), "Hz, ripple bandwidth"),
    "encoder_resolution": Param(1e-5, Real(0.0, 1e-2), "m, position quantum (0: none)"),
    "force_noise_std": Param(0.015, Real(0.0, 10.0), "N per axis, force sensor noise"),
    "filter_cutoff": Param(50.0, Real(MIN_CUTOFF_HZ, 1e5), "Hz, Butterworth low-pass"),
    "filter_order": Param(4, Integer(1, 8), "of the Butterworth low-pass"),
    "finger_stiffness": Param(
        700.0, Real(0.0, 1e9, low_open=True), "N/m, virtual soft finger for info['stiffness']"
    ),
}
#: SlidingProbe's own keys.
PROBE_CONFIG: dict[str, Param] = {
    "peak_force": Param(1.8, Real(0.0, 100.0, low_open=True), "N, peak |f| with zero action"),
    "path_radius": Param(0.05, Real(0.0, 0.5, low_open=True), "m, semicircle radius"),
    "stroke_duration": Param(5.5, Real(0.0, 1e3, low_open=True), "s, of the semicircle"),
    "hold_duration": Param(0.5, Real(0.0, 1e3), "s, rest before and after the stroke"),
    "action_scale": Param(0.01, Real(0.0, 0.1, low_open=True), "m, target offset per action"),
    "tracking_weight": Param(100.0, Real(0.0, 1e6), "1/m"),
}


def check_probe_config(c: dict[str, Any]) -> None:
    """Cross-key checks on top of the tables' rules: Nyquist limits and the explicit PD
    integrator's stability (ValueError naming the key and the limit)."""
    if c["filter_cutoff"] >= 0.5 / c["sensor_dt"]:
        raise ValueError(
            f"filter_cutoff must be below the sensor Nyquist frequency "
            f"{0.5 / c['sensor_dt']} Hz, got {c['filter_cutoff']!r}"
        )
    if c["ripple_cutoff"] >= 0.5 / c["physics_dt"]:
        raise ValueError(
            f"ripple_cutoff must be below the physics Nyquist frequency "
            f"{0.5 / c['physics_dt']} Hz, got {c['ripple_cutoff']!r}"
        )
    m, dt = c["probe_mass"], c["physics_dt"]
    omega_dt = math.sqrt(c["p_gain"] / m) * dt
    if omega_dt >= 1.0:
        raise ValueError(
            f"unstable physics: sqrt(p_gain / probe_mass) * physics_dt = {omega_dt:.3g} must "
            f"be < 1 (p_gain < {m / dt**2:.4g} N/m for probe_mass={m}, physics_dt={dt}); got "
            f"p_gain={c['p_gain']!r}"
        )
    rate_dt = c["d_gain"] * dt / m
    if rate_dt >= 1.0:
        raise ValueError(
            f"unstable physics: d_gain * physics_dt / probe_mass = {rate_dt:.3g} must be < 1 "
            f"(d_gain < {m / dt:.4g} Ns/m for probe_mass={m}, physics_dt={dt}); got d_gain="
            f"{c['d_gain']!r}"
        )


def check_perception_task(c: dict[str, Any], surface: str | Surface, angle: Any) -> None:
    """The perception task's surface (a preset name or :class:`Surface`) and inclination
    ``angle`` (deg, in (-90, 90)): the PD target must reach the peak-force depth below the
    surface within the stroke's ``path_radius`` (ValueError otherwise)."""
    get_surface(surface)
    angle = check_range("angle", angle, -90.0, 90.0, unit="deg", low_open=True, high_open=True)
    k_s = contact_params(get_surface(surface), c)[0]
    mu = get_surface(surface).friction
    z_t = placement_depth(c, k_s, mu, angle)
    if -z_t >= c["path_radius"]:
        raise ValueError(
            f"path_radius must exceed the required target depth {-z_t:.4f} m "
            f"(peak_force {c['peak_force']} N on this surface), got {c['path_radius']!r}"
        )
