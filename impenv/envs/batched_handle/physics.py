"""The handles of N sub-envs: admittance dynamics integrated in numpy, coupled to the humans.

Each handle obeys ``M_r ẍ + D_r ẋ = u_int + u_assist`` per axis, integrated with pymunk's own
update order for a free body (``x ← x + v dt``, then ``v ← v + (F m⁻¹) dt`` with the force set
before the step), which is bit-identical to the single env's ``pymunk.Space.step`` of its
handle body; workspace limits and the grasp ``u_int = k_g (x_hand - x) + d_g (ẋ_hand - ẋ)``
are those of :class:`~impenv.envs.admittance_handle.AdmittanceHandleEnv`. The humans are a
:class:`~.humans.BatchedHuman`. Units SI (m, m/s, N, kg).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from impenv.envs.batched_handle.humans import BatchedHuman
from impenv.envs.config import NonFiniteStateError


class HandleBatch:
    """Position, velocity and grasp force (N, 2) of ``num_envs`` handles (config ``cfg``:
    ``robot_mass``, ``robot_damping``, ``grasp_stiffness``, ``grasp_damping``,
    ``workspace_half_width``; physics step ``dt`` s)."""

    def __init__(self, cfg: dict[str, Any], num_envs: int, dt: float) -> None:
        self.num_envs, self.dt = num_envs, dt
        self.mass = np.asarray(cfg["robot_mass"], dtype=np.float64) * np.ones(2)
        self.damping = np.asarray(cfg["robot_damping"], dtype=np.float64) * np.ones(2)
        self.kg, self.dg = cfg["grasp_stiffness"], cfg["grasp_damping"]
        self.half_width = float(cfg["workspace_half_width"])
        self.R = np.zeros((num_envs, 2))
        self.RV = np.zeros((num_envs, 2))
        self.FC = np.zeros((num_envs, 2))

    def reset(
        self,
        idx: np.ndarray,
        x0: np.ndarray,
        v0: np.ndarray,
        human: BatchedHuman,
        assist: np.ndarray | None,
    ) -> np.ndarray:
        """Put handles ``idx`` at ``x0`` moving with ``v0`` (2,) (their humans already reset);
        their first sample rows (len(idx), 8): position, velocity, commanded acceleration
        (with the robot force ``assist`` (len(idx), 2) N, None: zero), grasp force."""
        self.R[idx] = x0
        self.RV[idx] = v0
        hand, hand_v = human.hand(self.R[idx], self.RV[idx], idx)
        fc = self.kg * (hand - x0) + self.dg * (hand_v - v0)
        self.FC[idx] = fc
        m, d = self.mass, self.damping
        first = np.full((len(idx), 8), np.nan)
        first[:, 0:2] = x0
        first[:, 2:4] = v0
        first[:, 4:6] = (fc - d * v0) / m if assist is None else (fc + assist - d * v0) / m
        first[:, 6:8] = fc
        return first

    def advance(self, human: BatchedHuman, assist: np.ndarray, active: np.ndarray) -> np.ndarray:
        """Integrate all handles and humans over ``len(assist) - 1`` physics steps with the
        robot force ``assist`` (n + 1, N, 2) N at the step's samples (time-major, contiguous;
        the human already prepared); the samples (N, n, 8) after each physics step: position,
        velocity, commanded acceleration (u_int + u_assist − D_r ẋ)/M_r, grasp force u_int.
        A non-finite sample of an ``active`` sub-env raises :class:`NonFiniteStateError`."""
        N, n, dt = self.num_envs, len(assist) - 1, self.dt
        kg, dg, w = self.kg, self.dg, self.half_width
        mass, damp = self.mass, self.damping
        # the single env's handle body has mass m_x: y forces are scaled by m_x / m_y
        yscale = np.array([1.0, mass[0] / mass[1]])
        minv = 1.0 / mass[0]
        R, RV, FC = self.R, self.RV, self.FC
        substep, hand = human.substep, human.hand
        rows: list[np.ndarray] = []  # per substep: position, velocity, net force, grasp force
        G = FC + assist[0] - damp * RV  # net handle force before the first substep
        for j in range(n):
            substep(j, FC)
            R = R + RV * dt
            RV = RV + ((G * yscale) * minv) * dt
            if np.abs(R).max() >= w:
                hit_hi, hit_lo = R >= w, R <= -w
                RV = np.where(
                    hit_hi, np.minimum(RV, 0.0), np.where(hit_lo, np.maximum(RV, 0.0), RV)
                )
                R = np.where(hit_hi, w, np.where(hit_lo, -w, R))
            hp, hv = hand(R, RV)
            FC = kg * (hp - R) + dg * (hv - RV)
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
        self.R, self.RV, self.FC = R, RV, FC
        return samples
