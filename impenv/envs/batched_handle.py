"""Batched AdmittanceHandle: N handles stepped together as one ``gymnasium.vector.VectorEnv``.

``gym.make_vec("impenv/AdmittanceHandle-v0", num_envs=N, vectorization_mode="vector_entry_point",
**kwargs)`` builds :class:`BatchedAdmittanceHandleEnv`. Sub-env ``i`` reproduces
:class:`~impenv.envs.admittance_handle.AdmittanceHandleEnv` with the same arguments (to float
rounding): same physics, human, path, sensor noise, reward and ``info``.

Physics. Every body of the single env that moves freely under explicitly applied forces (the
handle; the impedance human's hand) is integrated in numpy with pymunk's own update order for a
body without constraints or collisions (``x ← x + v dt``, then ``v ← v + (F m⁻¹) dt``, F the
force set before the step), which is bit-identical to ``pymunk.Space.step`` for such a body.
The two-link arms, whose joints pymunk's constraint solver handles, stay pymunk bodies: all N
arms live in one ``pymunk.Space`` (the arms share no constraint and no collision shape, so each
steps as it does alone), and their torques and states are written and read in one call per
physics step through :mod:`pymunk.batch`. Humans, paths, sensors and rewards are batched numpy.

Randomness. Sub-env ``i`` owns a generator that draws exactly what the single env's
``np_random`` draws, in the same order (its step noise is drawn a chunk of steps ahead and the
generator rewound at a reset to the draws actually used); ``reset(seed=s)`` seeds sub-env ``i``
with ``s + i`` (as Gymnasium's own vector envs do), a list gives one seed per sub-env. The
config's ``excitation`` is supported (one excitation signal per sub-env).

Autoreset (``metadata["autoreset_mode"]``, Gymnasium 1.x): ``NEXT_STEP`` (default: the step
after a sub-env's episode ended resets it, returning its reset observation, reward 0 and its
reset info, and ignores its action), ``SAME_STEP`` (the sub-env is reset within the step that
ended it; ``info["final_obs"]`` (object array) and ``info["final_info"]`` hold the last
observation and info of the ended episodes, with masks ``_final_obs``/``_final_info``) or
``DISABLED`` (reset sub-envs with ``reset(options={"reset_mask": mask})``). Episodes are
truncated after ``max_episode_steps`` steps (the registered 2880 through ``make_vec``);
they never terminate.

``info`` is batched the vector way: every key of the single env's info holds the stacked values
of all sub-envs (leading axis N) with a boolean mask ``_key``; nested dicts (``reward_terms``,
``human_params``) likewise. ``info["sensor"]`` and ``info["truth"]`` are :class:`RecordBatch`
objects: ``info["sensor"][i]`` is sub-env ``i``'s :class:`~impenv.contracts.SensorBatch` and
the stacked arrays (``.position`` (N, n, 2) …, padded where sub-envs took fewer samples, see
``.count``) serve batched consumers such as :mod:`impenv.wrappers.batched`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
import pymunk
import pymunk.batch as pb
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from impenv.contracts import HandleTruth, RecordBatch, SensorBatch
from impenv.envs.admittance_handle import AdmittanceHandleEnv
from impenv.envs.config import NonFiniteStateError, check_action, require_choice
from impenv.envs.humans import ARM_COM, ARM_LENGTHS

__all__ = ["BatchedAdmittanceHandleEnv", "RecordBatch"]  # RecordBatch re-exported from contracts

_PATH_CHUNK = 20000  # physics samples of the desired path tabulated at once
_NOISE_CHUNK = 64  # agent steps of step noise drawn at once per sub-env
_ARM_FIELDS = (
    pb.BodyFields.ANGLE
    | pb.BodyFields.POSITION
    | pb.BodyFields.VELOCITY
    | pb.BodyFields.ANGULAR_VELOCITY
)
_ARM_FORCES = pb.BodyFields.FORCE | pb.BodyFields.TORQUE


def _autoreset_mode(mode: AutoresetMode | str) -> AutoresetMode:
    if isinstance(mode, AutoresetMode):
        return mode
    for m in AutoresetMode:
        if mode in (m.value, m.name):
            return m
    raise ValueError(
        f"autoreset_mode must be one of {[m.value for m in AutoresetMode]}, got {mode!r}"
    )


class BatchedAdmittanceHandleEnv(VectorEnv):
    """N AdmittanceHandle sub-envs stepped together (see the module docstring).

    **Constructor**: ``BatchedAdmittanceHandleEnv(num_envs=1, render_mode=None,
    human="impedance", preset="low", path="paper", config=None, max_episode_steps=None,
    autoreset_mode="NextStep")``; ``human``, ``preset``, ``path`` and ``config`` are those of
    :class:`~impenv.envs.admittance_handle.AdmittanceHandleEnv` and validated by it.

    **Spaces**: ``single_observation_space`` ``Box(float32, (6,))`` and
    ``single_action_space`` ``Box(-1, 1, (2,), float32)`` are the single env's (its docstring
    has the tables: position m, velocity m/s, measured force N; assistive force ×
    ``max_assist_force`` N); ``observation_space`` (N, 6) and ``action_space`` (N, 2) batch them.
    Finite actions outside [-1, 1] are clipped, non-finite ones raise ``ValueError``.

    **Reward, episode, info**: per sub-env those of the single env; ``observation_layout`` is
    the single env's (per row). ``render()`` (``render_mode="rgb_array"``) draws sub-env 0.

    **Reset options**: the single env's (``{"human_params": {...}}``, applied to every sub-env
    being reset) and ``"reset_mask"`` (bool (N,)) to reset only some sub-envs.
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["rgb_array"],
        "render_fps": 100,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        render_mode: str | None = None,
        human: str = "impedance",
        preset: str = "low",
        path: str | np.ndarray = "paper",
        config: dict[str, Any] | None = None,
        max_episode_steps: int | None = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
    ) -> None:
        if isinstance(num_envs, bool) or not (
            isinstance(num_envs, int | np.integer) and num_envs >= 1
        ):
            raise ValueError(f"num_envs must be an integer >= 1, got {num_envs!r}")
        require_choice("render_mode", render_mode, (None, *self.metadata["render_modes"]))
        if max_episode_steps is not None and not (
            isinstance(max_episode_steps, int | np.integer) and max_episode_steps >= 1
        ):
            raise ValueError(
                f"max_episode_steps must be an integer >= 1 or None, got {max_episode_steps!r}"
            )
        # the single env validates human, preset, path and config and owns path and human model
        self.single = AdmittanceHandleEnv(human=human, preset=preset, path=path, config=config)
        cfg = self.single.config
        self.config = cfg
        self.num_envs = int(num_envs)
        self.render_mode = render_mode
        self.human_name = human
        self.preset = preset
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self.autoreset_mode = _autoreset_mode(autoreset_mode)
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode}
        self.single_observation_space = self.single.observation_space
        self.single_action_space = self.single.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_layout = self.single.observation_layout
        self.path = self.single.path
        self.human = self.single.human  # parameter sampling and (two_link) kinematics

        N = self.num_envs
        self._dt = float(cfg["physics_dt"])
        self._n = round(cfg["agent_dt"] / cfg["physics_dt"])
        self._sub = np.arange(self._n + 1, dtype=np.float64)
        self._m = np.asarray(cfg["robot_mass"], dtype=np.float64) * np.ones(2)
        self._d = np.asarray(cfg["robot_damping"], dtype=np.float64) * np.ones(2)
        self._w = float(cfg["workspace_half_width"])
        self._obs_high = self.single_observation_space.high.astype(np.float64)
        self._obs_low = self.single_observation_space.low.astype(np.float64)
        self._excite = cfg.get("excitation") is not None
        if self._excite:
            from impenv.envs.excitation import Excitation, ExcitationConfig

            ex_cfg = ExcitationConfig.parse(
                cfg["excitation"], self._dt, float(cfg["max_assist_force"])
            )
            self._excitations = [Excitation(ex_cfg, self._dt) for _ in range(N)]
        tau = float(cfg.get("neural_noise_tau", 0.0))  # "none" has no noise keys
        self._za = math.exp(-self._dt / tau) if tau > 0 else 0.0
        self._zb = math.sqrt(1.0 - self._za * self._za)
        self._rngs: list[np.random.Generator | None] = [None] * N
        # step noise drawn ahead in chunks unless a noise excitation shares the generator
        per_step = self._excite and ex_cfg.kind == "noise"
        self._chunk_len = self._n * (1 if per_step else _NOISE_CHUNK)
        self._noise = np.zeros((N, self._chunk_len, 4))
        self._chunk_pos = np.full(N, self._chunk_len, dtype=np.int64)
        self._chunk_state: list[dict | None] = [None] * N
        self._seeds: list[int | None] = [None] * N
        self._x0, self._v0, self._a0, _ = self.path.evaluate(0.0)
        self._path_c0 = 0
        self._path_tab: tuple[np.ndarray, ...] = ()
        if human == "two_link":
            self._space = pymunk.Space()
            self._arms: list[Any] = [None] * N
            self._tip = ARM_LENGTHS[1] - ARM_COM[1]
            self._order = np.zeros(2 * N, dtype=np.intp)
            self._force_rows = np.zeros((2 * N + 1, 3))  # + a zero row for the static body
            self._buf = pb.Buffer()
            self._fbuf = pb.Buffer()
        self._viewer: Any = None
        self._const_imp: tuple[np.ndarray, ...] | None = None
        self._started = False
        self._autoreset = np.zeros(N, dtype=bool)
        self._steps = np.zeros(N, dtype=np.int64)
        self._everyone = np.arange(N)
        self._all_true = np.ones(N, dtype=bool)
        self._all_true.flags.writeable = False  # one shared mask for the keys of a full info
        self._durations = np.full(N, self.path.duration)

    # ------------------------------------------------------------------ seeding
    def _seed_list(self, seed: int | Sequence[int | None] | None) -> list[int | None]:
        N = self.num_envs
        if seed is None:
            return [None] * N
        if isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            return [int(seed) + i for i in range(N)]
        seeds = list(seed)
        if len(seeds) != N:
            raise ValueError(f"seed list must have num_envs={N} entries, got {len(seeds)}")
        return [None if s is None else int(s) for s in seeds]

    def _rng(self, i: int, seed: int | None) -> np.random.Generator:
        """Sub-env ``i``'s generator, positioned where the single env's would be: a new one
        for a seed, else the old one rewound past the unused pre-drawn step noise."""
        if seed is not None or self._rngs[i] is None:
            self._rngs[i], self._seeds[i] = seeding.np_random(seed)
        elif self._chunk_state[i] is not None:
            rng = self._rngs[i]
            rng.bit_generator.state = self._chunk_state[i]
            if self._chunk_pos[i]:
                rng.standard_normal((int(self._chunk_pos[i]), 4))  # the draws actually used
        self._chunk_state[i] = None
        self._chunk_pos[i] = self._chunk_len
        return self._rngs[i]

    def _step_noise(self, active: np.ndarray) -> np.ndarray:
        """The (N, n, 4) standard normal draws of this step (zeros for inactive sub-envs).

        Each sub-env's draws come from its generator in the single env's order. Unless the
        excitation draws from it too, they are drawn :data:`_NOISE_CHUNK` steps at a time
        (the generator's state at the chunk start is kept, so that a reset rewinds it to
        exactly the draws used)."""
        N, n = self.num_envs, self._n
        if self._chunk_len == n:  # drawn step by step
            rnd = np.zeros((N, n, 4))
            for i in active:
                self._rngs[i].standard_normal(out=rnd[i])
            return rnd
        pos, buf = self._chunk_pos, self._noise
        for i in active[pos[active] + n > self._chunk_len]:
            rng = self._rngs[i]
            self._chunk_state[i] = rng.bit_generator.state
            rng.standard_normal(out=buf[i])
            pos[i] = 0
        if active.size == N and np.all(pos == pos[0]):
            p = int(pos[0])
            rnd = buf[:, p : p + n]
        else:
            rnd = np.zeros((N, n, 4))
            rnd[active] = buf[active[:, None], pos[active, None] + np.arange(n)]
        pos[active] += n
        return rnd

    # ------------------------------------------------------------------ path table
    def _desired(self, k: np.ndarray, m: int) -> tuple[np.ndarray, ...]:
        """x_d, ẋ_d, ẍ_d (and for the arm q_d, q̇_d, τ_FF) at samples k_i .. k_i+m-1, time-major
        (m, N, 2), or (m, 1, 2) views when every sub-env is at the same sample."""
        lo, hi = int(k.min()), int(k.max())
        c0 = self._path_c0
        if not self._path_tab or lo < c0 or hi + m > c0 + len(self._path_tab[0]):
            c0 = lo
            size = max(hi + m - lo, _PATH_CHUNK)
            times = (c0 + np.arange(size, dtype=np.float64)) * self._dt
            tab = list(self.path.evaluate(times)[:3])
            if self.human_name == "two_link":
                tab += list(self._arm_feedforward(*tab))
            self._path_c0, self._path_tab = c0, tuple(tab)
        if lo == hi:
            return tuple(t[lo - c0 : lo - c0 + m, None, :] for t in self._path_tab)
        idx = np.arange(m)[:, None] + (k - c0)[None, :]
        return tuple(t[idx] for t in self._path_tab)

    def _arm_feedforward(
        self, xd: np.ndarray, vd: np.ndarray, ad: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Desired joint angles, rates and the unscaled feedforward torque (the human's
        ``feedforward`` with ``ff_error`` = 0; each sub-env scales it by ``1 + ff_error``)."""
        from impenv.envs.humans import HUMANS

        arm = HUMANS["two_link"](self.preset, self.config)
        params = arm.sample_params(np.random.default_rng(0), {"ff_error": (0.0, 0.0)})
        arm.build(pymunk.Space(), params, self._x0, self._v0, self._dt)
        return arm.feedforward(xd, vd, ad)

    # ------------------------------------------------------------------ reset
    def reset(
        self,
        *,
        seed: int | Sequence[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset all sub-envs (or those of ``options["reset_mask"]``); see the class docstring."""
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        seeds = self._seed_list(seed)
        if mask is None:
            mask = np.ones(self.num_envs, dtype=bool)
        else:
            if not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_):
                raise TypeError("options['reset_mask'] must be a numpy bool array")
            if mask.shape != (self.num_envs,) or not mask.any():
                raise ValueError(
                    f"options['reset_mask'] must have shape ({self.num_envs},) and a True entry"
                )
            if not self._started:
                raise RuntimeError("call reset() without reset_mask first")
        if isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            self._np_random, self._np_random_seed = seeding.np_random(int(seed))
        idx = np.flatnonzero(mask)
        raw = self._reset_raw(idx, [seeds[i] for i in idx], options) if self._started else None
        if raw is None:
            self._alloc()
            raw = self._reset_raw(idx, [seeds[i] for i in idx], options)
            self._started = True
        self._autoreset[idx] = False
        self._steps[idx] = 0
        obs, _, info = self._finish(raw, idx)
        return obs, _remask(info, mask)

    def _alloc(self) -> None:
        N = self.num_envs
        self._k = np.zeros(N, dtype=np.int64)
        self._R = np.zeros((N, 2))
        self._RV = np.zeros((N, 2))
        self._FC = np.zeros((N, 2))
        self._H = np.zeros((N, 2))
        self._HV = np.zeros((N, 2))
        self._Z = np.zeros((N, 2))
        self._U = np.zeros((N, 2))
        self._A = np.zeros((N, 2))
        self._E = np.zeros((N, 2))  # last excitation sample
        self._noise_c = np.zeros(N)
        self.human_params: list[dict[str, Any]] = [{} for _ in range(N)]
        self._hp: dict[str, np.ndarray] = {}  # the same, stacked (N, ...) per key
        if self.human_name == "impedance":
            self._hm = np.ones((N, 2))
            self._hd = np.zeros((N, 2))
            self._hk = np.zeros((N, 2))
            self._hff = np.zeros((N, 2))
        elif self.human_name == "two_link":
            self._kq = np.zeros((N, 2, 2))
            self._dqg = np.zeros((N, 2, 2))
            self._ffs = np.ones((N, 2))
            self._arm_state = np.zeros((N, 2, 6))  # (upper, fore) × (angle, x, y, vx, vy, w)
        # per-step raw results (filled by step / reset)
        n = self._n
        self._raw = {
            "samples": np.zeros((N, n, 8)),
            "noise": np.zeros((N, n, 2)),
            "t": np.zeros((N, n)),
            "xd": np.zeros((N, n, 2)),
            "vd": np.zeros((N, n, 2)),
            "ad": np.zeros((N, n, 2)),
            "assist": np.zeros((N, n, 2)),
            "excitation": np.zeros((N, n, 2)) if self._excite else None,
            "count": np.full(N, n, dtype=np.intp),
        }

    def _reset_raw(
        self, idx: np.ndarray, seeds: list[int | None], options: dict[str, Any]
    ) -> dict[str, Any]:
        """Reset sub-envs ``idx``: draw their episode (as the single env's reset) and write
        their reset sample as row 0 of the raw step arrays (count 1)."""
        unknown = sorted(set(options) - {"human_params"})
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; allowed: ['human_params']")
        overrides = dict(options.get("human_params") or {})
        std = self.config["force_noise_std"]
        raw = self._raw
        x0, v0, a0 = self._x0, self._v0, self._a0
        noises, exs = [], []
        for i, s in zip(idx, seeds, strict=True):
            rng = self._rng(int(i), s)
            params = self.human.sample_params(rng, overrides)
            self.single._check_stability(self.human.hand_bounds(params), "human_params")
            self.human_params[i] = params
            self._set_human(int(i), params)
            noises.append(rng.normal(0.0, std, size=(1, 2))[0])
            if self._excite:
                exs.append(self._excitations[i].reset(rng)[0])
        if not self._hp:  # first reset (of all sub-envs): stack the parameters
            self._hp = {
                key: np.array([p[key] for p in self.human_params], dtype=np.float64)
                for key in self.human_params[0]
            }
        else:
            for i in idx:
                for key, v in self.human_params[i].items():
                    self._hp[key][i] = v
        self._const_imp = None
        self._k[idx] = 0
        self._R[idx] = x0
        self._RV[idx] = v0
        self._Z[idx] = 0.0
        self._U = self._U.copy()  # earlier infos hold views of these
        self._A = self._A.copy()
        self._U[idx] = 0.0
        self._A[idx] = 0.0
        hand, hand_v = self._hand_state(idx)
        kg, dg = self.config["grasp_stiffness"], self.config["grasp_damping"]
        fc = kg * (hand - x0) + dg * (hand_v - v0)
        self._FC[idx] = fc
        ex = np.array(exs) if self._excite else np.zeros((idx.size, 2))
        self._E[idx] = ex
        first = np.full((idx.size, 8), np.nan)
        first[:, 0:2] = x0
        first[:, 2:4] = v0
        first[:, 4:6] = (
            (fc + ex - self._d * v0) / self._m if self._excite else (fc - self._d * v0) / self._m
        )
        first[:, 6:8] = fc
        values = {
            "samples": first,
            "xd": x0,
            "vd": v0,
            "ad": a0,
            "assist": ex,
            "excitation": ex if self._excite else None,
            "noise": np.array(noises),
            "t": 0.0,
        }
        for key, v in values.items():
            if v is None:
                continue
            arr = np.array(raw[key])  # a fresh array: earlier infos keep their views
            arr[idx] = np.nan
            arr[idx, 0] = v
            raw[key] = arr
        raw["count"] = raw["count"].copy()
        raw["count"][idx] = 1
        return raw

    def _set_human(self, i: int, params: dict[str, Any]) -> None:
        """Per-episode constants of sub-env ``i``'s human (as its ``build``)."""
        self._noise_c[i] = float(params.get("noise", 0.0))
        if self.human_name == "impedance":
            m = params["mass"]
            self._hm[i] = m
            self._hd[i] = params["damping"]
            self._hk[i] = params["stiffness"]
            self._hff[i] = [float(m[j] * (1.0 + params["ff_error"][j])) for j in range(2)]
            self._H[i] = self._x0
            self._HV[i] = self._v0
        elif self.human_name == "two_link":
            self._build_arm(i, params)

    def _build_arm(self, i: int, params: dict[str, Any]) -> None:
        """Replace sub-env ``i``'s arm in the shared space by a fresh one (the human's build)."""
        from impenv.envs.humans import HUMANS

        old = self._arms[i]
        if old is not None:
            # creation order (shoulder, elbow): the space's constraint order, and so the
            # solver's results, must not depend on set iteration (memory addresses)
            joints = dict.fromkeys([*old.upper.constraints, *old.fore.constraints])
            self._space.remove(*joints, old.upper, old.fore)
        arm = HUMANS["two_link"](self.preset, self.config)
        arm.build(self._space, params, self._x0, self._v0, self._dt)
        self._arms[i] = arm
        self._kq[i] = arm.kq
        self._dqg[i] = arm.dq_gain
        self._ffs[i] = 1.0 + np.asarray(params["ff_error"], dtype=float)
        self._arm_state[i, 0] = self._body_row(arm.upper)
        self._arm_state[i, 1] = self._body_row(arm.fore)
        if all(a is not None for a in self._arms):
            self._body_order()

    @staticmethod
    def _body_row(b: pymunk.Body) -> list[float]:
        return [b.angle, *b.position, *b.velocity, b.angular_velocity]

    def _body_order(self) -> None:
        """Native body order of the space -> (sub-env, 0 upper / 1 fore) rows."""
        buf = self._buf
        buf.clear()
        pb.get_space_bodies(self._space, pb.BodyFields.BODY_ID, buf)
        ids = np.frombuffer(buf.int_buf(), dtype=np.uintp).copy()
        where = {}
        for i, arm in enumerate(self._arms):
            where[arm.upper.id] = 2 * i
            where[arm.fore.id] = 2 * i + 1
        dummy = 2 * self.num_envs  # other bodies the space lists (its static body)
        self._order = np.array([where.get(int(b), dummy) for b in ids], dtype=np.intp)

    def _hand_state(self, idx: np.ndarray | slice) -> tuple[np.ndarray, np.ndarray]:
        """Hand position (m) and velocity (m/s) of sub-envs ``idx``, (n, 2) each."""
        if self.human_name == "impedance":
            return self._H[idx], self._HV[idx]
        if self.human_name == "none":
            return self._R[idx], self._RV[idx]
        fore = self._arm_state[idx, 1]
        th, w = fore[:, 0], fore[:, 5]
        rx, ry = self._tip * np.cos(th), self._tip * np.sin(th)
        pos = np.stack([fore[:, 1] + rx, fore[:, 2] + ry], -1)
        vel = np.stack([fore[:, 3] - w * ry, fore[:, 4] + w * rx], -1)
        return pos, vel

    # ------------------------------------------------------------------ step
    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        N = self.num_envs
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (N, 2):
            raise ValueError(f"actions must have shape ({N}, 2), got {a.shape}")
        a = check_action(a, (N, 2))
        mode = self.autoreset_mode
        if mode == AutoresetMode.DISABLED and self._autoreset.any():
            raise RuntimeError(
                "sub-envs "
                f"{np.flatnonzero(self._autoreset).tolist()} ended their episode: reset them "
                "with reset(options={'reset_mask': mask}) (autoreset_mode DISABLED)"
            )
        resetting = self._autoreset.copy() if mode == AutoresetMode.NEXT_STEP else np.zeros(N, bool)
        everyone = not resetting.any()
        active = self._everyone if everyone else np.flatnonzero(~resetting)
        raw = self._simulate(a, active)
        if everyone:
            self._steps += 1
            done = (
                self._steps >= self.max_episode_steps
                if self.max_episode_steps is not None
                else np.zeros(N, dtype=bool)
            )
        else:
            self._steps[active] += 1
            done = np.zeros(N, dtype=bool)
            if self.max_episode_steps is not None:
                done[active] = self._steps[active] >= self.max_episode_steps
        truncated = done.copy()
        terminated = np.zeros(N, dtype=bool)
        if mode == AutoresetMode.NEXT_STEP:
            reset_idx = np.flatnonzero(resetting)
            if reset_idx.size:
                self._reset_raw(reset_idx, [None] * reset_idx.size, {})
                self._steps[reset_idx] = 0
            obs, reward, info = self._finish(raw, np.arange(N))
            reward[reset_idx] = 0.0
            self._autoreset = done
        elif mode == AutoresetMode.SAME_STEP and done.any():
            final_obs, reward, final_info = self._finish(raw, np.arange(N))
            d_idx = np.flatnonzero(done)
            self._reset_raw(d_idx, [None] * d_idx.size, {})
            self._steps[d_idx] = 0
            obs, _, info = self._finish(raw, np.arange(N))
            fo = np.full(N, None, dtype=object)
            for i in d_idx:
                fo[i] = final_obs[i]
            info["final_obs"], info["_final_obs"] = fo, done.copy()
            info["final_info"] = _remask(final_info, done)
            info["_final_info"] = done.copy()
        else:
            obs, reward, info = self._finish(raw, np.arange(N))
            self._autoreset = done
        return obs, reward, terminated, truncated, info

    def _simulate(self, a: np.ndarray, active: np.ndarray) -> dict[str, Any]:
        """Advance the ``active`` sub-envs by one agent step (all are integrated; the others'
        results are overwritten by their reset). Fills the raw step arrays.

        Arrays indexed by substep are time-major and contiguous, (n + 1, N, 2), so that a
        substep's operands are plain (N, 2) arrays."""
        N, n, dt = self.num_envs, self._n, self._dt
        cfg = self.config
        raw = self._raw
        if active.size == N:
            self._A = a
            self._U = a * cfg["max_assist_force"]
        else:
            self._A = self._A.copy()
            self._U = self._U.copy()
            self._A[active] = a[active]
            self._U[active] = a[active] * cfg["max_assist_force"]
        U = self._U  # replaced, never modified in place: the info's assist arrays are views
        k = self._k
        tab = self._desired(k, n + 1)
        # contiguous (n + 1, N, 2) rows: a substep's operands are plain (N, 2) arrays
        xd, vd, ad = (_rows(t, N) for t in tab[:3])
        rnd = self._step_noise(active)
        ex = np.zeros((N, n, 2)) if self._excite else None
        if self._excite:
            for i in active:
                ex[i] = self._excitations[i].advance(n, self._rngs[i])
        if self._excite:
            assist = U[None] + np.concatenate([self._E[None], ex.transpose(1, 0, 2)], axis=0)
            self._E[active] = ex[active, -1]
        else:
            assist = np.broadcast_to(U[None], (n + 1, N, 2))
        assist = np.ascontiguousarray(assist)
        zw = np.ascontiguousarray((self._zb * rnd[:, :, :2]).transpose(1, 0, 2))  # (n, N, 2)
        kg, dg, w = cfg["grasp_stiffness"], cfg["grasp_damping"], self._w
        mass, damp = self._m, self._d
        # the handle body has mass m_x: y forces are scaled by m_x / m_y (as the single env)
        yscale = np.array([1.0, mass[0] / mass[1]])
        minv = 1.0 / mass[0]
        R, RV, FC = self._R, self._RV, self._FC
        human = self.human_name
        c = self._noise_c[:, None]
        za = self._za
        Z = self._Z
        rows: list[np.ndarray] = []  # per substep: position, velocity, net force, grasp force
        if human == "impedance":
            H, HV = self._H, self._HV
            hd, hk = self._hd, self._hk
            hff_ad = self._hff[None] * ad[:n]  # (n, N, 2) feedforward m (1 + ff_error) ẍ_d
            hscale = np.stack([np.ones(N), self._hm[:, 0] / self._hm[:, 1]], -1)
            hminv = (1.0 / self._hm[:, 0])[:, None]
        elif human == "two_link":
            arm = self._arm_state
            q_d, dq_d = (_rows(t, N) for t in tab[3:5])
            tau = tab[5][:n] * self._ffs[None]
            kq = self._kq.reshape(N, 4).T.copy()
            dqg = self._dqg.reshape(N, 4).T.copy()
            tip = self._tip
            space, buf, fbuf = self._space, self._buf, self._fbuf
            frows = self._force_rows
            fr = frows[: 2 * N].reshape(N, 2, 3)
            order = self._order
            flat = np.zeros((2 * N + 1, 6))
            cz = c[:, 0]
        # net handle force before the first substep (the single env's force expression)
        G = FC + assist[0] - damp * RV
        for j in range(n):
            if human == "impedance":
                F = hff_ad[j] + hd * (vd[j] - HV) + hk * (xd[j] - H)
                Z = za * Z + zw[j]
                F = F + c * np.abs(F) * Z
                HF = (F - FC) * hscale
            elif human == "two_link":
                q1, w1 = arm[:, 0, 0], arm[:, 0, 5]
                th, wf = arm[:, 1, 0], arm[:, 1, 5]
                rxa, rya = tip * np.cos(th), tip * np.sin(th)
                e1 = q_d[j, :, 0] - q1
                e2 = q_d[j, :, 1] - (th - q1)
                de1 = dq_d[j, :, 0] - w1
                de2 = dq_d[j, :, 1] - (wf - w1)
                ff = tau[j]
                t1 = ff[:, 0] + kq[0] * e1 + kq[1] * e2 + dqg[0] * de1 + dqg[1] * de2
                t2 = ff[:, 1] + kq[2] * e1 + kq[3] * e2 + dqg[2] * de1 + dqg[3] * de2
                Z = za * Z + zw[j]
                t1 = t1 + cz * np.abs(t1) * Z[:, 0]
                t2 = t2 + cz * np.abs(t2) * Z[:, 1]
                fr[:, 0, 2] = t1 - t2
                fr[:, 1, 0:2] = -FC
                fr[:, 1, 2] = t2 - rxa * FC[:, 1] + rya * FC[:, 0]
                fdata = frows[order]
                fbuf.set_float_buf(fdata.ravel())
                pb.set_space_bodies(space, _ARM_FORCES, fbuf)
                space.step(dt)
                buf.clear()
                pb.get_space_bodies(space, _ARM_FIELDS, buf)
                flat[order] = np.frombuffer(buf.float_buf(), dtype=np.float64).reshape(-1, 6)
                arm = flat[: 2 * N].reshape(N, 2, 6).copy()
            R = R + RV * dt
            RV = RV + ((G * yscale) * minv) * dt
            if human == "impedance":
                H = H + HV * dt
                HV = HV + (HF * hminv) * dt
            if np.abs(R).max() >= w:
                hit_hi, hit_lo = R >= w, R <= -w
                RV = np.where(
                    hit_hi, np.minimum(RV, 0.0), np.where(hit_lo, np.maximum(RV, 0.0), RV)
                )
                R = np.where(hit_hi, w, np.where(hit_lo, -w, R))
            if human == "impedance":
                FC = kg * (H - R) + dg * (HV - RV)
            elif human == "two_link":
                th, wf = arm[:, 1, 0], arm[:, 1, 5]
                rxa, rya = tip * np.cos(th), tip * np.sin(th)
                hp = np.stack([arm[:, 1, 1] + rxa, arm[:, 1, 2] + rya], -1)
                hv = np.stack([arm[:, 1, 3] - wf * rya, arm[:, 1, 4] + wf * rxa], -1)
                FC = kg * (hp - R) + dg * (hv - RV)
            else:
                FC = kg * (R - R) + dg * (RV - RV)
            G = FC + assist[j + 1] - damp * RV
            rows += (R, RV, G, FC)
        # (n, 4, N, 2) -> (N, n, 8): position, velocity, acceleration, grasp force
        samples = np.array(rows).reshape(n, 4, N, 2).transpose(2, 0, 1, 3).reshape(N, n, 8)
        samples[:, :, 4:6] /= mass  # commanded acceleration (F_net / M_r)
        if not np.isfinite(samples if active.size == N else samples[active]).all():
            bad = active[~np.isfinite(samples[active]).all(axis=(1, 2))]
            raise NonFiniteStateError(
                f"the physics diverged in sub-env(s) {bad.tolist()} (non-finite handle state or "
                "grasp force); the config or human_params lie outside the validated ranges"
            )
        self._R, self._RV, self._FC, self._Z = R, RV, FC, Z
        if human == "impedance":
            self._H, self._HV = H, HV
        elif human == "two_link":
            self._arm_state = arm
        self._k = k + n
        raw["samples"] = samples
        raw["noise"] = rnd[:, :, 2:] * cfg["force_noise_std"]
        raw["t"] = (k[:, None] + self._sub[None, 1:]) * dt
        for key, arr in (("xd", xd), ("vd", vd), ("ad", ad), ("assist", assist)):
            raw[key] = arr[1:].transpose(1, 0, 2)
        if self._excite:
            raw["excitation"] = ex
        raw["count"] = np.full(N, n, dtype=np.intp)
        return raw

    # ------------------------------------------------------------------ outputs
    def _impedance_matrices(self) -> tuple[np.ndarray, ...]:
        """Current hand mass, damping, stiffness (N, 2, 2) (as the humans' impedance_matrices)
        and their diagonals (3, N, 2)."""
        N = self.num_envs
        if self.human_name != "two_link":
            if self._const_imp is None:  # constant over an episode: recomputed after resets
                if self.human_name == "impedance":
                    eye = np.eye(2)
                    mats = [v[:, :, None] * eye for v in (self._hm, self._hd, self._hk)]
                else:
                    mats = [np.zeros((N, 2, 2)) for _ in range(3)]
                self._const_imp = (*mats, np.stack([m.diagonal(0, 1, 2) for m in mats]))
            return tuple(m.copy() for m in self._const_imp)
        q1 = self._arm_state[:, 0, 0]
        q2 = self._arm_state[:, 1, 0] - q1
        jinv = np.linalg.inv(self.human.jacobian(q1, q2))
        jt = np.swapaxes(jinv, 1, 2)
        mats = [jt @ x @ jinv for x in (self.human.mass_matrix(q2), self._dqg, self._kq)]
        return (*mats, np.stack([m.diagonal(0, 1, 2) for m in mats]))

    def _finish(
        self, raw: dict[str, Any], idx: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
        """Observations, rewards and the vector info of all sub-envs from the raw arrays."""
        N = self.num_envs
        cfg = self.config
        count = raw["count"].copy()
        samples = raw["samples"]
        ft = samples[:, :, 6:8]
        pos = samples[:, :, 0:2]
        force = ft + raw["noise"]
        xd = raw["xd"]
        dev = pos - xd
        full = bool(np.all(count == samples.shape[1]))
        if full:
            e2 = (ft * ft).sum(axis=(1, 2))
            d2 = (dev * dev).sum(axis=(1, 2))
        else:
            valid = (np.arange(samples.shape[1])[None, :] < count[:, None])[:, :, None]
            e2 = np.where(valid, ft * ft, 0.0).sum(axis=(1, 2))
            d2 = np.where(valid, dev * dev, 0.0).sum(axis=(1, 2))
        effort = cfg["w_effort"] * e2 / count
        deviation = cfg["w_deviation"] * d2 / count
        act = cfg["w_action"] * (self._A * self._A).sum(axis=1)
        reward = -(effort + deviation + act)
        if full:
            last_row = samples[:, -1]
            obs_f = force[:, -1]
            x_d, xdot_d, xddot_d = xd[:, -1], raw["vd"][:, -1], raw["ad"][:, -1]
        else:
            rows, last = np.arange(N), count - 1
            last_row = samples[rows, last]
            obs_f = force[rows, last]
            x_d, xdot_d, xddot_d = xd[rows, last], raw["vd"][rows, last], raw["ad"][rows, last]
        obs = np.clip(
            np.concatenate([last_row[:, 0:4], obs_f], axis=1), self._obs_low, self._obs_high
        ).astype(np.float32)
        mass_m, damping_m, stiffness_m, diags = self._impedance_matrices()
        hand, _ = self._hand_state(slice(None))
        t_now = self._k * self._dt
        # the raw arrays are fresh every step (a reset copies before writing), so the records
        # hold views
        sensor = RecordBatch(
            SensorBatch,
            count,
            t=raw["t"],
            position=pos,
            velocity=samples[:, :, 2:4],
            acceleration=samples[:, :, 4:6],
            force=force,
            excitation=raw["excitation"],
            assist=raw["assist"],
        )
        truth = RecordBatch(HandleTruth, count, x_d=xd, xdot_d=raw["vd"], force_true=ft)
        info: dict[str, Any] = {
            "sensor": sensor,
            "truth": truth,
            "x_d": np.array(x_d),
            "xdot_d": np.array(xdot_d),
            "xddot_d": np.array(xddot_d),
            "human_mass": diags[0],
            "human_damping": diags[1],
            "human_stiffness": diags[2],
            "human_mass_matrix": mass_m,
            "human_damping_matrix": damping_m,
            "human_stiffness_matrix": stiffness_m,
            "force_true": last_row[:, 6:8].copy(),
            "u_assist": self._U.copy(),
            "hand_position": np.array(hand, dtype=np.float64),
            "reward_terms": {"effort": -effort, "deviation": -deviation, "action": -act},
            "path_phase": t_now / self.path.duration,
            "path_duration": self._durations.copy(),
            "human_params": {key: v.copy() for key, v in self._hp.items()},
        }
        if self._excite:
            info["excitation_lines"] = np.array([e.frequencies for e in self._excitations])
        self._last_draw = (last_row[0, 0:2].copy(), np.array(x_d[0]), last_row[0, 6:8].copy())
        return obs, reward, _remask(info, self._all_true)

    # ------------------------------------------------------------------ rendering
    def render(self) -> np.ndarray | None:
        """rgb_array (H, W, 3) of sub-env 0, drawn as the single env draws its frame
        (:func:`impenv.envs.rendering.draw_handle_scene`, the single env's view)."""
        if self.render_mode is None:
            from gymnasium import logger

            logger.warn("You are calling render method without specifying any render mode.")
            return None
        if not self._started:
            raise RuntimeError("call reset() before render()")
        from impenv.envs.rendering import Viewer, draw_arm, draw_hand, draw_handle_scene

        if self._viewer is None:
            self._viewer = Viewer(
                self.render_mode,
                self.single.render_view(),
                self.metadata["render_fps"],
                "impenv AdmittanceHandle (sub-env 0)",
            )
        pos, xd, force = self._last_draw
        hand = tuple(self._hand_state(slice(0, 1))[0][0])

        def human(cv: Any) -> None:
            if self.human_name == "impedance":
                draw_hand(cv, hand)
            elif self.human_name == "two_link":
                sx, sy = (float(v) for v in self.config["shoulder"])
                q1 = float(self._arm_state[0, 0, 0])
                l1 = ARM_LENGTHS[0]
                draw_arm(cv, (sx, sy), (sx + l1 * math.cos(q1), sy + l1 * math.sin(q1)), hand)

        cv = self._viewer.canvas()
        draw_handle_scene(
            cv,
            half_width=self._w,
            outline=self.path.outline(),
            position=pos,
            x_d=xd,
            force=force,
            assist=self._U[0],
            draw_human=human,
        )
        return cv.present()

    def close_extras(self, **kwargs: Any) -> None:
        if self._viewer is not None:
            self._viewer.close()
            self._viewer = None
        self.single.close()


def _rows(table: np.ndarray, n_envs: int) -> np.ndarray:
    """Time-major (m, N, 2) contiguous rows of a path table slice ((m, 1, 2) in lockstep)."""
    if table.shape[1] == n_envs:
        return np.ascontiguousarray(table)
    return np.repeat(table, n_envs, axis=1)


def _remask(info: dict[str, Any], mask: np.ndarray) -> dict[str, Any]:
    """``info`` with a mask ``_key`` for every key, recursively: a copy of ``mask``, or
    ``mask`` itself when it is read-only (the all-true mask shared by the keys of a step)."""
    out: dict[str, Any] = {}
    shared = not mask.flags.writeable
    for key, value in info.items():
        if key.startswith("_"):
            continue
        out[key] = _remask(value, mask) if isinstance(value, dict) else value
        out[f"_{key}"] = mask if shared else mask.copy()
    return out
