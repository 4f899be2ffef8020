"""AdmittanceHandle: a 2-DoF admittance-controlled handle grasped by a simulated human.

Physics (pymunk, SI units). The handle is a free pymunk body of mass ``M_r`` moved by the
admittance law ``M_r ẍ + D_r ẋ = u_int + u_assist``: the damping ``-D_r ẋ``, the grasp force
``u_int`` and the assistive force (action plus the optional excitation,
:mod:`impenv.envs.excitation`) are applied explicitly as body forces every physics step
(semi-implicit Euler of pymunk). The human's hand (a separate body, or the tip of a two-link
arm; any :class:`impenv.envs.humans.Human`) is coupled to the handle by a stiff grasp
spring-damper ``u_int = k_g (x_hand - x) + d_g (ẋ_hand - ẋ)``; the F/T sensor *reads* this
coupling force and adds white Gaussian noise (``force_noise_std``). ``u_int`` is never computed
from the impedance model the estimators assume.

Workspace limits: the handle is confined to ``|x_i| <= workspace_half_width`` by clamping; a
handle reaching a limit is put back on it and an outward velocity component along that axis is
zeroed (a perfectly inelastic end stop). The human's desired path must lie inside the workspace
(checked at construction).

Sign conventions: ``u_int`` is the force the human applies TO the handle; a positive ``u_int``
accelerates the handle in +x. The impedance human pushes the handle toward ``x_d``.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
import pymunk
from gymnasium import spaces

from impenv._checks import check_choice
from impenv.contracts import FeatureLayout, HandleTruth, SensorBatch
from impenv.envs.config import (
    Check,
    NonFiniteStateError,
    Param,
    Real,
    bounded_ratio,
    check_action,
    defaults,
    merge_config,
    validate,
)
from impenv.envs.excitation import Excitation, ExcitationConfig
from impenv.envs.humans import HUMANS, PRESETS, Human, coupled_rates
from impenv.envs.paths import PATH_NAMES, PeriodicPath, make_path
from impenv.envs.rendering import FRAME_SIZE, RenderView, Viewer, draw_handle_scene
from impenv.envs.replay import EpisodeReplay

_PATH_CHUNK = 20000  # physics samples of the desired path computed at once and cached
_MAX_SUBSTEPS = 1000  # physics steps per agent step (bounds the per-step arrays)
_SET_FORCE = pymunk.Body.force.fset  # direct property setter, skips pymunk's __setattr__ hook
_OBS_MAX_VELOCITY = 5.0  # m/s, observation bound (observations are clipped to it)
_OBS_MAX_FORCE = 500.0  # N, observation bound (observations are clipped to it)
#: named blocks of the observation vector (see the class docstring's table)
OBSERVATION_LAYOUT = FeatureLayout((("position", 2), ("velocity", 2), ("force", 2)))


def _check_excitation_type(name: str, value: Any) -> None:
    if value is not None and not isinstance(value, dict):
        raise ValueError(f"{name} must be None or a dict (impenv.envs.excitation), got {value!r}")


_AXES = ((), (2,))
#: The env's own config keys (the human's keys come from its ``config_table``).
CONFIG_TABLE: dict[str, Param] = {
    "robot_mass": Param((2.0, 2.0), Real(0.0, 1e3, low_open=True, shapes=_AXES), "kg, M_r"),
    "robot_damping": Param((6.0, 6.0), Real(0.0, 1e5, shapes=_AXES), "Ns/m, D_r per axis"),
    "physics_dt": Param(1e-3, Real(1e-4, 1e-2), "s, physics and sensor period"),
    "agent_dt": Param(1e-2, Real(1e-4, 1.0), "s, agent period (a multiple of physics_dt)"),
    "max_assist_force": Param(20.0, Real(0.0, 1e3, low_open=True), "N per axis at |action| = 1"),
    "force_noise_std": Param(0.05, Real(0.0, 100.0), "N, F/T sensor white noise per sample"),
    "workspace_half_width": Param(0.15, Real(0.0, 10.0, low_open=True), "m, workspace (-w, w)"),
    "path_margin": Param(0.005, Real(0.0, 10.0), "m, the path stays this far inside"),
    "grasp_stiffness": Param(1e5, Real(0.0, 1e9, low_open=True), "N/m, hand-handle coupling"),
    "grasp_damping": Param(300.0, Real(0.0, 1e7), "Ns/m, hand-handle coupling damping"),
    "w_effort": Param(0.01, Real(0.0, 1e6), "1/N², weight of the mean squared force"),
    "w_deviation": Param(1e3, Real(0.0, 1e9), "1/m², weight of the mean squared deviation"),
    "w_action": Param(0.01, Real(0.0, 1e6), "weight of the squared normalised action"),
    "waypoint_speed": Param(0.1, Real(0.0, 2.0, low_open=True), "m/s, along a waypoint path"),
    "path_smoothing": Param(5e-3, Real(0.0, 0.05), "m, smoothing of the paper path's corners"),
    "excitation": Param(None, Check(_check_excitation_type), "probing force, None: off"),
}


class AdmittanceHandleEnv(EpisodeReplay, gym.Env):
    """A simulated human moves an admittance-controlled handle along a latent desired path.

    The agent adds an assistive force to the admittance dynamics; it should reduce the human's
    effort without pulling the handle away from where the human wants it.

    **Constructor**: ``AdmittanceHandleEnv(render_mode=None, human="impedance", preset="low",
    path="paper", config=None)``; ``human`` a name in :data:`impenv.envs.humans.HUMANS`
    (``"impedance"``, ``"two_link"``, ``"none"``: no grasp, u_int = 0, for admittance tests),
    ``preset`` in ``{"low", "high"}`` (Table I of the GP paper), ``path`` in ``{"paper",
    "flower", "circle"}`` or an (N, 2) waypoint array (m). ``config``: see
    :meth:`default_config` (the env's :data:`CONFIG_TABLE` plus the human's keys).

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
    ``info["reward_terms"]``. Scale (default weights): per step, 1 N RMS of interaction force
    costs 0.01, 1 cm RMS deviation from x_d costs 0.1 and a saturated action (‖a‖² = 2) costs
    0.02. The return is negative, and 0 only for a human who needs no force and never
    deviates. The registered ``reward_threshold`` is the scripted intention controller's
    return (see ``impenv/__init__.py``).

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

    **Rendering**: ``render_mode`` "rgb_array" (a 500 × 500 frame) or "human": workspace, path,
    human, handle, interaction (magenta) and assist (green) force arrows, x_d (red) on top
    (:mod:`impenv.envs.rendering`); :meth:`render_view` is the frames' world-to-pixel map.

    **Copies**: ``pickle`` and ``copy.deepcopy`` mid-episode continue bit-identically (the copy
    replays the episode, :mod:`impenv.envs.replay`).

    **Physics validity**: the config and every episode's human parameters are checked against
    the explicit integrator's limits (largest damping rate × physics_dt < 1 and largest angular
    frequency × physics_dt < 1 of the handle–grasp–hand system); violations raise
    ``ValueError`` naming the dominant parameter. A non-finite state raises
    :class:`impenv.envs.config.NonFiniteStateError` (a ValueError).

    **Reset options**: ``{"human_params": {...}}`` fixes any of the human's parameters
    (impedance: mass, damping, stiffness (2,), ff_error (2,), noise; two_link: u_cns,
    ff_error (2,), noise).

    **Switching the excitation**: :meth:`set_excitation` turns the probing force on (a spec as
    for the config key ``excitation``) or off (``None``) from the next reset; the running
    episode keeps its own.
    """

    #: constructor arguments of the running episode (differ from ``_ezpickle_args`` after a
    #: mid-episode :meth:`set_excitation`); None before the first reset
    _episode_args: tuple | None = None

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "render_fps": 100}

    @classmethod
    def default_config(cls, human: str = "impedance") -> dict[str, Any]:
        """Default configuration for ``human``: the env's :data:`CONFIG_TABLE` merged with the
        human's ``config_table`` (units in the tables' docs)."""
        check_choice("human", human, tuple(HUMANS))
        return {**defaults(CONFIG_TABLE), **HUMANS[human].default_config()}

    def __init__(
        self,
        render_mode: str | None = None,
        human: str = "impedance",
        preset: str = "low",
        path: str | np.ndarray = "paper",
        config: dict[str, Any] | None = None,
    ) -> None:
        EpisodeReplay.__init__(self, render_mode, human, preset, path, config)
        check_choice("render_mode", render_mode, (None, *self.metadata["render_modes"]))
        check_choice("human", human, tuple(HUMANS))
        check_choice("preset", preset, PRESETS)
        if isinstance(path, str):
            check_choice("path", path, PATH_NAMES)
        human_cls = HUMANS[human]
        _reject_other_humans_keys(human, config)
        cfg = merge_config(self.default_config(human), config)
        self.config = cfg
        validate(CONFIG_TABLE, cfg)
        human_cls.validate_config(cfg)
        self.render_mode = render_mode
        self.human_name = human
        self.preset = preset
        self._dt = float(cfg["physics_dt"])
        self._n_sub = bounded_ratio("agent_dt", cfg["agent_dt"], self._dt, _MAX_SUBSTEPS)
        self._excitation_cfg = ExcitationConfig.parse(
            cfg["excitation"], self._dt, float(cfg["max_assist_force"])
        )
        self.path: PeriodicPath = make_path(
            path, waypoint_speed=cfg["waypoint_speed"], smoothing=cfg["path_smoothing"]
        )
        self.path.check_workspace(cfg["workspace_half_width"], cfg["path_margin"])
        self.human: Human = human_cls(preset, cfg)
        self.human.check_path(self.path)
        self._sub = np.arange(self._n_sub + 1, dtype=np.float64)
        self._m = np.asarray(cfg["robot_mass"], dtype=np.float64) * np.ones(2)
        self._d = np.asarray(cfg["robot_damping"], dtype=np.float64) * np.ones(2)
        self._check_stability(self.human.hand_bounds(None), "config")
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
        self._viewer = Viewer(
            render_mode,
            RenderView(self._bounds(), FRAME_SIZE),
            self.metadata["render_fps"],
            "impenv AdmittanceHandle",
        )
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

    # --- excitation switch ----------------------------------------------------------------
    def set_excitation(self, excitation: Mapping[str, Any] | None) -> None:
        """Use the probing excitation ``excitation`` from the next :meth:`reset` on.

        ``excitation``: a dict of the config key ``excitation`` (:mod:`impenv.envs.excitation`:
        kind, rms N, band Hz, lines, start s, stop s, period s, spectrum; missing keys take
        their defaults) or ``None`` (off). It is validated now by
        :meth:`ExcitationConfig.parse` (``ValueError`` naming the field, e.g. an ``rms`` above
        ``max_assist_force``) and written to ``config["excitation"]``; the running episode
        keeps the excitation it was reset with. Copies (``pickle``, ``deepcopy``) keep both:
        the running episode continues as it was, the next reset uses the new setting.
        """
        parsed = ExcitationConfig.parse(
            excitation, self._dt, float(self.config["max_assist_force"])
        )
        spec = None if excitation is None else copy.deepcopy(dict(excitation))
        self.config["excitation"] = spec
        self._excitation_cfg = parsed
        args = list(self._ezpickle_args)
        args[4] = {**(args[4] or {}), "excitation": copy.deepcopy(spec)}
        self._ezpickle_args = tuple(args)

    def __getstate__(self) -> dict[str, Any]:
        state = super().__getstate__()
        if self._episode_args is not None and self._episode_args is not self._ezpickle_args:
            state["_ezpickle_args"] = self._episode_args  # rebuild and replay the running episode
            state["_next_excitation"] = (copy.deepcopy(self.config["excitation"]),)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        state = dict(state)
        pending = state.pop("_next_excitation", None)
        super().__setstate__(state)
        self._episode_args = self._ezpickle_args
        if pending is not None:
            self.set_excitation(pending[0])

    # --- physics validity -----------------------------------------------------------------
    def _check_stability(self, hand: tuple[float, float, float] | None, source: str) -> None:
        """Reject parameters beyond the explicit integrator's limits, per axis: the largest
        damping rate (1/s) and angular frequency (rad/s) of the handle (M_r, D_r) coupled by the
        grasp (k_g, d_g) to the hand (``hand``: smallest mass, largest damping and stiffness)
        must stay below 1 / physics_dt. ``source`` says what is checked ("config" or
        "human_params")."""
        cfg, dt = self.config, self._dt
        kg, dg = float(cfg["grasp_stiffness"]), float(cfg["grasp_damping"])
        for axis in range(2):
            m, d = float(self._m[axis]), float(self._d[axis])
            rate, omega = coupled_rates(m, d, kg, dg, hand)
            if rate * dt < 1.0 and omega * dt < 1.0:
                continue
            mu = m if hand is None else m * hand[0] / (m + hand[0])
            hp = "human_params" if source == "human_params" else "the human's parameters"
            if rate * dt >= 1.0:
                terms = {
                    "robot_damping / robot_mass": d / m,
                    "grasp_damping / reduced mass (robot_mass with the hand)": dg / mu,
                }
                if hand is not None:
                    terms[f"hand damping / hand mass ({hp})"] = hand[1] / hand[0]
                what, value = f"damping rate {rate:.4g} 1/s", rate * dt
            else:
                terms = {"grasp_stiffness / reduced mass (robot_mass with the hand)": kg / mu}
                if hand is not None:
                    terms[f"hand stiffness / hand mass ({hp})"] = hand[2] / hand[0]
                what, value = f"angular frequency {omega:.4g} rad/s", omega * dt
            dominant = max(terms, key=terms.get)  # type: ignore[arg-type]
            raise ValueError(
                f"unstable physics ({source}): the largest {what} times physics_dt = "
                f"{value:.3g} must be < 1 (limit {1.0 / dt:.4g} for physics_dt={dt}); dominated "
                f"by {dominant}. Got robot_mass={cfg['robot_mass']!r}, robot_damping="
                f"{cfg['robot_damping']!r}, grasp_stiffness={kg}, grasp_damping={dg}, hand "
                f"(mass, damping, stiffness) bounds={hand}"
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
        self._record_reset(options)
        self._episode_args = self._ezpickle_args
        obs, info = self._start_episode(options)
        if self.render_mode == "human":
            self.render()
        return obs, info

    def _start_episode(self, options: dict[str, Any]) -> tuple[np.ndarray, dict]:
        self._space = None  # an invalid draw below leaves the env un-reset
        params = self.human.sample_params(self.np_random, dict(options.get("human_params") or {}))
        self._check_stability(self.human.hand_bounds(params), "human_params")
        self.human_params = params
        x0, v0, a0, _ = self.path.evaluate(0.0)
        space = pymunk.Space()
        handle = pymunk.Body(float(self._m[0]), float("inf"))
        handle.position = (float(x0[0]), float(x0[1]))
        handle.velocity = (float(v0[0]), float(v0[1]))
        space.add(handle)
        self._handle = handle
        self.human.build(space, self.human_params, x0, v0, self._dt, handle)
        self._space = space
        self._k = 0
        self._u = np.zeros(2)
        self._action = np.zeros(2)
        rx, ry, rvx, rvy = float(x0[0]), float(x0[1]), float(v0[0]), float(v0[1])
        hand = self.human.hand_state()
        self._hand = hand
        kg, dg = self.config["grasp_stiffness"], self.config["grasp_damping"]
        fcx = kg * (hand[0] - rx) + dg * (hand[2] - rvx)
        fcy = kg * (hand[1] - ry) + dg * (hand[3] - rvy)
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
        return obs, info

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self._space is None:
            raise RuntimeError("call reset() before step()")
        a = check_action(action, (2,))
        self._record_action(a)
        obs, reward, info = self._advance(a)
        if self.render_mode == "human":
            self.render()
        return obs, reward, False, False, info

    def _advance(self, a: np.ndarray) -> tuple[np.ndarray, float, dict]:
        """Simulate one agent step with the validated action ``a``."""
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
        hand = self._hand
        hand_state = human.hand_state
        actuate = human.actuate
        step = space.step
        set_force = _SET_FORCE
        rows = []
        for k in range(n):
            actuate(k, hand, fcx, fcy)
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
            hand = hand_state()
            fcx = kg * (hand[0] - rx) + dg * (hand[2] - rvx)
            fcy = kg * (hand[1] - ry) + dg * (hand[3] - rvy)
            ux, uy = assist_rows[k + 1]
            rows.append(
                (rx, ry, rvx, rvy, (fcx + ux - dx * rvx) / mx, (fcy + uy - dy * rvy) / my, fcx, fcy)
            )
        self._state = (rx, ry, rvx, rvy, fcx, fcy)
        self._hand = hand
        self._k += n
        samples = np.array(rows)
        if not np.isfinite(samples).all():
            self._space = None
            raise NonFiniteStateError(
                f"the physics diverged (non-finite handle state or grasp force at t = "
                f"{self._k * dt:.3f} s); the config or human_params lie outside the validated "
                "ranges"
            )
        noise = rnd[:, 2:] * self.config["force_noise_std"]
        if ex is None:
            assist = np.empty((n, 2))
            assist[:] = u
        else:
            assist = np.array(assist_rows[1:])
        obs, reward, info = self._finish(
            samples, noise, times[1:], xd[1:], vd[1:], ad[1:], ex, assist
        )
        return obs, reward, info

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
        hx, hy = self._hand[0], self._hand[1]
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
        """The square world region (m) of the frames: the workspace and the human's points."""
        w = self._w + 0.01
        x0, x1, y0, y1 = -w, w, -w, w
        extra = self.human.view_points(self.path)
        if len(extra):
            x0, x1 = min(x0, extra[:, 0].min()) - 0.02, max(x1, extra[:, 0].max()) + 0.02
            y0, y1 = min(y0, extra[:, 1].min()) - 0.02, max(y1, extra[:, 1].max()) + 0.02
        span = max(x1 - x0, y1 - y0)
        cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        return (cx - span / 2, cx + span / 2, cy - span / 2, cy + span / 2)

    def render_view(self) -> RenderView:
        """The world-to-pixel map of the frames :meth:`render` draws (fixed per env):
        ``bounds`` (x0, x1, y0, y1) m and ``size`` (width, height) px, a read-only dict with
        those keys (also attributes); ``render_view().pixel(p)`` is the pixel of world point p."""
        return self._viewer.view

    def render(self) -> np.ndarray | None:
        """Draw workspace, path, human, handle, force arrows and, on top, the desired point
        (:func:`impenv.envs.rendering.draw_handle_scene`)."""
        if self.render_mode is None:
            gym.logger.warn(
                "You are calling render method without specifying any render mode. "
                'You can specify the render_mode at initialization, e.g. render_mode="rgb_array"'
            )
            return None
        if self._space is None:
            raise RuntimeError("call reset() before render()")
        cv = self._viewer.canvas()
        pos, xd, force = self._last
        draw_handle_scene(
            cv,
            half_width=self._w,
            outline=self.path.outline(),
            position=pos,
            x_d=xd,
            force=force,
            assist=self._u,
            draw_human=lambda canvas: self.human.draw(canvas, pos),
        )
        return cv.present()

    def close(self) -> None:
        self._viewer.close()


def _reject_other_humans_keys(human: str, config: dict[str, Any] | None) -> None:
    """A clear error for a config key that belongs to another human than ``human``."""
    own = set(CONFIG_TABLE) | set(HUMANS[human].config_table)
    for key in sorted(set(config or {}) - own):
        owners = [name for name, cls in HUMANS.items() if key in cls.config_table]
        if owners:
            raise ValueError(
                f"config key {key!r} belongs to human {owners}, not to human={human!r}; "
                f"allowed keys are {sorted(own)}"
            )
