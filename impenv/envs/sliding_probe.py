"""SlidingProbe-v0: a PD-driven ball probe slid over a flat surface (perception task).

A 2-D reproduction (vertical plane) of the impedance-perception experiment: a 38 mm ball
end-effector under Cartesian PD control follows a target that dips below a flat rigid or soft
surface with Coulomb friction. Physics runs in pymunk with the contact model of
:mod:`impenv.envs.contact`; the surface placement is :mod:`impenv.envs.placement`, the scripted
target :mod:`impenv.envs.probe_stroke`, the config tables and their checks
:mod:`impenv.envs.probe_config`; sensors sample at 2 ms through a 50 Hz 4th-order Butterworth
low-pass (:mod:`impenv.envs.sensors`), the agent acts every 10 ms. The polishing task
:class:`impenv.envs.surface_force.SurfaceForceEnv` subclasses this env. Drawing is
:func:`impenv.envs.rendering.draw_probe_scene`.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import pymunk
from gymnasium import spaces

from impenv._checks import check_choice
from impenv.contracts import FeatureLayout, ProbeTruth, SensorBatch
from impenv.envs.config import (
    NonFiniteStateError,
    Param,
    bounded_ratio,
    check_action,
    defaults,
    merge_config,
    validate,
)
from impenv.envs.contact import PenaltyContact
from impenv.envs.placement import contact_params, placement_depth, surface_frame, weight_force
from impenv.envs.probe_config import (
    PROBE_CONFIG,
    SHARED_CONFIG,
    check_perception_task,
    check_probe_config,
)
from impenv.envs.probe_stroke import stroke_outline, stroke_target
from impenv.envs.rendering import (
    FRAME_SIZE,
    RenderView,
    Viewer,
    draw_probe_path,
    draw_probe_scene,
)
from impenv.envs.replay import EpisodeReplay
from impenv.envs.sensors import ActuatorRipple, ProbeSensors
from impenv.envs.surfaces import Surface, get_surface, series_stiffness

_OBS_HIGH = np.array([1.0, 1.0, 10.0, 10.0, 100.0, 100.0, 1.0, 1.0], dtype=np.float32)
_MAX_SUBSTEPS = 1000  # physics steps per agent step (bounds the per-step arrays)
VIEW_HALF_WIDTH = 0.1  # m, half the side of the square world region the frames show

#: named blocks of the observation vector (see the class docstring's table)
OBSERVATION_LAYOUT = FeatureLayout((("position", 2), ("velocity", 2), ("force", 2), ("target", 2)))


class SlidingProbeEnv(EpisodeReplay, gym.Env):
    """A ball probe slid along a semicircular target path over a flat surface (perception task).

    The target follows the lower half of a circle (radius ``path_radius``, centre at the world
    origin, in the surface frame) from ``-R t`` through ``-R n`` to ``+R t``, with a cosine
    speed profile over ``stroke_duration`` s between two holds of ``hold_duration`` s. The
    surface is placed (from the material, PD gain and gravity) so that the quasi-static peak
    contact force magnitude ``|f|`` with zero action is ``peak_force`` (default 1.8 N, the
    perception paper's section IV). The probe sees free space -> contact -> sliding ->
    separation -> free space.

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
    ``-tracking_weight * |p - x_T|`` (``tracking_weight`` in 1/m; for completeness only): per
    step, 1 mm of tracking error costs 0.1 with the default weight. The perception task has no
    controller to score, so no ``reward_threshold`` is registered.

    ## Rendering
    ``render_mode`` "rgb_array" (a 500 × 500 frame of a 0.2 m square) or "human": surface,
    target path, PD target, probe and measured force (:mod:`impenv.envs.rendering`);
    :meth:`render_view` is the frames' world-to-pixel map.

    ## Copies and validity
    ``pickle``/``copy.deepcopy`` mid-episode continue bit-identically (replay,
    :mod:`impenv.envs.replay`). The explicit PD control must satisfy
    ``sqrt(p_gain / probe_mass) · physics_dt < 1`` and ``d_gain · physics_dt / probe_mass < 1``
    (ValueError otherwise); a non-finite state raises
    :class:`impenv.envs.config.NonFiniteStateError`.

    ## Episode
    Never terminates; truncated by the registration (``max_episode_steps=650``: 6.5 s). The
    default stroke gives contact spans like the paper's Fig. 7; touchdown and lift-off stay
    sharp events.

    ## Info (ground truth)
    ``surface_normal`` (2,), ``surface_tangent`` (2,), ``surface_point`` (2,) m, ``gap`` m,
    ``in_contact``, ``stiffness`` (the simulated contact stiffness in series with the 700 N/m
    virtual soft finger, N/m: what impedance perception should read),
    ``surface_stiffness`` (N/m, inf for rigid),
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

    #: this env's parameter table (see :mod:`impenv.envs.config`)
    config_table: ClassVar[dict[str, Param]] = {**SHARED_CONFIG, **PROBE_CONFIG}

    @classmethod
    def default_config(cls) -> dict[str, Any]:
        """Defaults (SI units) of :attr:`config_table`."""
        return defaults(cls.config_table)

    def __init__(
        self,
        render_mode: str | None = None,
        surface: str | Surface = "acrylic",
        angle: float = 0.0,
        config: dict[str, Any] | None = None,
    ) -> None:
        EpisodeReplay.__init__(self, render_mode, surface, angle, config)
        check_choice("render_mode", render_mode, (None, *self.metadata["render_modes"]))
        self.render_mode = render_mode
        self.config = merge_config(self.default_config(), config)
        validate(self.config_table, self.config)
        check_probe_config(self.config)
        self._surface_arg = surface
        self._angle_arg = angle
        self._check_task_args(surface, angle)
        c = self.config
        self._n_sub = bounded_ratio("agent_dt", c["agent_dt"], c["physics_dt"], _MAX_SUBSTEPS)
        self._n_per_sample = bounded_ratio(
            "sensor_dt", c["sensor_dt"], c["physics_dt"], _MAX_SUBSTEPS
        )
        bounded_ratio("agent_dt", c["agent_dt"], c["sensor_dt"], _MAX_SUBSTEPS)
        self._n_samples = self._n_sub // self._n_per_sample
        # the ripple and sensor filters depend on the config only: designed once, reset per episode
        self._ripple = ActuatorRipple(
            c["ripple_std"], c["ripple_cutoff"], 1.0 / c["physics_dt"], axes=2
        )
        self._sensors = ProbeSensors(
            c["encoder_resolution"],
            c["force_noise_std"],
            c["filter_cutoff"],
            1.0 / c["sensor_dt"],
            order=c["filter_order"],
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_space = spaces.Box(-_OBS_HIGH, _OBS_HIGH, dtype=np.float32)
        self.observation_layout = OBSERVATION_LAYOUT
        self._space: pymunk.Space | None = None
        cx, cy = self._view_center()
        half = VIEW_HALF_WIDTH
        self._viewer = Viewer(
            render_mode,
            RenderView((cx - half, cx + half, cy - half, cy + half), FRAME_SIZE),
            self.metadata["render_fps"],
            type(self).__name__,
        )
        self._set_surface(get_surface("acrylic") if surface is None else surface, angle or 0.0)

    # ----------------------------------------------------------------- configuration
    def _check_task_args(self, surface: Any, angle: Any) -> None:
        """The task arguments against the config (a hook: SurfaceForce draws them)."""
        check_perception_task(self.config, surface, angle)

    def _set_surface(self, surface: str | Surface, angle: float) -> None:
        """Fix material, orientation and placement (surface point q) for the episode."""
        self.surface = get_surface(surface)
        self.angle = float(angle)
        self._t_vec, self._n_vec = surface_frame(self.angle)
        self._k, self._c = contact_params(self.surface, self.config)
        self._q = self._surface_point()
        c = self.config
        self._contact = PenaltyContact(
            self._k,
            self._c,
            self.surface.friction,
            c["probe_mass"],
            c["probe_radius"],
            c["physics_dt"],
            self._t_vec,
            self._n_vec,
            self._q,
        )

    def _surface_point(self) -> np.ndarray:
        """Point q of the surface (m): the peak-force placement below the path centre."""
        z_t = placement_depth(self.config, self._k, self.surface.friction, self.angle)
        r = self.config["path_radius"] + self.config["probe_radius"] + z_t
        return -r * self._n_vec

    # ----------------------------------------------------------------- target
    def _initial_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Probe position (m) and target (m) at t = 0: at rest at the PD equilibrium."""
        x, y, _, _ = stroke_target(self.config, self._t_vec, self._n_vec, 0.0)
        target = np.array([x, y])
        return target + weight_force(self.config) / self.config["p_gain"], target

    def _targets(self, action: np.ndarray) -> list[tuple[float, float, float, float]]:
        """Target position/velocity at the sub-step boundaries of this step (n_sub + 1)."""
        c, tangent, normal = self.config, self._t_vec, self._n_vec
        ox, oy = (action * c["action_scale"]).tolist()
        dt = c["physics_dt"]
        out = []
        for j in range(self._n_sub + 1):
            x, y, vx, vy = stroke_target(c, tangent, normal, self._time + j * dt)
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
        self._record_reset({})
        obs, info = self._start_episode({})
        if self.render_mode == "human":
            self.render()
        return obs, info

    def _start_episode(self, options: dict[str, Any]) -> tuple[np.ndarray, dict[str, Any]]:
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
        self._ripple.reset(self.np_random)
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
        return self._obs(sensor), info

    def _reset_task(self) -> None:
        """Per-episode task set-up (the perception task has a fixed surface)."""

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._space is None:
            raise RuntimeError("call reset() before step()")
        a = check_action(action, (2,))
        self._record_action(a)
        obs, reward, info = self._advance(a)
        if self.render_mode == "human":
            self.render()
        return obs, reward, False, False, info

    def _advance(self, a: np.ndarray) -> tuple[np.ndarray, float, dict[str, Any]]:
        """Simulate one agent step with the validated action ``a``."""
        targets = self._targets(a)
        sensor, truth, events = self._simulate(targets)
        self._step_count += 1
        reward, terms = self._reward(a, truth)
        info = self._info(sensor, truth, events, terms)
        self._last_sensor = sensor
        return self._obs(sensor), reward, info

    def _simulate(
        self, targets: list[tuple[float, float, float, float]]
    ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], list[tuple[float, str]]]:
        """Advance one agent step at the physics rate; return sensor, truth and events."""
        c = self.config
        dt = c["physics_dt"]
        m = c["probe_mass"]
        kp, kd = c["p_gain"], c["d_gain"]
        gy = -c["gravity"]
        comp = self._comp
        contact = self._contact.force
        gap_of = self._contact.gap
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
            cfx, cfy = contact(x, y, vfx, vfy)
            body.force = (fx + cfx, fy + cfy)
            space.step(dt)
            x, y = body.position
            vx, vy = body.velocity
            new_gap = gap_of(x, y)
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
        if not np.isfinite(arr).all():
            self._space = None
            raise NonFiniteStateError(
                f"the physics diverged (non-finite probe state at t = {self._time:.3f} s); the "
                "config lies outside the validated ranges"
            )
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
    def render_view(self) -> RenderView:
        """The world-to-pixel map of the frames :meth:`render` draws (fixed per env):
        ``bounds`` (x0, x1, y0, y1) m and ``size`` (width, height) px, a read-only dict with
        those keys (also attributes); ``render_view().pixel(p)`` is the pixel of world point p."""
        return self._viewer.view

    def render(self) -> np.ndarray | None:
        """Draw surface, target path, PD target, probe and measured force
        (:func:`impenv.envs.rendering.draw_probe_scene`)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; set it at construction")
            return None
        if self._space is None:
            raise RuntimeError("call reset() before render()")
        cv = self._viewer.canvas()
        draw_probe_scene(
            cv,
            material=self.surface.name,
            tangent=self._t_vec,
            normal=self._n_vec,
            point=self._q,
            target=self._target,
            position=np.array(self._body.position),
            radius=self.config["probe_radius"],
            force=self._last_sensor["force"][-1],
            draw_path=self._render_path,
        )
        return cv.present()

    def _view_center(self) -> tuple[float, float]:
        """Centre (m) of the frames' world region (see :data:`VIEW_HALF_WIDTH`)."""
        return 0.0, -0.3 * self.config["path_radius"]

    def _render_path(self, cv: Any) -> None:
        """Draw the scripted target path (a hook: SurfaceForce draws none)."""
        draw_probe_path(cv, stroke_outline(self.config, self._t_vec, self._n_vec))

    def close(self) -> None:
        self._viewer.close()
