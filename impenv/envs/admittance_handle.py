"""AdmittanceHandle: a 2-DoF admittance-controlled handle grasped by a simulated human.

Physics (pymunk, SI units). The handle is a free pymunk body of mass ``M_r`` moved by the
admittance law ``M_r ẍ + D_r ẋ = u_int + u_assist``: the damping ``-D_r ẋ``, the grasp force
``u_int`` and the assistive force are applied explicitly as body forces every physics step
(semi-implicit Euler of pymunk). The human's hand (a separate body, or the tip of a two-link
arm, see :mod:`impenv.envs.humans`) is coupled to the handle by a stiff grasp spring-damper
``u_int = k_g (x_hand - x) + d_g (ẋ_hand - ẋ)``; the F/T sensor *reads* this coupling force
and adds white Gaussian noise (``force_noise_std``). ``u_int`` is never computed from the
impedance model the estimators assume.

Workspace limits: the handle is confined to ``|x_i| <= workspace_half_width`` by clamping; a
handle reaching a limit is put back on it and an outward velocity component along that axis is
zeroed (a perfectly inelastic end stop). The human's desired path must lie inside the workspace
(checked at construction).

Sign conventions: ``u_int`` is the force the human applies TO the handle; a positive ``u_int``
accelerates the handle in +x. The impedance human pushes the handle toward ``x_d``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import pymunk
from gymnasium import spaces
from gymnasium.utils import EzPickle

from impenv.contracts import FeatureLayout, HandleTruth, SensorBatch, concatenate
from impenv.envs.config import (
    check_action,
    merge_config,
    require_choice,
    require_nonnegative,
    require_positive,
)
from impenv.envs.excitation import Excitation, ExcitationConfig
from impenv.envs.humans import ARM_LENGTHS, ARM_SHOULDER, ARM_U_CNS, HUMANS, PRESETS
from impenv.envs.paths import PATH_NAMES, PeriodicPath, make_path

_MIN_COUPLED_MASS = 0.5  # kg, lower bound of the reduced mass of hand and handle (stability)
_PATH_CHUNK = 20000  # physics samples of the desired path computed at once and cached
_SET_FORCE = pymunk.Body.force.fset  # direct property setter, skips pymunk's __setattr__ hook
_OBS_MAX_VELOCITY = 5.0  # m/s, observation bound (observations are clipped to it)
_OBS_MAX_FORCE = 500.0  # N, observation bound (observations are clipped to it)
#: named blocks of the observation vector (see the class docstring's table)
OBSERVATION_LAYOUT = FeatureLayout((("position", 2), ("velocity", 2), ("force", 2)))


class AdmittanceHandleEnv(gym.Env, EzPickle):
    """A simulated human moves an admittance-controlled handle along a latent desired path.

    The agent adds an assistive force to the admittance dynamics; it should reduce the human's
    effort without pulling the handle away from where the human wants it.

    **Constructor**: ``AdmittanceHandleEnv(render_mode=None, human="impedance", preset="low",
    path="paper", config=None)``; ``human`` in ``{"impedance", "two_link", "none"}`` ("none":
    no grasp, u_int = 0, for admittance tests), ``preset`` in ``{"low", "high"}`` (Table I of
    Medina et al.), ``path`` in ``{"paper", "flower", "circle"}`` or an (N, 2) waypoint array (m).

    **Action space** ``Box(-1, 1, (2,), float32)``:

    | index | action                   | unit                     |
    |-------|--------------------------|--------------------------|
    | 0     | assistive force along x  | × ``max_assist_force`` N |
    | 1     | assistive force along y  | × ``max_assist_force`` N |

    Finite actions outside [-1, 1] are clipped; NaN or inf raise ``ValueError``.

    **Observation space** ``Box(float32, (6,))``, sampled at the end of the step:

    | index | observation                     | min   | max   | unit |
    |-------|---------------------------------|-------|-------|------|
    | 0     | handle position x               | -0.15 | 0.15  | m    |
    | 1     | handle position y               | -0.15 | 0.15  | m    |
    | 2     | handle velocity ẋ               | -5    | 5     | m/s  |
    | 3     | handle velocity ẏ               | -5    | 5     | m/s  |
    | 4     | measured interaction force x    | -500  | 500   | N    |
    | 5     | measured interaction force y    | -500  | 500   | N    |

    (position limits are ``±workspace_half_width``; velocity and force are clipped to the
    bounds, which they reach only in pathological configurations; ``info`` is never clipped.)

    **Reward** ``-(w_effort mean‖u_int‖² + w_deviation mean‖x - x_d‖² + w_action ‖a‖²)``, means
    over the step's physics samples of the noise-free force; the terms are in
    ``info["reward_terms"]``.

    **Episode**: starts on the path at ``t = 0`` (handle, hand and arm at ``x_d(0)`` moving
    with ``ẋ_d(0)``); never terminates; truncation by the registered ``max_episode_steps``
    (2880 = three repetitions of the 9.6 s paper path at 100 Hz).

    ``observation_layout`` (:class:`impenv.contracts.FeatureLayout`) names the blocks
    ``position``, ``velocity``, ``force``.

    **Sensor contract** ``info["sensor"]``, an :class:`impenv.contracts.SensorBatch` (reset: one
    sample at t = 0; step: one per physics
    step since the previous step, at t_k = k·physics_dt): float64 arrays ``t`` (n,) s,
    ``position`` (n, 2) m, ``velocity`` (n, 2) m/s, ``acceleration`` (n, 2) m/s²
    (the commanded admittance acceleration (u_int + u_assist − D_r ẋ)/M_r at t_k, from the
    noise-free u_int and ẋ at t_k, with the assist u_assist of the step that produced the
    sample, 0 at reset; not the simulated acceleration: the physics step that follows the
    last sample of a step applies the next action, and at a workspace limit, where the
    velocity into the wall is zeroed, it is still the commanded value), ``force`` (n, 2) N
    (measured u_int with noise), ``assist`` (n, 2) N (the total robot force at t_k: the step's
    action force plus the excitation, so that ``M_r ẍ + D_r ẋ = u_int + assist`` holds sample
    by sample with the noise-free u_int) and ``excitation`` (n, 2) N (the known probing force
    of the config key ``excitation``, see :mod:`impenv.envs.excitation`; ``None`` when off).
    ``info["truth"]``, an :class:`impenv.contracts.HandleTruth`: ``x_d``, ``xdot_d``,
    ``force_true`` (n, 2) aligned with the sensor.

    **Other info**: ``x_d``, ``xdot_d``, ``xddot_d`` (2,) at the current time;
    ``human_mass_matrix``, ``human_damping_matrix``, ``human_stiffness_matrix`` (2, 2) (kg,
    Ns/m, N/m; two_link: the current Cartesian ``J⁻ᵀ X J⁻¹``) and their diagonals
    ``human_mass``, ``human_damping``, ``human_stiffness`` (2,); ``excitation_lines`` (2, L) Hz
    (multisine line frequencies per axis; only with excitation on);
    ``force_true`` (2,); ``u_assist`` (2,) N; ``path_phase``; ``path_duration`` s;
    ``hand_position`` (2,) m; ``human_params`` (this episode's draws).

    **Reset options**: ``{"human_params": {...}}`` fixes any of the human's parameters
    (impedance: mass, damping, stiffness (2,), ff_error (2,), noise; two_link: u_cns,
    ff_error (2,), noise).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 100}

    @classmethod
    def default_config(cls) -> dict[str, Any]:
        """Default configuration (units in comments)."""
        return {
            "robot_mass": (2.0, 2.0),  # kg, M_r per axis
            "robot_damping": (6.0, 6.0),  # Ns/m, D_r per axis
            "physics_dt": 1e-3,  # s, physics and sensor period
            "agent_dt": 1e-2,  # s, agent period (an integer multiple of physics_dt)
            "max_assist_force": 20.0,  # N, per-axis force at |action| = 1
            "force_noise_std": 0.05,  # N, F/T sensor white noise per sample and axis
            "workspace_half_width": 0.15,  # m, workspace is (-w, w) per axis
            "path_margin": 0.005,  # m, the path must stay this far inside the workspace
            "grasp_stiffness": 1e5,  # N/m, hand-handle coupling (the F/T sensor)
            "grasp_damping": 300.0,  # Ns/m, hand-handle coupling damping
            "w_effort": 0.01,  # 1/N², weight of the mean squared interaction force
            "w_deviation": 1e3,  # 1/m², weight of the mean squared deviation from x_d
            "w_action": 0.01,  # weight of the squared normalised action
            "human_param_range": 0.1,  # relative half-width of the U(1-r, 1+r) draws
            "feedforward_error": 0.05,  # std of the relative feedforward scale error
            "neural_noise": 0.02,  # signal-dependent noise coefficient (relative std)
            "neural_noise_tau": 0.02,  # s, low-pass time constant of the neural noise
            "u_cns": ARM_U_CNS,  # co-contraction of the two-link arm's six muscles
            "handle_model": 0.0,  # fraction of the handle's dynamics in the arm's feedforward
            "shoulder": ARM_SHOULDER,  # m, two-link shoulder position in the workspace frame
            "waypoint_speed": 0.1,  # m/s, mean speed along a waypoint path
            "path_smoothing": 5e-3,  # m, arc-length smoothing of the paper path's corners
            "excitation": None,  # known robot probing force (impenv.envs.excitation), None: off
        }

    def __init__(
        self,
        render_mode: str | None = None,
        human: str = "impedance",
        preset: str = "low",
        path: str | np.ndarray = "paper",
        config: dict[str, Any] | None = None,
    ) -> None:
        EzPickle.__init__(self, render_mode, human, preset, path, config)
        require_choice("render_mode", render_mode, (None, *self.metadata["render_modes"]))
        require_choice("human", human, tuple(HUMANS))
        require_choice("preset", preset, PRESETS)
        if isinstance(path, str):
            require_choice("path", path, PATH_NAMES)
        cfg = merge_config(self.default_config(), config)
        self.config = cfg
        self._validate(cfg)
        self.render_mode = render_mode
        self.human_name = human
        self.preset = preset
        self.path: PeriodicPath = make_path(
            path, waypoint_speed=cfg["waypoint_speed"], smoothing=cfg["path_smoothing"]
        )
        self.path.check_workspace(cfg["workspace_half_width"], cfg["path_margin"])
        self.human = HUMANS[human](preset, cfg)
        if human == "two_link":
            self._check_reach()

        self._dt = float(cfg["physics_dt"])
        self._n_sub = round(cfg["agent_dt"] / cfg["physics_dt"])
        self._sub = np.arange(self._n_sub + 1, dtype=np.float64)
        self._excitation_cfg = ExcitationConfig.parse(
            cfg["excitation"], self._dt, float(cfg["max_assist_force"])
        )
        self._m = np.asarray(cfg["robot_mass"], dtype=np.float64) * np.ones(2)
        self._d = np.asarray(cfg["robot_damping"], dtype=np.float64) * np.ones(2)
        w = float(cfg["workspace_half_width"])
        self._w = w
        vmax, fmax = _OBS_MAX_VELOCITY, _OBS_MAX_FORCE
        self._obs_high = np.array([w, w, vmax, vmax, fmax, fmax])
        self._obs_low = -self._obs_high
        self.observation_space = spaces.Box(
            low=self._obs_low.astype(np.float32),
            high=self._obs_high.astype(np.float32),
            dtype=np.float32,
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.observation_layout = OBSERVATION_LAYOUT
        self._canvas = None
        self._space: pymunk.Space | None = None
        self._path_cache: tuple[int, tuple[np.ndarray, ...]] = (0, (np.empty((0, 2)),) * 3)

    def _desired(self, k: int, m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x_d, ẋ_d, ẍ_d (m, 2) at physics samples k .. k+m-1 (views into a chunk cache; the
        path is deterministic, so the cache survives resets)."""
        c0, tab = self._path_cache
        if k < c0 or k + m > c0 + len(tab[0]):
            times = (k + np.arange(max(m, _PATH_CHUNK), dtype=np.float64)) * self._dt
            tab = self.path.evaluate(times)[:3]
            c0 = k
            self._path_cache = (c0, tab)
        i = k - c0
        return tab[0][i : i + m], tab[1][i : i + m], tab[2][i : i + m]

    # --- configuration --------------------------------------------------------------------
    @staticmethod
    def _validate(cfg: dict[str, Any]) -> None:
        for key in ("robot_mass", "robot_damping", "shoulder"):
            if np.shape(cfg[key]) not in ((), (2,)):
                raise ValueError(f"{key} must be a scalar or have shape (2,), got {cfg[key]!r}")
        if np.shape(cfg["shoulder"]) != (2,):
            raise ValueError(f"shoulder must have shape (2,), got {cfg['shoulder']!r}")
        for key in (
            "robot_mass",
            "physics_dt",
            "agent_dt",
            "max_assist_force",
            "workspace_half_width",
            "grasp_stiffness",
            "waypoint_speed",
        ):
            require_positive(key, cfg[key])
        for key in (
            "robot_damping",
            "force_noise_std",
            "path_margin",
            "grasp_damping",
            "w_effort",
            "w_deviation",
            "w_action",
            "feedforward_error",
            "neural_noise",
            "neural_noise_tau",
            "u_cns",
            "path_smoothing",
            "handle_model",
        ):
            require_nonnegative(key, cfg[key])
        require_nonnegative("human_param_range", cfg["human_param_range"])
        if cfg["human_param_range"] >= 1:
            raise ValueError(
                f"human_param_range must lie in [0, 1), got {cfg['human_param_range']!r}"
            )
        ratio = cfg["agent_dt"] / cfg["physics_dt"]
        if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
            raise ValueError(
                f"agent_dt must be a positive integer multiple of physics_dt, got agent_dt="
                f"{cfg['agent_dt']} and physics_dt={cfg['physics_dt']}"
            )
        dt = cfg["physics_dt"]
        if math.sqrt(cfg["grasp_stiffness"] / _MIN_COUPLED_MASS) * dt >= 1.0 or (
            cfg["grasp_damping"] * dt / _MIN_COUPLED_MASS >= 1.0
        ):
            raise ValueError(
                "grasp_stiffness / grasp_damping too stiff for physics_dt: need "
                f"sqrt(grasp_stiffness / {_MIN_COUPLED_MASS}) * physics_dt < 1 and grasp_damping"
                f" * physics_dt / {_MIN_COUPLED_MASS} < 1, got grasp_stiffness="
                f"{cfg['grasp_stiffness']}, grasp_damping={cfg['grasp_damping']}, "
                f"physics_dt={dt}"
            )

    def _check_reach(self) -> None:
        l1, l2 = ARM_LENGTHS
        dist = np.linalg.norm(self.path.outline(2000) - np.asarray(self.config["shoulder"]), axis=1)
        if dist.max() >= 0.98 * (l1 + l2) or dist.min() <= 1.2 * abs(l1 - l2):
            raise ValueError(
                f"shoulder {self.config['shoulder']!r}: the two-link arm cannot reach the whole "
                f"path comfortably (hand distance {dist.min():.3f}..{dist.max():.3f} m, "
                f"allowed ({1.2 * abs(l1 - l2):.3f}, {0.98 * (l1 + l2):.3f}) m)"
            )

    # --- gymnasium API --------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - {"human_params"})
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; allowed: ['human_params']")
        self.human_params = self.human.sample_params(
            self.np_random, dict(options.get("human_params") or {})
        )
        x0, v0, a0, _ = self.path.evaluate(0.0)
        space = pymunk.Space()
        self._space = space
        handle = pymunk.Body(float(self._m[0]), float("inf"))
        handle.position = (float(x0[0]), float(x0[1]))
        handle.velocity = (float(v0[0]), float(v0[1]))
        space.add(handle)
        self._handle = handle
        self.human.build(space, self.human_params, x0, v0, self._dt)
        if self.human_name == "none":
            self.human.attach(handle)
        self._k = 0
        self._u = np.zeros(2)
        self._action = np.zeros(2)
        rx, ry, rvx, rvy = float(x0[0]), float(x0[1]), float(v0[0]), float(v0[1])
        hx, hy, hvx, hvy = self.human.hand_state()
        kg, dg = self.config["grasp_stiffness"], self.config["grasp_damping"]
        fcx = kg * (hx - rx) + dg * (hvx - rvx)
        fcy = kg * (hy - ry) + dg * (hvy - rvy)
        self._state = (rx, ry, rvx, rvy, fcx, fcy)
        m, d = self._m, self._d
        noise = self.np_random.normal(0.0, self.config["force_noise_std"], size=(1, 2))
        if self._excitation_cfg is None:
            self._excitation = None
            ex = None
            sample = np.array(
                [[rx, ry, rvx, rvy, (fcx - d[0] * rvx) / m[0], (fcy - d[1] * rvy) / m[1], fcx, fcy]]
            )
        else:
            self._excitation = Excitation(self._excitation_cfg, self._dt)
            ex = self._excitation.reset(self.np_random)
            ex0, ey0 = ex[0].tolist()
            sample = np.array(
                [
                    [
                        rx,
                        ry,
                        rvx,
                        rvy,
                        (fcx + ex0 - d[0] * rvx) / m[0],
                        (fcy + ey0 - d[1] * rvy) / m[1],
                        fcx,
                        fcy,
                    ]
                ]
            )
        self._e_last = ex
        assist = np.zeros((1, 2)) if ex is None else ex.copy()
        obs, _, info = self._finish(
            sample, noise, np.zeros(1), x0[None], v0[None], a0[None], ex, assist
        )
        if self.render_mode == "human":
            self.render()
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self._space is None:
            raise RuntimeError("call reset() before step()")
        a = check_action(action, (2,))
        self._action = a
        u = a * self.config["max_assist_force"]
        self._u = u
        n, dt = self._n_sub, self._dt
        times = (self._k + self._sub) * dt
        xd, vd, ad = self._desired(self._k, n + 1)
        rnd = self.np_random.standard_normal((n, 4))
        if self._excitation is None:
            ex = None
            assist_rows = [(float(u[0]), float(u[1]))] * (n + 1)
        else:
            ex = self._excitation.advance(n, self.np_random)
            assist = u + np.concatenate([self._e_last[-1:], ex])  # (n + 1, 2) at t_k .. t_k+n
            self._e_last = ex
            assist_rows = assist.tolist()
        human = self.human
        human.prepare(xd[:n], vd[:n], ad[:n], rnd[:, :2])

        space, handle = self._space, self._handle
        kg, dg, w = self.config["grasp_stiffness"], self.config["grasp_damping"], self._w
        mx, my = float(self._m[0]), float(self._m[1])
        dx, dy = float(self._d[0]), float(self._d[1])
        yscale = mx / my  # the body has mass m_x; y forces are scaled to give a_y = F_y / m_y
        rx, ry, rvx, rvy, fcx, fcy = self._state
        hand_state = human.hand_state
        actuate = human.actuate
        step = space.step
        set_force = _SET_FORCE
        rows = []
        for k in range(n):
            actuate(k, fcx, fcy)
            ux, uy = assist_rows[k]
            set_force(handle, (fcx + ux - dx * rvx, (fcy + uy - dy * rvy) * yscale))
            step(dt)
            rx, ry = handle.position
            rvx, rvy = handle.velocity
            if rx >= w or rx <= -w or ry >= w or ry <= -w:
                if rx >= w:
                    rx, rvx = w, min(rvx, 0.0)
                elif rx <= -w:
                    rx, rvx = -w, max(rvx, 0.0)
                if ry >= w:
                    ry, rvy = w, min(rvy, 0.0)
                elif ry <= -w:
                    ry, rvy = -w, max(rvy, 0.0)
                handle.position = (rx, ry)
                handle.velocity = (rvx, rvy)
            hx, hy, hvx, hvy = hand_state()
            fcx = kg * (hx - rx) + dg * (hvx - rvx)
            fcy = kg * (hy - ry) + dg * (hvy - rvy)
            ux, uy = assist_rows[k + 1]
            rows.append(
                (rx, ry, rvx, rvy, (fcx + ux - dx * rvx) / mx, (fcy + uy - dy * rvy) / my, fcx, fcy)
            )
        self._state = (rx, ry, rvx, rvy, fcx, fcy)
        self._k += n
        samples = np.array(rows)
        noise = rnd[:, 2:] * self.config["force_noise_std"]
        if ex is None:
            assist = np.empty((n, 2))
            assist[:] = u
        else:
            assist = np.array(assist_rows[1:])
        obs, reward, info = self._finish(
            samples, noise, times[1:], xd[1:], vd[1:], ad[1:], ex, assist
        )
        if self.render_mode == "human":
            self.render()
        return obs, reward, False, False, info

    def _finish(
        self,
        samples: np.ndarray,
        noise: np.ndarray,
        times: np.ndarray,
        xd: np.ndarray,
        vd: np.ndarray,
        ad: np.ndarray,
        excitation: np.ndarray | None,
        assist: np.ndarray,
    ) -> tuple[np.ndarray, float, dict]:
        """Build observation, reward and info from the step's samples (n, 8), the excitation
        (n, 2) (None when off) and the total robot force (n, 2) at each sample."""
        force_true = samples[:, 6:8]
        force = force_true + noise
        pos = samples[:, 0:2]
        cfg = self.config
        n = len(samples)
        effort = cfg["w_effort"] * float((force_true * force_true).sum()) / n
        dev = pos - xd
        deviation = cfg["w_deviation"] * float((dev * dev).sum()) / n
        act = cfg["w_action"] * float(self._action @ self._action)
        reward = -(effort + deviation + act)
        obs = np.clip(
            np.concatenate([samples[-1, 0:4], force[-1]]), self._obs_low, self._obs_high
        ).astype(np.float32)
        mass_m, damping_m, stiffness_m = self.human.impedance_matrices()
        hx, hy, _, _ = self.human.hand_state()
        t_now = self._k * self._dt
        self._last = (pos[-1].copy(), xd[-1].copy(), force_true[-1].copy())
        info = {
            "sensor": SensorBatch(
                t=times.copy(),
                position=pos.copy(),
                velocity=samples[:, 2:4].copy(),
                acceleration=samples[:, 4:6].copy(),
                force=force,
                excitation=excitation,
                assist=assist,
            ),
            "truth": HandleTruth(x_d=xd.copy(), xdot_d=vd.copy(), force_true=force_true.copy()),
            "x_d": xd[-1].copy(),
            "xdot_d": vd[-1].copy(),
            "xddot_d": ad[-1].copy(),
            "human_mass": mass_m.diagonal().copy(),
            "human_damping": damping_m.diagonal().copy(),
            "human_stiffness": stiffness_m.diagonal().copy(),
            "human_mass_matrix": mass_m,
            "human_damping_matrix": damping_m,
            "human_stiffness_matrix": stiffness_m,
            "force_true": force_true[-1].copy(),
            "u_assist": self._u.copy(),
            "hand_position": np.array([hx, hy]),
            "reward_terms": {"effort": -effort, "deviation": -deviation, "action": -act},
            "path_phase": self.path.phase(t_now),
            "path_duration": self.path.duration,
            "human_params": {k: np.copy(v) for k, v in self.human_params.items()},
        }
        if self._excitation is not None:
            info["excitation_lines"] = self._excitation.frequencies.copy()
        return obs, reward, info

    # --- rendering ------------------------------------------------------------------------
    def _bounds(self) -> tuple[float, float, float, float]:
        w = self._w + 0.01
        x0, x1, y0, y1 = -w, w, -w, w
        if self.human_name == "two_link":
            sx, sy = (float(v) for v in self.config["shoulder"])
            q1, _ = self.human.inverse_kinematics(self.path.outline(200))
            ex = sx + ARM_LENGTHS[0] * np.cos(q1)
            ey = sy + ARM_LENGTHS[0] * np.sin(q1)
            x0, x1 = min(x0, sx, ex.min()) - 0.02, max(x1, sx, ex.max()) + 0.02
            y0, y1 = min(y0, sy, ey.min()) - 0.02, max(y1, ey.max()) + 0.02
        span = max(x1 - x0, y1 - y0)
        cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        return (cx - span / 2, cx + span / 2, cy - span / 2, cy + span / 2)

    def render(self) -> np.ndarray | None:
        """Draw workspace, path, desired point, handle, human and forces."""
        if self.render_mode is None:
            gym.logger.warn(
                "You are calling render method without specifying any render mode. "
                'You can specify the render_mode at initialization, e.g. render_mode="rgb_array"'
            )
            return None
        if self._space is None:
            raise RuntimeError("call reset() before render()")
        if self._canvas is None:
            from impenv.envs.rendering import Canvas

            self._canvas = Canvas(
                self.render_mode,
                self._bounds(),
                size=(500, 500),
                fps=self.metadata["render_fps"],
                title="impenv AdmittanceHandle",
            )
        cv = self._canvas
        cv.clear()
        w = self._w
        cv.polyline(np.array([[-w, -w], [w, -w], [w, w], [-w, w]]), (90, 90, 90), True, 2)
        cv.polyline(self.path.outline(), (200, 200, 200), True, 2)
        pos, xd, force = self._last
        self.human.draw(cv, pos)
        cv.circle(xd, 0.005, (220, 40, 40))
        cv.circle(pos, 0.01, (40, 90, 220))
        cv.arrow(pos, force * 0.01, (200, 30, 160))
        cv.arrow(pos, self._u * 0.01, (30, 160, 60))
        return cv.present()

    def close(self) -> None:
        if self._canvas is not None:
            self._canvas.close()
            self._canvas = None


@dataclass
class PerturbationResult:
    """Hand impedance identified by a perturbation test (diagonals, per axis)."""

    mass: np.ndarray  # kg
    damping: np.ndarray  # Ns/m
    stiffness: np.ndarray  # N/m
    damping_std: np.ndarray  # Ns/m, spread of the windowed estimates
    stiffness_std: np.ndarray  # N/m
    model_mass: np.ndarray  # kg, the human's own (mean) Cartesian values, for comparison
    model_damping: np.ndarray  # Ns/m
    model_stiffness: np.ndarray  # N/m
    rms_displacement: float  # m, RMS of the perturbation displacement
    r2: float  # mean coefficient of determination of the windowed regressions


def _smooth_perturbation(rng: np.random.Generator, n: int, cutoff_steps: float) -> np.ndarray:
    """(n, 2) zero-mean, unit-RMS random signal: white noise through two first-order low-passes
    of time constant ``cutoff_steps`` samples (applied forward and backward, zero phase)."""
    from scipy.signal import filtfilt

    a = math.exp(-1.0 / cutoff_steps)
    x = filtfilt([1.0 - a], [1.0, -a], rng.standard_normal((n + 200, 2)), axis=0)[100:-100]
    x -= x.mean(axis=0)
    return x / np.sqrt(np.mean(x**2, axis=0))


def perturbation_test(
    human: str = "impedance",
    preset: str = "low",
    seed: int = 0,
    force_amplitude: float | None = None,
    n_steps: int = 960,
    cutoff_steps: float = 10.0,
    window_steps: int = 96,
    human_params: dict[str, Any] | None = None,
    config: dict[str, Any] | None = None,
) -> PerturbationResult:
    """Identify the hand's mass, damping and stiffness with random force perturbations.

    Two noise-free episodes with the same seed are run along the paper path: one without
    assistance and one where the handle is pushed by a smooth random force (low-pass filtered
    Gaussian noise, bandwidth ``1 / (cutoff_steps * agent_dt)`` Hz, RMS ``force_amplitude`` N
    per axis; smooth so that the stiff grasp coupling is not excited). With ``Δx`` the
    displacement of the perturbed from the unperturbed handle, the change of the measured
    interaction force obeys ``Δu = -M Δẍ - D Δẋ - K Δx`` (the latent x_d and the feedforward are
    identical in both runs); M, D, K (2 × 2) are fitted by least squares in windows of
    ``window_steps`` agent steps (the arm's impedance changes along the path) and the mean and
    spread of the windows' diagonals are returned, like Table I's average (std).
    ``force_amplitude`` defaults to ~5 mm of static displacement (0.005 m × the preset's
    Table I stiffness).
    """
    from impenv.envs.humans import TABLE_I

    cfg = {"force_noise_std": 0.0, "neural_noise": 0.0, **(config or {})}
    params = dict(human_params or {})
    if human in ("impedance", "two_link"):
        params.setdefault("noise", 0.0)
    if force_amplitude is None:
        force_amplitude = 0.005 * float(np.mean(TABLE_I[preset]["stiffness"]))
    pulses = _smooth_perturbation(np.random.default_rng(seed + 12345), n_steps, cutoff_steps)
    runs = []
    model = []
    for perturbed in (False, True):
        env = AdmittanceHandleEnv(human=human, preset=preset, config=cfg)
        _, info = env.reset(seed=seed, options={"human_params": params})
        scale = force_amplitude / env.config["max_assist_force"]
        batches = []
        for i in range(n_steps):
            a = pulses[i] * scale if perturbed else np.zeros(2)
            _, _, _, _, info = env.step(a)
            batches.append(SensorBatch.of(info))
            if not perturbed:
                model.append((info["human_mass"], info["human_damping"], info["human_stiffness"]))
        runs.append(concatenate(batches))
        env.close()
    base, pert = runs
    dx = pert.position - base.position
    dv = pert.velocity - base.velocity
    da = pert.acceleration - base.acceleration
    du = pert.force - base.force
    phi = np.hstack([-da, -dv, -dx])
    per_window = window_steps * (phi.shape[0] // n_steps)
    diags, r2s = [], []
    for i0 in range(0, phi.shape[0] - per_window + 1, per_window):
        p_w, u_w = phi[i0 : i0 + per_window], du[i0 : i0 + per_window]
        coef, *_ = np.linalg.lstsq(p_w, u_w, rcond=None)
        resid = u_w - p_w @ coef
        r2s.append(1.0 - float(np.sum(resid**2) / np.sum((u_w - u_w.mean(0)) ** 2)))
        diags.append([np.diag(coef[2 * j : 2 * j + 2].T) for j in range(3)])
    est = np.array(diags)  # (windows, 3, 2)
    mod = np.array(model)  # (steps, 3, 2)
    return PerturbationResult(
        mass=est[:, 0].mean(0),
        damping=est[:, 1].mean(0),
        stiffness=est[:, 2].mean(0),
        damping_std=est[:, 1].std(0),
        stiffness_std=est[:, 2].std(0),
        model_mass=mod[:, 0].mean(0),
        model_damping=mod[:, 1].mean(0),
        model_stiffness=mod[:, 2].mean(0),
        rms_displacement=float(np.sqrt(np.mean(np.sum(dx**2, axis=1)))),
        r2=float(np.mean(r2s)),
    )
