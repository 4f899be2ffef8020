"""The simulated humans of N sub-envs as batched numpy state: one class per human.

Each class mirrors one :class:`~impenv.envs.humans.Human` of the single env for N sub-envs at
once and is stepped by :mod:`.physics` at the physics rate: :meth:`BatchedHuman.prepare` once
per agent step, then for every substep :meth:`BatchedHuman.substep` (the human's forces and its
own integration, given the grasp force on the handle) and :meth:`BatchedHuman.hand` (the hand
state the grasp couples to the handle). The parameters are drawn by the single env's
:class:`Human` (:meth:`BatchedHuman.reset` receives them); the neural noise, the feedforward
error and the hand impedance follow the single human's definitions
(:mod:`impenv.envs.humans.common`). Positions m, velocities m/s, forces N, angles rad.

- :class:`BatchedImpedance`: the hand mass integrated in numpy with pymunk's update order for a
  body without constraints (``x ← x + v dt``, then ``v ← v + (F m⁻¹) dt``), bit-identical to
  ``pymunk.Space.step`` for such a body.
- :class:`BatchedTwoLink`: N :class:`~impenv.envs.humans.TwoLinkArmHuman` arms in one
  ``pymunk.Space`` (the arms share no constraint and no collision shape, so each steps as it
  does alone); torques and states are written and read in one call per physics step through
  :mod:`pymunk.batch`.
- :class:`BatchedNoHuman`: no grasp (the "hand" is the handle, the grasp force is zero).
"""

from __future__ import annotations

import abc
from typing import Any, ClassVar

import numpy as np
import pymunk
import pymunk.batch as pb

from impenv.envs.batched_handle.path_table import rows_of
from impenv.envs.humans import ARM_COM, ARM_LENGTHS, HUMANS, Human
from impenv.envs.humans.common import NeuralNoise
from impenv.envs.rendering import draw_hand

_ARM_FIELDS = (
    pb.BodyFields.ANGLE
    | pb.BodyFields.POSITION
    | pb.BodyFields.VELOCITY
    | pb.BodyFields.ANGULAR_VELOCITY
)
_ARM_FORCES = pb.BodyFields.FORCE | pb.BodyFields.TORQUE


class BatchedHuman(abc.ABC):
    """The humans of N sub-envs (see the module docstring); ``human`` is the single env's
    :class:`Human` (parameter draws, kinematics), ``cfg`` the env's merged config, ``x0``,
    ``v0`` (2,) the path's state at t = 0 where every episode starts."""

    #: the single env's human name (a key of :data:`impenv.envs.humans.HUMANS`)
    kind: ClassVar[str]

    def __init__(
        self,
        human: Human,
        num_envs: int,
        cfg: dict[str, Any],
        x0: np.ndarray,
        v0: np.ndarray,
        dt: float,
    ) -> None:
        self.human = human
        self.num_envs = num_envs
        self.cfg = cfg
        self.x0, self.v0, self.dt = x0, v0, dt
        # the single human's noise filter constants; "none" has no noise keys
        noise = NeuralNoise(dt, float(cfg.get("neural_noise_tau", 0.0)), 0)
        self.za, self.zb = noise.a, noise.b
        self.Z = np.zeros((num_envs, 2))  # neural noise states
        self.noise_c = np.zeros(num_envs)  # signal-dependent noise coefficients

    def reset(self, i: int, params: dict[str, Any]) -> None:
        """Start sub-env ``i``'s episode with the parameters ``params`` (the single human's
        draw) at ``x0``, ``v0``, noise state 0."""
        self.noise_c[i] = float(params.get("noise", 0.0))
        self.Z[i] = 0.0

    def table(self, xd: np.ndarray, vd: np.ndarray, ad: np.ndarray) -> tuple[np.ndarray, ...]:
        """Extra columns of the desired-path table (the human's per-sample references) for
        path samples ``xd``, ``vd``, ``ad`` (m, 2); none by default."""
        return ()

    def prepare(
        self, rows: tuple[np.ndarray, ...], extra: tuple[np.ndarray, ...], w: np.ndarray
    ) -> None:
        """This agent step's references: ``rows`` the desired x_d, ẋ_d, ẍ_d at the step's n + 1
        samples, time-major contiguous (n + 1, N, 2), ``extra`` the :meth:`table` columns at
        those samples ((n + 1, N or 1, 2)), ``w`` the neural noise's white draws (N, n, 2)."""
        self._zw = np.ascontiguousarray((self.zb * w).transpose(1, 0, 2))  # (n, N, 2)

    def substep(self, j: int, fc: np.ndarray) -> None:  # noqa: B027 (optional hook)
        """Apply substep ``j``'s forces (``fc`` (N, 2) the grasp force on the handle, whose
        reaction acts on the hand) and advance the human's own bodies by one physics step."""

    @abc.abstractmethod
    def hand(
        self, handle: np.ndarray, handle_v: np.ndarray, idx: np.ndarray | slice = slice(None)
    ) -> tuple[np.ndarray, np.ndarray]:
        """Hand position and velocity (n, 2) of sub-envs ``idx`` (``handle``, ``handle_v``:
        those sub-envs' handle state, for a human whose hand is the handle)."""

    @abc.abstractmethod
    def impedance_matrices(self) -> tuple[np.ndarray, ...]:
        """Current hand mass (kg), damping (Ns/m), stiffness (N/m) (N, 2, 2) (the single human's
        ``impedance_matrices``) and their diagonals (3, N, 2)."""

    def draw(self, canvas: Any, handle: np.ndarray) -> None:  # noqa: B027 (optional hook)
        """Draw sub-env 0's human on the env's canvas (under its handle at ``handle``, m)."""


def _with_diagonals(mats: list[np.ndarray]) -> tuple[np.ndarray, ...]:
    """The (N, 2, 2) matrices followed by their stacked diagonals (3, N, 2)."""
    return (*mats, np.stack([m.diagonal(0, 1, 2) for m in mats]))


class BatchedImpedance(BatchedHuman):
    """:class:`~impenv.envs.humans.ImpedanceHuman` × N: hand mass, damping, stiffness with
    feedforward ``m (1 + ff_error) ẍ_d`` and signal-dependent noise on the muscle force."""

    kind = "impedance"

    def __init__(self, *args: Any) -> None:
        super().__init__(*args)
        N = self.num_envs
        self.m = np.ones((N, 2))
        self.d = np.zeros((N, 2))
        self.k = np.zeros((N, 2))
        self.ff = np.zeros((N, 2))
        self.H = np.zeros((N, 2))
        self.HV = np.zeros((N, 2))
        self._matrices: tuple[np.ndarray, ...] | None = None

    def reset(self, i: int, params: dict[str, Any]) -> None:
        super().reset(i, params)
        m = params["mass"]
        self.m[i] = m
        self.d[i] = params["damping"]
        self.k[i] = params["stiffness"]
        self.ff[i] = [float(m[j] * (1.0 + params["ff_error"][j])) for j in range(2)]
        self.H[i] = self.x0
        self.HV[i] = self.v0
        self._matrices = None

    def prepare(
        self, rows: tuple[np.ndarray, ...], extra: tuple[np.ndarray, ...], w: np.ndarray
    ) -> None:
        super().prepare(rows, extra, w)
        xd, vd, ad = rows
        n = len(self._zw)
        self._xd, self._vd = xd, vd
        self._ff_ad = self.ff[None] * ad[:n]  # (n, N, 2) feedforward m (1 + ff_error) ẍ_d
        # the pymunk hand body has mass m_x: y forces are scaled by m_x / m_y (as the single env)
        self._scale = np.stack([np.ones(self.num_envs), self.m[:, 0] / self.m[:, 1]], -1)
        self._minv = (1.0 / self.m[:, 0])[:, None]
        self._c = self.noise_c[:, None]

    def substep(self, j: int, fc: np.ndarray) -> None:
        H, HV = self.H, self.HV
        F = self._ff_ad[j] + self.d * (self._vd[j] - HV) + self.k * (self._xd[j] - H)
        self.Z = self.za * self.Z + self._zw[j]
        F = F + self._c * np.abs(F) * self.Z
        HF = (F - fc) * self._scale
        self.H = H + HV * self.dt
        self.HV = HV + (HF * self._minv) * self.dt

    def hand(
        self, handle: np.ndarray, handle_v: np.ndarray, idx: np.ndarray | slice = slice(None)
    ) -> tuple[np.ndarray, np.ndarray]:
        return self.H[idx], self.HV[idx]

    def impedance_matrices(self) -> tuple[np.ndarray, ...]:
        if self._matrices is None:  # constant over an episode: recomputed after resets
            eye = np.eye(2)
            mats = [v[:, :, None] * eye for v in (self.m, self.d, self.k)]
            self._matrices = _with_diagonals(mats)
        return tuple(m.copy() for m in self._matrices)

    def draw(self, canvas: Any, handle: np.ndarray) -> None:
        draw_hand(canvas, tuple(self.H[0]))


class BatchedTwoLink(BatchedHuman):
    """:class:`~impenv.envs.humans.TwoLinkArmHuman` × N: every sub-env's arm is a real
    ``TwoLinkArmHuman`` built into one shared ``pymunk.Space``; the joint torques (muscle
    impedance around the inverse-kinematics reference, feedforward ``(1 + ff_error) τ_FF``,
    signal-dependent noise) are computed for all arms at once."""

    kind = "two_link"

    def __init__(self, *args: Any) -> None:
        super().__init__(*args)
        N = self.num_envs
        self.space = pymunk.Space()
        self.arms: list[Any] = [None] * N
        self.tip = ARM_LENGTHS[1] - ARM_COM[1]  # forearm centre to hand (m)
        self.kq = np.zeros((N, 2, 2))
        self.dqg = np.zeros((N, 2, 2))
        self.ffs = np.ones((N, 2))
        self.arm = np.zeros((N, 2, 6))  # (upper, fore) × (angle, x, y, vx, vy, w)
        self._order = np.zeros(2 * N, dtype=np.intp)
        self._force_rows = np.zeros((2 * N + 1, 3))  # + a zero row for the static body
        self._flat = np.zeros((2 * N + 1, 6))
        self._buf = pb.Buffer()
        self._fbuf = pb.Buffer()

    def reset(self, i: int, params: dict[str, Any]) -> None:
        """Replace sub-env ``i``'s arm in the shared space by a fresh one (the human's build)."""
        super().reset(i, params)
        old = self.arms[i]
        if old is not None:
            # creation order (shoulder, elbow): the space's constraint order, and so the
            # solver's results, must not depend on set iteration (memory addresses)
            joints = dict.fromkeys([*old.upper.constraints, *old.fore.constraints])
            self.space.remove(*joints, old.upper, old.fore)
        arm = self._new_arm()
        arm.build(self.space, params, self.x0, self.v0, self.dt)
        self.arms[i] = arm
        self.kq[i] = arm.kq
        self.dqg[i] = arm.dq_gain
        self.ffs[i] = 1.0 + np.asarray(params["ff_error"], dtype=float)
        self.arm[i, 0] = _body_row(arm.upper)
        self.arm[i, 1] = _body_row(arm.fore)
        if all(a is not None for a in self.arms):
            self._body_order()

    def _new_arm(self) -> Any:
        return HUMANS[self.kind](self.human.preset, self.cfg)

    def _body_order(self) -> None:
        """Native body order of the space -> (sub-env, 0 upper / 1 fore) rows."""
        buf = self._buf
        buf.clear()
        pb.get_space_bodies(self.space, pb.BodyFields.BODY_ID, buf)
        ids = np.frombuffer(buf.int_buf(), dtype=np.uintp).copy()
        where = {}
        for i, arm in enumerate(self.arms):
            where[arm.upper.id] = 2 * i
            where[arm.fore.id] = 2 * i + 1
        dummy = 2 * self.num_envs  # other bodies the space lists (its static body)
        self._order = np.array([where.get(int(b), dummy) for b in ids], dtype=np.intp)

    def table(self, xd: np.ndarray, vd: np.ndarray, ad: np.ndarray) -> tuple[np.ndarray, ...]:
        """Desired joint angles, rates and the unscaled feedforward torque (the human's
        ``feedforward`` with ``ff_error`` = 0; each sub-env scales it by ``1 + ff_error``)."""
        arm = self._new_arm()
        params = arm.sample_params(np.random.default_rng(0), {"ff_error": (0.0, 0.0)})
        arm.build(pymunk.Space(), params, self.x0, self.v0, self.dt)
        return arm.feedforward(xd, vd, ad)

    def prepare(
        self, rows: tuple[np.ndarray, ...], extra: tuple[np.ndarray, ...], w: np.ndarray
    ) -> None:
        super().prepare(rows, extra, w)
        N = self.num_envs
        n = len(self._zw)
        self._qd, self._dqd = (rows_of(t, N) for t in extra[:2])
        self._tau = extra[2][:n] * self.ffs[None]
        self._kqt = self.kq.reshape(N, 4).T.copy()
        self._dqgt = self.dqg.reshape(N, 4).T.copy()
        self._fr = self._force_rows[: 2 * N].reshape(N, 2, 3)

    def substep(self, j: int, fc: np.ndarray) -> None:
        arm, tip, N = self.arm, self.tip, self.num_envs
        kq, dqg, cz = self._kqt, self._dqgt, self.noise_c
        q1, w1 = arm[:, 0, 0], arm[:, 0, 5]
        th, wf = arm[:, 1, 0], arm[:, 1, 5]
        rxa, rya = tip * np.cos(th), tip * np.sin(th)
        e1 = self._qd[j, :, 0] - q1
        e2 = self._qd[j, :, 1] - (th - q1)
        de1 = self._dqd[j, :, 0] - w1
        de2 = self._dqd[j, :, 1] - (wf - w1)
        ff = self._tau[j]
        t1 = ff[:, 0] + kq[0] * e1 + kq[1] * e2 + dqg[0] * de1 + dqg[1] * de2
        t2 = ff[:, 1] + kq[2] * e1 + kq[3] * e2 + dqg[2] * de1 + dqg[3] * de2
        Z = self.Z = self.za * self.Z + self._zw[j]
        t1 = t1 + cz * np.abs(t1) * Z[:, 0]
        t2 = t2 + cz * np.abs(t2) * Z[:, 1]
        fr = self._fr
        fr[:, 0, 2] = t1 - t2
        fr[:, 1, 0:2] = -fc
        fr[:, 1, 2] = t2 - rxa * fc[:, 1] + rya * fc[:, 0]
        order, flat, buf = self._order, self._flat, self._buf
        self._fbuf.set_float_buf(self._force_rows[order].ravel())
        pb.set_space_bodies(self.space, _ARM_FORCES, self._fbuf)
        self.space.step(self.dt)
        buf.clear()
        pb.get_space_bodies(self.space, _ARM_FIELDS, buf)
        flat[order] = np.frombuffer(buf.float_buf(), dtype=np.float64).reshape(-1, 6)
        self.arm = flat[: 2 * N].reshape(N, 2, 6).copy()

    def hand(
        self, handle: np.ndarray, handle_v: np.ndarray, idx: np.ndarray | slice = slice(None)
    ) -> tuple[np.ndarray, np.ndarray]:
        """The forearm tip's position and velocity."""
        fore = self.arm[idx, 1]
        th, w = fore[:, 0], fore[:, 5]
        rx, ry = self.tip * np.cos(th), self.tip * np.sin(th)
        pos = np.stack([fore[:, 1] + rx, fore[:, 2] + ry], -1)
        vel = np.stack([fore[:, 3] - w * ry, fore[:, 4] + w * rx], -1)
        return pos, vel

    def impedance_matrices(self) -> tuple[np.ndarray, ...]:
        """``J⁻ᵀ X J⁻¹`` for X = M_q, D_q, K_q at the current joint angles."""
        q1 = self.arm[:, 0, 0]
        q2 = self.arm[:, 1, 0] - q1
        jinv = np.linalg.inv(self.human.jacobian(q1, q2))
        jt = np.swapaxes(jinv, 1, 2)
        mats = [jt @ x @ jinv for x in (self.human.mass_matrix(q2), self.dqg, self.kq)]
        return _with_diagonals(mats)

    def draw(self, canvas: Any, handle: np.ndarray) -> None:
        self.arms[0].draw(canvas, handle)  # the arm's pymunk bodies hold the current state


class BatchedNoHuman(BatchedHuman):
    """:class:`~impenv.envs.humans.NoHuman` × N: the handle moves under the assist only."""

    kind = "none"

    def hand(
        self, handle: np.ndarray, handle_v: np.ndarray, idx: np.ndarray | slice = slice(None)
    ) -> tuple[np.ndarray, np.ndarray]:
        return handle, handle_v

    def impedance_matrices(self) -> tuple[np.ndarray, ...]:
        return _with_diagonals([np.zeros((self.num_envs, 2, 2)) for _ in range(3)])


#: the batched class of each single-env human name
BATCHED_HUMANS: dict[str, type[BatchedHuman]] = {
    cls.kind: cls for cls in (BatchedImpedance, BatchedTwoLink, BatchedNoHuman)
}


def _body_row(b: pymunk.Body) -> list[float]:
    return [b.angle, *b.position, *b.velocity, b.angular_velocity]
