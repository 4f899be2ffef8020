"""SlidingProbe-v0 and SurfaceForce-v0: a PD-driven ball probe slid over a flat surface.

A 2-D reproduction (vertical plane) of the impedance-perception experiment: a 38 mm ball
end-effector under Cartesian PD control follows a target that dips below a flat rigid or soft
surface with Coulomb friction. Physics runs in pymunk; sensors sample at 2 ms through a 50 Hz
4th-order Butterworth low-pass, the agent acts every 10 ms.

Contact model (per physics step, linear-implicit so the stiff rigid contact is stable):

- Gap ``g = n·(p - q) - r`` (m): ball-to-surface distance, ``n`` the unit outward normal,
  ``q`` a point of the surface, ``r`` the ball radius; contact while ``g < 0``.
- Normal force on the probe ``f_n = max(0, -k g' - c ġ')`` (N), evaluated at the end of the
  step (backward Euler), with ``k``, ``c`` the material's stiffness and damping. Rigid surfaces
  use ``rigid_contact_stiffness`` (default 5e4 N/m: 0.036 mm at 1.8 N) and a damping ratio
  (default 0.3, restitution ≈ 0.37): at touchdown (≈ 3 cm/s normal speed) the ball bounces
  twice within ≈ 40 ms before it settles into sliding, as a real ball on a board does.
- Coulomb friction, solved like a velocity-level constraint: the tangential force that would
  stop the tangential motion this step, clipped to ``±μ f_n``. While sliding it is exactly
  ``-μ f_n`` along the sliding direction; sticking is handled without chatter.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import pymunk
from gymnasium import spaces
from gymnasium.utils import EzPickle

from impenv.contracts import FeatureLayout, ProbeTruth, SensorBatch
from impenv.envs.config import (
    check_action,
    merge_config,
    require_choice,
    require_nonnegative,
    require_positive,
    require_range,
)
from impenv.envs.sensors import ActuatorRipple, ProbeSensors
from impenv.envs.surfaces import PRESET_NAMES, PRESETS, Surface, get_surface, series_stiffness

_OBS_HIGH = np.array([1.0, 1.0, 10.0, 10.0, 100.0, 100.0, 1.0, 1.0], dtype=np.float32)


def _rate_ratio(name: str, slow: float, fast: float) -> int:
    """Integer ratio slow/fast, or ValueError naming ``name``."""
    ratio = slow / fast
    n = round(ratio)
    if n < 1 or abs(ratio - n) > 1e-6 * ratio:
        raise ValueError(f"{name} must be an integer multiple of the faster period, got {slow!r}")
    return n


def _surface_frame(angle_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit tangent t = (cos θ, sin θ) and outward normal n = (-sin θ, cos θ)."""
    a = math.radians(angle_deg)
    return np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])


#: named blocks of the observation vector (see the class docstring's table)
OBSERVATION_LAYOUT = FeatureLayout((("position", 2), ("velocity", 2), ("force", 2), ("target", 2)))


class SlidingProbeEnv(gym.Env, EzPickle):
    """A ball probe slid along a semicircular target path over a flat surface (perception task).

    The target follows the lower half of a circle (radius ``path_radius``, centre at the world
    origin, in the surface frame) from ``-R t`` through ``-R n`` to ``+R t``, with a cosine
    speed profile over ``stroke_duration`` s between two holds of ``hold_duration`` s. The
    surface is placed (from the material, PD gain and gravity) so that the quasi-static peak
    contact force magnitude ``|f|`` with zero action is ``peak_force`` (default 1.8 N, paper
    section IV). The probe sees free space -> contact -> sliding -> separation -> free space.

    **Force convention.** ``f`` is the force applied BY the probe ON the environment, as a
    wrist force/torque sensor would measure it after removing the probe's own inertia and
    weight: the negative of the contact force acting on the probe. Pressing into the surface
    gives ``n·f < 0`` (``n`` = ``info["surface_normal"]``, out of the surface toward the probe),
    and while sliding the tangential part points along the sliding direction.

    **Control.** ``F = P (x_T - x) + D (xdot_T - xdot) + ripple (+ m g if gravity compensation)``
    with the noise-free state, applied at the physics rate. With ``gravity_compensation=True``
    (default) the controller cancels the probe's weight exactly; otherwise the probe sags by
    ``m g / P`` and the placement accounts for it.

    ## Action space
    ``Box(-1, 1, (2,), float32)``: offset of the PD target from the scripted path,
    ``x_T = path(t) + action * action_scale`` (m, world frame, default scale 0.01 m). Zero
    action reproduces the paper's experiment. Finite out-of-range actions are clipped to
    [-1, 1]; NaN/inf raise ``ValueError``.

    ## Observation space
    ``Box(float32, (8,))``, values clipped to the bounds:

    | idx | observation                              | unit | bound |
    |-----|------------------------------------------|------|-------|
    | 0-1 | filtered probe position p_x, p_y         | m    | ±1    |
    | 2-3 | velocity v_x, v_y (difference of the last two filtered positions) | m/s | ±10 |
    | 4-5 | filtered force f_x, f_y (probe on environment) | N | ±100 |
    | 6-7 | PD target x_T, y_T                       | m    | ±1    |

    ## Reward
    ``-tracking_weight * |p - x_T|`` (``tracking_weight`` in 1/m; for completeness only).

    ## Episode
    Never terminates; truncated by the registration (``max_episode_steps=650``: 6.5 s). The default
    5.5 s stroke slides the probe at ≈ 4.5 cm/s with ≈ 1.4 s (rigid) to 1.8 s (sponge) of
    contact, the paper's Fig. 7 contact spans; touchdown and lift-off stay sharp events.

    ## Info (ground truth)
    ``surface_normal`` (2,), ``surface_tangent`` (2,), ``surface_point`` (2,) m, ``gap`` m,
    ``in_contact``, ``stiffness`` (the simulated contact stiffness in series with the 700 N/m
    virtual soft finger, N/m: what impedance perception should read; 690.3 for the 5e4 N/m
    "rigid" contact, 189.6 for the sponge), ``surface_stiffness`` (N/m, inf for rigid),
    ``contact_stiffness`` (simulated penalty stiffness, N/m), ``friction`` μ, ``material``,
    ``angle`` (deg), ``contact_event``, ``separation_event`` and ``events`` (list of
    (time s, "contact"|"separation") with times interpolated from the gap crossing zero),
    ``force_true`` (2,) N, ``reward_terms``, ``sensor`` (an :class:`impenv.contracts.SensorBatch`
    with ``t``, ``position``, ``force``, ``position_raw``, ``force_raw``) and ``truth`` (an
    :class:`impenv.contracts.ProbeTruth`, per sensor sample: ``position``, ``velocity``,
    ``force``, ``gap``, ``target``). ``observation_layout`` names the observation blocks
    ``position``, ``velocity``, ``force``, ``target``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 100}

    @classmethod
    def default_config(cls) -> dict[str, Any]:
        """Defaults (SI units) shared by both tasks plus the perception task's own keys."""
        return {
            "probe_mass": 0.1,  # kg, effective mass of the probe/robot
            "probe_radius": 0.019,  # m (38 mm ball)
            "p_gain": 200.0,  # N/m, Cartesian PD stiffness
            "d_gain": 2.0,  # Ns/m, Cartesian PD damping
            "gravity": 9.81,  # m/s^2 along -y (vertical plane)
            "gravity_compensation": True,  # controller cancels m g exactly
            "physics_dt": 1e-3,  # s
            "sensor_dt": 2e-3,  # s (impedance-perception period)
            "agent_dt": 1e-2,  # s (surface-estimation period)
            "rigid_contact_stiffness": 5e4,  # N/m, penalty stiffness of "rigid" surfaces
            "rigid_contact_damping_ratio": 0.3,  # rigid penalty contact (restitution ≈ 0.37)
            "ripple_std": 0.02,  # N per axis, actuator force ripple
            "ripple_cutoff": 20.0,  # Hz, ripple bandwidth
            "encoder_resolution": 1e-5,  # m, position quantum (0: none)
            "force_noise_std": 0.015,  # N per axis, force sensor noise
            "filter_cutoff": 50.0,  # Hz, Butterworth low-pass on position and force
            "filter_order": 4,
            "finger_stiffness": 700.0,  # N/m, virtual soft finger for info["stiffness"]
            "peak_force": 1.8,  # N, placement: peak |f| with zero action
            "path_radius": 0.05,  # m, semicircle radius
            "stroke_duration": 5.5,  # s, duration of the semicircle (≈ 4.5 cm/s while sliding)
            "hold_duration": 0.5,  # s, rest before and after the stroke
            "action_scale": 0.01,  # m, target offset per unit action
            "tracking_weight": 100.0,  # 1/m
        }

    def __init__(
        self,
        render_mode: str | None = None,
        surface: str | Surface = "acrylic",
        angle: float = 0.0,
        config: dict[str, Any] | None = None,
    ) -> None:
        EzPickle.__init__(self, render_mode, surface, angle, config)
        if render_mode is not None:
            require_choice("render_mode", render_mode, self.metadata["render_modes"])
        self.render_mode = render_mode
        self.config = merge_config(self.default_config(), config)
        self._validate_config(self.config)
        self._surface_arg = surface
        self._angle_arg = angle
        self._check_task_args(surface, angle)
        c = self.config
        self._n_sub = _rate_ratio("agent_dt", c["agent_dt"], c["physics_dt"])
        self._n_per_sample = _rate_ratio("sensor_dt", c["sensor_dt"], c["physics_dt"])
        _rate_ratio("agent_dt", c["agent_dt"], c["sensor_dt"])
        self._n_samples = self._n_sub // self._n_per_sample
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Box(-_OBS_HIGH, _OBS_HIGH, dtype=np.float32)
        self.observation_layout = OBSERVATION_LAYOUT
        self._canvas = None
        self._space: pymunk.Space | None = None
        self._set_surface(get_surface("acrylic") if surface is None else surface, angle or 0.0)

    # ----------------------------------------------------------------- configuration
    @staticmethod
    def _validate_config(c: dict[str, Any]) -> None:
        for key in (
            "probe_mass",
            "probe_radius",
            "p_gain",
            "physics_dt",
            "sensor_dt",
            "agent_dt",
            "rigid_contact_stiffness",
            "ripple_cutoff",
            "filter_cutoff",
            "finger_stiffness",
        ):
            require_positive(key, c[key])
        for key in (
            "d_gain",
            "gravity",
            "rigid_contact_damping_ratio",
            "ripple_std",
            "encoder_resolution",
            "force_noise_std",
        ):
            require_nonnegative(key, c[key])
        order = c["filter_order"]
        if isinstance(order, bool) or not isinstance(order, int | np.integer) or order < 1:
            raise ValueError(f"filter_order must be an integer >= 1, got {order!r}")
        if not isinstance(c["gravity_compensation"], bool):
            raise ValueError(
                f"gravity_compensation must be True or False, got {c['gravity_compensation']!r}"
            )
        if c["physics_dt"] > 1e-3 + 1e-12:
            raise ValueError(f"physics_dt must be <= 1e-3 s (1 kHz), got {c['physics_dt']!r}")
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

    def _check_task_args(self, surface: Any, angle: Any) -> None:
        c = self.config
        get_surface(surface)
        require_range("angle", angle, -90.0, 90.0)
        for key in ("peak_force", "path_radius", "stroke_duration", "action_scale"):
            require_positive(key, c[key])
        for key in ("hold_duration", "tracking_weight"):
            require_nonnegative(key, c[key])
        k_s = self._contact_params(get_surface(surface))[0]
        mu = get_surface(surface).friction
        z_t = self._placement_depth(k_s, mu, float(angle))
        if -z_t >= c["path_radius"]:
            raise ValueError(
                f"path_radius must exceed the required target depth {-z_t:.4f} m "
                f"(peak_force {c['peak_force']} N on this surface), got {c['path_radius']!r}"
            )

    def _contact_params(self, surface: Surface) -> tuple[float, float]:
        """Simulated normal stiffness (N/m) and damping (Ns/m) of the contact."""
        c = self.config
        if surface.rigid:
            k = float(c["rigid_contact_stiffness"])
            damp = 2.0 * c["rigid_contact_damping_ratio"] * math.sqrt(k * c["probe_mass"])
            return k, damp
        return float(surface.stiffness), float(surface.damping)  # type: ignore[arg-type]

    def _weight_force(self) -> np.ndarray:
        """Net uncompensated weight on the probe (N, world frame)."""
        c = self.config
        if c["gravity_compensation"]:
            return np.zeros(2)
        return np.array([0.0, -c["probe_mass"] * c["gravity"]])

    def _placement_depth(self, k_s: float, mu: float, angle: float) -> float:
        """Target gap z_T (m, < 0) at which the static contact force magnitude is peak_force.

        Static normal balance: P (z_T - z) + W_n - k_s z = 0 with f_n = -k_s z and
        |f| = f_n sqrt(1 + μ²) while sliding.
        """
        c = self.config
        _, n = _surface_frame(angle)
        w_n = float(self._weight_force() @ n)
        f_n = c["peak_force"] / math.sqrt(1.0 + mu * mu)
        p = c["p_gain"]
        return -(f_n * (p + k_s) / k_s + w_n) / p

    def _set_surface(self, surface: str | Surface, angle: float) -> None:
        """Fix material, orientation and placement (surface point q) for the episode."""
        self.surface = get_surface(surface)
        self.angle = float(angle)
        self._t_vec, self._n_vec = _surface_frame(self.angle)
        self._k, self._c = self._contact_params(self.surface)
        self._q = self._surface_point()

    def _surface_point(self) -> np.ndarray:
        """Point q of the surface (m): the peak-force placement below the path centre."""
        z_t = self._placement_depth(self._k, self.surface.friction, self.angle)
        r = self.config["path_radius"] + self.config["probe_radius"] + z_t
        return -r * self._n_vec

    # ----------------------------------------------------------------- target
    def _path(self, t: float) -> tuple[float, float, float, float]:
        """Scripted target position (m) and velocity (m/s) at time t (s)."""
        c = self.config
        tau = (t - c["hold_duration"]) / c["stroke_duration"]
        if tau <= 0.0:
            tau, dphi = 0.0, 0.0
        elif tau >= 1.0:
            tau, dphi = 1.0, 0.0
        else:
            dphi = 0.5 * math.pi**2 * math.sin(math.pi * tau) / c["stroke_duration"]
        phi = math.pi + 0.5 * math.pi * (1.0 - math.cos(math.pi * tau))
        radius = c["path_radius"]
        (tx, ty), (nx, ny) = self._t_vec, self._n_vec
        cp, sp = math.cos(phi), math.sin(phi)
        x = radius * (cp * tx + sp * nx)
        y = radius * (cp * ty + sp * ny)
        vx = radius * dphi * (-sp * tx + cp * nx)
        vy = radius * dphi * (-sp * ty + cp * ny)
        return x, y, vx, vy

    def _initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Probe position (m) and target (m) at t = 0: at rest at the PD equilibrium."""
        x, y, _, _ = self._path(0.0)
        target = np.array([x, y])
        return target + self._weight_force() / self.config["p_gain"], target

    def _targets(self, action: np.ndarray) -> list[tuple[float, float, float, float]]:
        """Target position/velocity at the sub-step boundaries of this step (n_sub + 1)."""
        ox, oy = (action * self.config["action_scale"]).tolist()
        dt = self.config["physics_dt"]
        out = []
        for j in range(self._n_sub + 1):
            x, y, vx, vy = self._path(self._time + j * dt)
            out.append((x + ox, y + oy, vx, vy))
        return out

    # ----------------------------------------------------------------- gym API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a new episode; ``seed`` seeds ``self.np_random``.

        No reset options are accepted: ``options`` must be ``None`` or empty, any key raises
        ``ValueError`` (so typos are not silently ignored).
        """
        unknown = sorted(str(k) for k in (options or {}))
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; allowed: [] (none)")
        super().reset(seed=seed)
        self._reset_task()
        c = self.config
        self._time = 0.0
        self._step_count = 0
        p0, target = self._initial_state()
        self._target = target
        # pymunk space rebuilt on every reset so replays are exact
        space = pymunk.Space()
        space.gravity = (0.0, -c["gravity"])
        body = pymunk.Body(c["probe_mass"], math.inf)
        body.position = (float(p0[0]), float(p0[1]))
        shape = pymunk.Circle(body, c["probe_radius"])
        space.add(body, shape)
        self._space, self._body = space, body
        self._comp = c["probe_mass"] * c["gravity"] if c["gravity_compensation"] else 0.0
        self._ripple = ActuatorRipple(
            c["ripple_std"], c["ripple_cutoff"], 1.0 / c["physics_dt"], axes=2
        )
        self._ripple.reset(self.np_random)
        self._sensors = ProbeSensors(
            c["encoder_resolution"],
            c["force_noise_std"],
            c["filter_cutoff"],
            1.0 / c["sensor_dt"],
            order=c["filter_order"],
        )
        self._gap = float(self._n_vec @ (p0 - self._q)) - c["probe_radius"]
        self._force_true = np.zeros(2)
        sensor = self._sensors.reset(p0, self._force_true, self.np_random)
        sensor["t"] = np.zeros(1)
        self._last_filtered = sensor["position"][-1].copy()
        self._velocity_obs = np.zeros(2)
        truth = {
            "position": p0[None, :].copy(),
            "velocity": np.zeros((1, 2)),
            "force": np.zeros((1, 2)),
            "gap": np.array([self._gap]),
            "target": target[None, :].copy(),
        }
        info = self._info(sensor, truth, [], {})
        self._last_sensor = sensor
        if self.render_mode == "human":
            self.render()
        return self._obs(sensor), info

    def _reset_task(self) -> None:
        """Per-episode task set-up (the perception task has a fixed surface)."""

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._space is None:
            raise RuntimeError("call reset() before step()")
        a = check_action(action, (2,))
        targets = self._targets(a)
        sensor, truth, events = self._simulate(targets)
        self._step_count += 1
        reward, terms = self._reward(a, truth)
        info = self._info(sensor, truth, events, terms)
        self._last_sensor = sensor
        if self.render_mode == "human":
            self.render()
        return self._obs(sensor), reward, False, False, info

    def _simulate(
        self, targets: list[tuple[float, float, float, float]]
    ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], list[tuple[float, str]]]:
        """Advance one agent step at the physics rate; return sensor, truth and events."""
        c = self.config
        dt = c["physics_dt"]
        m = c["probe_mass"]
        kp, kd = c["p_gain"], c["d_gain"]
        r = c["probe_radius"]
        k, damp = self._k, self._c
        mu = self.surface.friction
        (tx, ty), (nx, ny) = self._t_vec.tolist(), self._n_vec.tolist()
        qx, qy = self._q.tolist()
        gy = -c["gravity"]
        comp = self._comp
        lin = 1.0 + (k * dt + damp) * dt / m
        kdt_c = k * dt + damp
        ripple = self._ripple.sample(self._n_sub, self.np_random).tolist()
        body, space = self._body, self._space
        x, y = body.position
        vx, vy = body.velocity
        gap = self._gap
        events: list[tuple[float, str]] = []
        samples: list[tuple[float, ...]] = []
        t0 = self._time
        cfx = cfy = 0.0
        for j in range(self._n_sub):
            xt, yt, vxt, vyt = targets[j]
            fx = kp * (xt - x) + kd * (vxt - vx) + ripple[j][0]
            fy = kp * (yt - y) + kd * (vyt - vy) + ripple[j][1] + comp
            # free (contact-less) velocity at the end of the step, symplectic Euler as pymunk
            vfx = vx + dt * fx / m
            vfy = vy + dt * (fy / m + gy)
            vfz = nx * vfx + ny * vfy
            z = nx * (x - qx) + ny * (y - qy) - r
            fn = ft = 0.0
            if z + dt * vfz < 0.0:
                fn = (-k * z - kdt_c * vfz) / lin
                if fn > 0.0:
                    # Coulomb: the force that stops tangential motion, clipped to ±μ f_n
                    vft = tx * vfx + ty * vfy
                    ft = -m * vft / dt
                    fmax = mu * fn
                    ft = fmax if ft > fmax else (-fmax if ft < -fmax else ft)
                else:
                    fn = 0.0
            cfx = fn * nx + ft * tx
            cfy = fn * ny + ft * ty
            body.force = (fx + cfx, fy + cfy)
            space.step(dt)
            x, y = body.position
            vx, vy = body.velocity
            new_gap = nx * (x - qx) + ny * (y - qy) - r
            t_end = t0 + (j + 1) * dt
            if (gap >= 0.0) != (new_gap >= 0.0):
                t_ev = t_end - dt + dt * gap / (gap - new_gap)
                events.append((t_ev, "contact" if new_gap < 0.0 else "separation"))
            gap = new_gap
            if (j + 1) % self._n_per_sample == 0:
                samples.append((t_end, x, y, vx, vy, -cfx, -cfy, gap, *targets[j + 1][:2]))
        self._time = t0 + self._n_sub * dt
        self._gap = gap
        self._force_true = np.array([-cfx, -cfy])
        self._target = np.array(targets[-1][:2])
        arr = np.array(samples)
        truth = {
            "position": arr[:, 1:3],
            "velocity": arr[:, 3:5],
            "force": arr[:, 5:7],
            "gap": arr[:, 7],
            "target": arr[:, 8:10],
        }
        sensor = self._sensors.measure(truth["position"], truth["force"], self.np_random)
        sensor["t"] = arr[:, 0]
        return sensor, truth, events

    def _reward(
        self, action: np.ndarray, truth: dict[str, np.ndarray]
    ) -> tuple[float, dict[str, float]]:
        err = float(np.linalg.norm(truth["position"][-1] - self._target))
        terms = {"tracking": -self.config["tracking_weight"] * err}
        return float(sum(terms.values())), terms

    def _obs(self, sensor: dict[str, np.ndarray]) -> np.ndarray:
        pos = sensor["position"]
        if len(pos) >= 2:
            vel = (pos[-1] - pos[-2]) / self.config["sensor_dt"]
        elif self._step_count > 0:
            vel = (pos[-1] - self._last_filtered) / self.config["sensor_dt"]
        else:
            vel = np.zeros(2)
        self._last_filtered = pos[-1].copy()
        obs = np.concatenate([pos[-1], vel, sensor["force"][-1], self._target])
        return np.clip(obs, -_OBS_HIGH, _OBS_HIGH).astype(np.float32)

    def _info(
        self,
        sensor: dict[str, np.ndarray],
        truth: dict[str, np.ndarray],
        events: list[tuple[float, str]],
        terms: dict[str, float],
    ) -> dict[str, Any]:
        kinds = [e[1] for e in events]
        return {
            "surface_normal": self._n_vec.copy(),
            "surface_tangent": self._t_vec.copy(),
            "surface_point": self._q.copy(),
            "gap": self._gap,
            "in_contact": bool(self._gap < 0.0),
            "stiffness": series_stiffness(self._k, self.config["finger_stiffness"]),
            "surface_stiffness": self.surface.nominal_stiffness,
            "contact_stiffness": self._k,
            "friction": self.surface.friction,
            "material": self.surface.name,
            "angle": self.angle,
            "contact_event": "contact" in kinds,
            "separation_event": "separation" in kinds,
            "events": events,
            "force_true": self._force_true.copy(),
            "target": self._target.copy(),
            "time": self._time,
            "reward_terms": terms,
            "sensor": SensorBatch(**sensor),
            "truth": ProbeTruth(t=sensor["t"], **truth),
        }

    # ----------------------------------------------------------------- rendering
    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; set it at construction")
            return None
        if self._space is None:
            raise RuntimeError("call reset() before render()")
        if self._canvas is not None and self.render_mode == "human":
            display = self._canvas._pg.display
            if not display.get_init() or display.get_surface() is not self._canvas.window:
                self._canvas = None  # another window closed the shared pygame display
        if self._canvas is None:
            from impenv.envs.rendering import Canvas

            half = 0.1
            cx, cy = self._view_center()
            self._canvas = Canvas(
                self.render_mode,
                (cx - half, cx + half, cy - half, cy + half),
                size=(500, 500),
                fps=self.metadata["render_fps"],
                title=type(self).__name__,
            )
        cv = self._canvas
        cv.clear()
        t, n, q = self._t_vec, self._n_vec, self._q
        colors = {"acrylic": (150, 200, 230), "file": (120, 120, 130), "sponge": (235, 210, 90)}
        color = colors.get(self.surface.name, (170, 170, 170))
        cv.polygon(
            np.array([q - 1.0 * t, q + 1.0 * t, q + 1.0 * t - 0.5 * n, q - 0.5 * n - t]), color
        )
        cv.line(q - 1.0 * t, q + 1.0 * t, (40, 40, 40), 2)
        self._render_path(cv)
        cv.circle(self._target, 0.003, (220, 40, 40))
        pos = np.array(self._body.position)
        cv.circle(pos, self.config["probe_radius"], (240, 240, 240))
        cv.circle(pos, self.config["probe_radius"], (30, 30, 30), 2)
        f = self._last_sensor["force"][-1]
        contact_pt = pos - self.config["probe_radius"] * n
        cv.arrow(contact_pt, 0.02 * f, (20, 120, 20))
        return cv.present()

    def _view_center(self) -> tuple[float, float]:
        return 0.0, -0.3 * self.config["path_radius"]

    def _render_path(self, cv: Any) -> None:
        duration = 2 * self.config["hold_duration"] + self.config["stroke_duration"]
        pts = np.array([self._path(s)[:2] for s in np.linspace(0.0, duration, 80)])
        cv.polyline(pts, (200, 120, 120), width=1)

    def close(self) -> None:
        if self._canvas is not None:
            self._canvas.close()
            self._canvas = None


class SurfaceForceEnv(SlidingProbeEnv):
    """Polishing-style task: hold a normal force while sliding at a set speed on a hidden surface.

    Each episode draws the material from ``materials`` and the orientation uniformly from
    ``angle_range`` (deg) with ``self.np_random``, unless ``surface`` / ``angle`` are given;
    neither is in the observation (``info`` has them as ground truth). The probe starts at rest
    ``initial_gap`` m above the surface, ``start_offset`` m before the view centre along the
    surface, with the PD target on it: the agent's job is the force regulation in contact.

    ## Action space
    ``Box(-1, 1, (2,), float32)``: PD-target velocity command in the world frame,
    ``xdot_T = action * target_speed`` (m/s, default 0.1 m/s), integrated over the step. The
    target is kept within ``max_target_offset`` m (default 0.03 m) of the probe, so the PD
    force cannot wind up beyond ``p_gain * max_target_offset`` (6 N). Out-of-range actions are
    clipped; NaN/inf raise ``ValueError``.

    ## Observation space
    As :class:`SlidingProbeEnv` (filtered position, velocity, filtered force, PD target).

    ## Reward
    ``r = -w_f |f_n - f_ref| / f_ref - w_v |v_t - v_ref| / v_ref - w_a |a|²`` with the true
    normal force ``f_n = -n·f`` (N, 0 in free space), the tangential velocity ``v_t = t·v``
    (m/s, ``t`` = ``info["surface_tangent"]``), set points ``force_setpoint`` (1.0 N) and
    ``speed_setpoint`` (0.02 m/s). Terms in ``info["reward_terms"]``.

    ## Episode
    Never terminates; truncated by the registration (``max_episode_steps=500``: 5 s).
    """

    @classmethod
    def default_config(cls) -> dict[str, Any]:
        cfg = super().default_config()
        for key in ("peak_force", "path_radius", "stroke_duration", "hold_duration"):
            cfg.pop(key)
        for key in ("action_scale", "tracking_weight"):
            cfg.pop(key)
        cfg.update(
            {
                "force_setpoint": 1.0,  # N, normal force set point
                "speed_setpoint": 0.02,  # m/s, tangential sliding speed set point (along +t)
                "target_speed": 0.1,  # m/s, target velocity per unit action
                "max_target_offset": 0.03,  # m, target leash around the probe
                "initial_gap": 0.003,  # m, ball-surface distance at reset
                "start_offset": 0.05,  # m, start position before the view centre along t
                "materials": PRESET_NAMES,  # drawn uniformly per episode
                "angle_range": (-30.0, 30.0),  # deg, orientation drawn uniformly per episode
                "force_weight": 1.0,
                "speed_weight": 0.5,
                "action_weight": 0.05,
            }
        )
        return cfg

    def __init__(
        self,
        render_mode: str | None = None,
        surface: str | Surface | None = None,
        angle: float | None = None,
        config: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(render_mode=render_mode, surface=surface, angle=angle, config=config)

    def _check_task_args(self, surface: Any, angle: Any) -> None:
        c = self.config
        if surface is not None:
            get_surface(surface)
        if angle is not None:
            require_range("angle", angle, -90.0, 90.0)
        for key in ("force_setpoint", "speed_setpoint", "target_speed", "max_target_offset"):
            require_positive(key, c[key])
        for key in ("initial_gap", "force_weight", "speed_weight", "action_weight"):
            require_nonnegative(key, c[key])
        if not np.isfinite(c["start_offset"]):
            raise ValueError(f"start_offset must be finite, got {c['start_offset']!r}")
        materials = tuple(c["materials"])
        if not materials:
            raise ValueError("materials must be a non-empty sequence of preset names")
        for name in materials:
            require_choice("materials", name, PRESETS)
        lo, hi = (float(v) for v in c["angle_range"])
        require_range("angle_range", [lo, hi], -90.0, 90.0)
        if lo > hi:
            raise ValueError(f"angle_range must be (low, high) with low <= high, got {(lo, hi)}")

    def _surface_point(self) -> np.ndarray:
        return np.zeros(2)  # the surface passes through the world origin

    def _reset_task(self) -> None:
        c = self.config
        if self._surface_arg is None:
            names = tuple(c["materials"])
            surface = names[int(self.np_random.integers(len(names)))]
        else:
            surface = self._surface_arg
        if self._angle_arg is None:
            lo, hi = (float(v) for v in c["angle_range"])
            angle = float(self.np_random.uniform(lo, hi))
        else:
            angle = float(self._angle_arg)
        self._set_surface(surface, angle)

    def _initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        c = self.config
        p0 = (
            self._q
            + (c["probe_radius"] + c["initial_gap"]) * self._n_vec
            - c["start_offset"] * self._t_vec
        )
        return p0, p0 - self._weight_force() / c["p_gain"]

    def _targets(self, action: np.ndarray) -> list[tuple[float, float, float, float]]:
        c = self.config
        agent_dt, dt = c["agent_dt"], c["physics_dt"]
        start = self._target
        end = start + action * c["target_speed"] * agent_dt
        probe = np.array(self._body.position)
        off = end - probe
        dist = float(np.linalg.norm(off))
        if dist > c["max_target_offset"]:
            end = probe + off * (c["max_target_offset"] / dist)
        end = np.clip(end, -0.9, 0.9)
        vx, vy = ((end - start) / agent_dt).tolist()
        sx, sy = start.tolist()
        return [(sx + vx * j * dt, sy + vy * j * dt, vx, vy) for j in range(self._n_sub + 1)]

    def _reward(
        self, action: np.ndarray, truth: dict[str, np.ndarray]
    ) -> tuple[float, dict[str, float]]:
        c = self.config
        f_n = float(-truth["force"][-1] @ self._n_vec)
        v_t = float(truth["velocity"][-1] @ self._t_vec)
        terms = {
            "force": -c["force_weight"] * abs(f_n - c["force_setpoint"]) / c["force_setpoint"],
            "speed": -c["speed_weight"] * abs(v_t - c["speed_setpoint"]) / c["speed_setpoint"],
            "action": -c["action_weight"] * float(action @ action),
        }
        return float(sum(terms.values())), terms

    def _view_center(self) -> tuple[float, float]:
        return 0.0, 0.0

    def _render_path(self, cv: Any) -> None:
        return None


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
