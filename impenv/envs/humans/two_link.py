"""The two-link arm human: the arm of :mod:`.arm_model` as pymunk bodies, joints and muscles."""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np
import pymunk

import impenv.envs.humans.arm_model as arm_model
from impenv._checks import check_nonnegative
from impenv.envs.config import Param, Real
from impenv.envs.humans.arm_model import (
    ARM_COM,
    ARM_DAMPING_RATIO,
    ARM_INERTIAS,
    ARM_K0,
    ARM_K1_RATIO,
    ARM_LENGTHS,
    ARM_MASSES,
    ARM_SHOULDER,
    ARM_U_CNS,
)
from impenv.envs.humans.common import (
    SET_FORCE,
    SET_TORQUE,
    SHARED_CONFIG,
    NeuralNoise,
    check_common_params,
    scaled_draw,
)
from impenv.envs.humans.protocol import Human, check_param_keys
from impenv.envs.rendering import draw_arm


class TwoLinkArmHuman(Human):
    """Planar shoulder-elbow arm of pymunk bodies and pivot joints, six muscles.

    Muscle stiffness ``K_λ = K_0 + K_1 u_CNS`` (N/m) and damping ``D_λ = K_λ / 12`` (Ns/m) act on
    the muscle-length errors ``A (q_d - q)`` (A: :data:`~.arm_model.MOMENT_ARMS`), i.e. joint
    stiffness ``K_q = Aᵀ diag(K_λ) A`` (Nm/rad) and damping ``D_q = K_q / 12``. Joint torque
    ``τ = (1 + ff_error) τ_FF + K_q (q_d - q) + D_q (q̇_d - q̇)`` times the signal-dependent noise,
    with ``τ_FF`` the arm's inverse dynamics along ``q_d`` (inverse kinematics of x_d, elbow out)
    plus ``handle_model · Jᵀ (M_r ẍ_d + D_r ẋ_d)``, the human's learned internal model of the
    handle (paper eq. 3, τ̂_int). ``handle_model`` = 0 (default) is a human who has not learned
    the handle: like the impedance human, the handle's dynamics then show up as tracking error
    that the arm's impedance corrects, which is what the intention estimators must infer;
    1 is a fully adapted human who tracks x_d almost perfectly with feedforward alone.
    Parameters: ``u_cns`` (co-contraction, same for all muscles), ``ff_error`` (2,) per joint,
    ``noise`` (scalar).
    """

    kind = "two_link"
    param_keys = ("u_cns", "ff_error", "noise")
    config_table: ClassVar[dict[str, Param]] = {
        **SHARED_CONFIG,
        "u_cns": Param(ARM_U_CNS, Real(0.0, 1e5), "co-contraction of the six muscles"),
        "handle_model": Param(
            0.0, Real(0.0, 1.0), "share of the handle's dynamics in the arm's feedforward"
        ),
        "shoulder": Param(
            ARM_SHOULDER, Real(-10.0, 10.0, shapes=((2,),)), "m, shoulder in the workspace frame"
        ),
    }

    #: hand Jacobian and joint-space inertia (see :mod:`.arm_model`)
    jacobian = staticmethod(arm_model.jacobian)
    mass_matrix = staticmethod(arm_model.mass_matrix)

    def __init__(self, preset: str, cfg: dict[str, Any]) -> None:
        super().__init__(preset, cfg)
        self.k0 = ARM_K0[preset]
        self.shoulder = np.asarray(cfg["shoulder"], dtype=float)
        self.robot_mass = np.asarray(cfg["robot_mass"], dtype=float)
        self.robot_damping = np.asarray(cfg["robot_damping"], dtype=float)
        self.handle_model = float(cfg["handle_model"])

    def sample_params(self, rng: np.random.Generator, overrides: dict[str, Any]) -> dict:
        """Draw this episode's parameters; ``overrides`` fix any of :attr:`param_keys`."""
        check_param_keys(overrides, self.param_keys)
        r = self.cfg["human_param_range"]
        p: dict[str, Any] = {
            "u_cns": float(scaled_draw(rng, np.array([self.cfg["u_cns"]]), r)[0]),
            "ff_error": rng.normal(0.0, self.cfg["feedforward_error"], size=2),
            "noise": float(self.cfg["neural_noise"]),
        }
        for key, val in overrides.items():
            p[key] = (
                np.broadcast_to(np.asarray(val, dtype=float), (2,)).copy()
                if key == "ff_error"
                else float(val)
            )
        check_nonnegative("human_params['u_cns']", p["u_cns"])
        check_common_params(p)
        return p

    def check_path(self, path: Any) -> None:
        """Reach check, and the postures along the path for :meth:`hand_bounds`."""
        l1, l2 = ARM_LENGTHS
        outline = path.outline(2000)
        dist = np.linalg.norm(outline - self.shoulder, axis=1)
        if dist.max() >= 0.98 * (l1 + l2) or dist.min() <= 1.2 * abs(l1 - l2):
            raise ValueError(
                f"shoulder {self.cfg['shoulder']!r}: the two-link arm cannot reach the whole "
                f"path comfortably (hand distance {dist.min():.3f}..{dist.max():.3f} m, "
                f"allowed ({1.2 * abs(l1 - l2):.3f}, {0.98 * (l1 + l2):.3f}) m)"
            )
        # smallest endpoint mass and largest endpoint stiffness per unit muscle stiffness
        self._posture_bounds = arm_model.posture_bounds(outline[::10], self.shoulder)

    def hand_bounds(self, params: dict | None) -> tuple[float, float, float]:
        m_min, k_unit = self._posture_bounds
        if params is None:
            u_cns = self.cfg["u_cns"] * (1.0 + self.cfg["human_param_range"])
        else:
            u_cns = params["u_cns"]
        k = self.k0 * (1.0 + ARM_K1_RATIO * u_cns) * k_unit
        return m_min, ARM_DAMPING_RATIO * k, k

    def inverse_kinematics(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Joint angles (rad) q1 (shoulder, absolute) and q2 (elbow, relative) reaching ``x``."""
        return arm_model.inverse_kinematics(x, self.shoulder)

    def feedforward(
        self, xd: np.ndarray, vd: np.ndarray, ad: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Desired joint angles, velocities (n, 2) and feedforward torques (n, 2) (Nm)."""
        q, dq, tau, j = arm_model.inverse_dynamics(xd, vd, ad, self.shoulder)
        if self.handle_model:
            f_handle = self.handle_model * (self.robot_mass * ad + self.robot_damping * vd)
            tau += np.einsum("nji,nj->ni", j, f_handle)
        return q, dq, tau * self._ff_scale

    # --- simulation ----------------------------------------------------------------------
    def build(
        self,
        space: pymunk.Space,
        params: dict,
        x0: np.ndarray,
        v0: np.ndarray,
        dt: float,
        handle: pymunk.Body | None = None,
    ) -> None:
        """Add the arm in the posture reaching ``x0`` with hand velocity ``v0``."""
        self.params = params
        self._ff_scale = 1.0 + params["ff_error"]
        self.kq, self.dq_gain = arm_model.joint_impedance(self.k0, params["u_cns"])
        self._kq = tuple(self.kq.ravel().tolist())
        self._dqg = tuple(self.dq_gain.ravel().tolist())
        (l1, l2), (m1, m2), (i1, i2), (r1, r2) = ARM_LENGTHS, ARM_MASSES, ARM_INERTIAS, ARM_COM
        q1, q2 = (float(v) for v in self.inverse_kinematics(np.asarray(x0)))
        jac = self.jacobian(np.array(q1), np.array(q2))
        w1, w2 = np.linalg.solve(jac, np.asarray(v0, dtype=float)).tolist()
        sx, sy = self.shoulder.tolist()
        th2 = q1 + q2
        self.upper = pymunk.Body(m1, i1)
        self.upper.angle = q1
        self.upper.position = (sx + r1 * math.cos(q1), sy + r1 * math.sin(q1))
        self.upper.angular_velocity = w1
        self.upper.velocity = (-r1 * math.sin(q1) * w1, r1 * math.cos(q1) * w1)
        ex, ey = sx + l1 * math.cos(q1), sy + l1 * math.sin(q1)
        evx, evy = -l1 * math.sin(q1) * w1, l1 * math.cos(q1) * w1
        self.fore = pymunk.Body(m2, i2)
        self.fore.angle = th2
        self.fore.position = (ex + r2 * math.cos(th2), ey + r2 * math.sin(th2))
        self.fore.angular_velocity = w1 + w2
        self.fore.velocity = (
            evx - r2 * math.sin(th2) * (w1 + w2),
            evy + r2 * math.cos(th2) * (w1 + w2),
        )
        self._tip = l2 - r2
        shoulder = pymunk.PivotJoint(space.static_body, self.upper, (sx, sy))
        elbow = pymunk.PivotJoint(self.upper, self.fore, (ex, ey))
        space.add(self.upper, self.fore, shoulder, elbow)
        self._noise = NeuralNoise(dt, self.cfg["neural_noise_tau"], 2)
        self._c = params["noise"]
        self.muscle = (0.0, 0.0)

    def prepare(self, xd: np.ndarray, vd: np.ndarray, ad: np.ndarray, w: np.ndarray) -> None:
        """Desired hand state at this step's substep times ((n, 2) each) and noise (n, 2)."""
        q, dq, tau = self.feedforward(xd, vd, ad)
        self._q = q.tolist()
        self._dq = dq.tolist()
        self._tau = tau.tolist()
        self._w = w.tolist()

    def hand_state(self) -> tuple[float, ...]:
        """Hand (forearm tip) position (m) and velocity (m/s) x, y, vx, vy, then the forearm's
        angle (rad), angular velocity (rad/s) and the tip offset from its centre (m)."""
        fore = self.fore
        px, py = fore.position
        vx, vy = fore.velocity
        th, w = fore.angle, fore.angular_velocity
        rx, ry = self._tip * math.cos(th), self._tip * math.sin(th)
        return px + rx, py + ry, vx - w * ry, vy + w * rx, th, w, rx, ry

    def joint_state(self) -> tuple[float, float, float, float]:
        """q1, q2 (rad), q̇1, q̇2 (rad/s)."""
        q1, w1 = self.upper.angle, self.upper.angular_velocity
        return q1, self.fore.angle - q1, w1, self.fore.angular_velocity - w1

    def actuate(self, k: int, hand: tuple[float, ...], fcx: float, fcy: float) -> None:
        """Set joint torques for substep ``k``; the grasp reaction (-fcx, -fcy) acts at the tip."""
        th, w, rx, ry = hand[4:]
        up = self.upper
        q1, w1 = up.angle, up.angular_velocity
        e1, e2 = self._q[k][0] - q1, self._q[k][1] - (th - q1)
        de1, de2 = self._dq[k][0] - w1, self._dq[k][1] - (w - w1)
        kq, dg, ff = self._kq, self._dqg, self._tau[k]
        t1 = ff[0] + kq[0] * e1 + kq[1] * e2 + dg[0] * de1 + dg[1] * de2
        t2 = ff[1] + kq[2] * e1 + kq[3] * e2 + dg[2] * de1 + dg[3] * de2
        t1, t2 = self._noise.corrupt(t1, t2, self._w[k], self._c)
        self.muscle = (t1, t2)
        SET_TORQUE(up, t1 - t2)
        SET_FORCE(self.fore, (-fcx, -fcy))
        SET_TORQUE(self.fore, t2 - rx * fcy + ry * fcx)

    def impedance_matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Current Cartesian hand mass (kg), damping (Ns/m), stiffness (N/m), each (2, 2):
        ``J⁻ᵀ X J⁻¹`` for X = M_q, D_q, K_q at the current joint angles (symmetric)."""
        q1, q2, _, _ = self.joint_state()
        return arm_model.cartesian_impedance(q1, q2, self.dq_gain, self.kq)

    def view_points(self, path: Any) -> np.ndarray:
        """Shoulder and elbow positions along the path (m)."""
        q1, _ = self.inverse_kinematics(path.outline(200))
        return np.vstack([self.shoulder[None], arm_model.elbow_position(q1, self.shoulder)])

    def draw(self, canvas: Any, handle: np.ndarray) -> None:
        sx, sy = self.shoulder.tolist()
        q1 = self.upper.angle
        l1 = ARM_LENGTHS[0]
        elbow = (sx + l1 * math.cos(q1), sy + l1 * math.sin(q1))
        draw_arm(canvas, (sx, sy), elbow, self.hand_state()[:2])
