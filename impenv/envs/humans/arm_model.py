"""The two-link arm's model: segment and muscle constants, kinematics and inverse dynamics.

A horizontal planar shoulder-elbow arm (Franklin/Burdet-type neuromechanical model), numpy
only and vectorised over leading axes. Joint angles: ``q1`` the shoulder's absolute angle,
``q2`` the elbow's angle relative to the upper arm (rad, counter-clockwise); positions in the
handle's workspace frame (m).
"""

from __future__ import annotations

import numpy as np

ARM_LENGTHS = (0.31, 0.34)  # m, upper arm, forearm + hand
ARM_MASSES = (1.93, 1.52)  # kg
ARM_INERTIAS = (0.04, 0.06)  # kg m², about the segment's centre of mass
ARM_COM = (0.165, 0.19)  # m, centre of mass from the proximal joint
#: Muscle moment arms (m), rows: shoulder flexor/extensor, elbow flexor/extensor, bi-articular
#: flexor/extensor; columns: shoulder, elbow. Franklin et al. (J Neurosci 2008) / Tee et al.
#: (Biol Cybern 2010). With K_0 = 3360 N/m this yields hand stiffness of the order of Table I;
#: the larger moment arms of Franklin et al. 2009 (up to 5.4 cm) would put the hand stiffness
#: above Table I even without co-contraction.
MOMENT_ARMS = 0.01 * np.array(
    [[2.0, 0.0], [-2.0, 0.0], [0.0, 2.0], [0.0, -2.0], [1.5, 2.0], [-2.0, -1.5]]
)
ARM_K0 = {"low": 3360.0, "high": 16800.0}  # N/m, constant muscle stiffness
ARM_K1_RATIO = 0.035  # K_1 = 0.035 K_0
ARM_DAMPING_RATIO = 1.0 / 12.0  # D_λ = K_λ / 12 (s)
#: Co-contraction level u_CNS (same for all six muscles) for which the mean measured hand
#: stiffness along the paper path matches Table I (see benchmarks/human_impedance.py).
ARM_U_CNS = 50.0
#: Shoulder position (m) in the workspace frame: 0.22 m right of and 0.37 m below the
#: workspace centre (a right arm reaching forward-left, elbow out), chosen by a grid search
#: over shoulder positions for Table I's ratio k_y / k_x (benchmarks/human_impedance.py
#: measures it).
ARM_SHOULDER = (0.22, -0.37)


def joint_impedance(k0: float, u_cns: float) -> tuple[np.ndarray, np.ndarray]:
    """Joint stiffness ``K_q = Aᵀ diag(K_λ) A`` (Nm/rad) and damping ``D_q = K_q / 12`` (Nms/rad),
    (2, 2) each, for muscle stiffness ``K_λ = k0 (1 + K_1/K_0 u_cns)`` (N/m) in all six muscles."""
    k_muscle = k0 * (1.0 + ARM_K1_RATIO * u_cns)
    kq = k_muscle * MOMENT_ARMS.T @ MOMENT_ARMS
    return kq, ARM_DAMPING_RATIO * kq


def inverse_kinematics(x: np.ndarray, shoulder: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Joint angles (rad) q1 (shoulder, absolute) and q2 (elbow, relative, elbow out) reaching
    the hand position ``x`` (..., 2) m for the shoulder at ``shoulder`` (2,) m."""
    l1, l2 = ARM_LENGTHS
    p = np.asarray(x) - shoulder
    c2 = (np.sum(p * p, axis=-1) - l1 * l1 - l2 * l2) / (2 * l1 * l2)
    q2 = np.arccos(np.clip(c2, -1.0, 1.0))
    q1 = np.arctan2(p[..., 1], p[..., 0]) - np.arctan2(l2 * np.sin(q2), l1 + l2 * np.cos(q2))
    return q1, q2


def elbow_position(q1: np.ndarray, shoulder: np.ndarray) -> np.ndarray:
    """Elbow position(s) (..., 2) m for shoulder angle(s) ``q1`` (rad)."""
    return shoulder + ARM_LENGTHS[0] * np.stack([np.cos(q1), np.sin(q1)], -1)


def jacobian(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Hand Jacobian d x / d q, shape (..., 2, 2) (m/rad)."""
    l1, l2 = ARM_LENGTHS
    s1, c1 = np.sin(q1), np.cos(q1)
    s12, c12 = np.sin(q1 + q2), np.cos(q1 + q2)
    j = np.empty((*np.shape(q1), 2, 2))
    j[..., 0, 0] = -l1 * s1 - l2 * s12
    j[..., 0, 1] = -l2 * s12
    j[..., 1, 0] = l1 * c1 + l2 * c12
    j[..., 1, 1] = l2 * c12
    return j


def mass_matrix(q2: np.ndarray) -> np.ndarray:
    """Joint-space inertia (..., 2, 2) (kg m²) of the horizontal two-link arm."""
    (l1, _), (m1, m2), (i1, i2), (r1, r2) = ARM_LENGTHS, ARM_MASSES, ARM_INERTIAS, ARM_COM
    c2 = np.cos(q2)
    mm = np.empty((*np.shape(q2), 2, 2))
    mm[..., 0, 0] = i1 + i2 + m1 * r1**2 + m2 * (l1**2 + r2**2 + 2 * l1 * r2 * c2)
    mm[..., 0, 1] = mm[..., 1, 0] = i2 + m2 * (r2**2 + l1 * r2 * c2)
    mm[..., 1, 1] = i2 + m2 * r2**2
    return mm


def cartesian_impedance(
    q1: float, q2: float, dq_gain: np.ndarray, kq: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cartesian hand mass (kg), damping (Ns/m), stiffness (N/m) ``J⁻ᵀ X J⁻¹``, (2, 2) each, for
    X = M_q(q2), ``dq_gain``, ``kq`` at the posture (q1, q2) (rad)."""
    jinv = np.linalg.inv(jacobian(np.array(q1), np.array(q2)))
    return tuple(  # type: ignore[return-value]
        jinv.T @ x @ jinv for x in (mass_matrix(np.array(q2)), dq_gain, kq)
    )


def posture_bounds(points: np.ndarray, shoulder: np.ndarray) -> tuple[float, float]:
    """Over the hand positions ``points`` (n, 2) m: the smallest endpoint mass eigenvalue (kg)
    and the largest eigenvalue of ``J⁻ᵀ AᵀA J⁻¹`` (endpoint stiffness per unit muscle
    stiffness, dimensionless)."""
    q1, q2 = inverse_kinematics(points, shoulder)
    jinv = np.linalg.inv(jacobian(q1, q2))
    mx = np.einsum("nji,njk,nkl->nil", jinv, mass_matrix(q2), jinv)
    kx = np.einsum("nji,jk,nkl->nil", jinv, MOMENT_ARMS.T @ MOMENT_ARMS, jinv)
    return (
        float(np.linalg.eigvalsh(mx)[:, 0].min()),
        float(np.linalg.eigvalsh(kx)[:, -1].max()),
    )


def inverse_dynamics(
    xd: np.ndarray, vd: np.ndarray, ad: np.ndarray, shoulder: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Joint angles q (n, 2) rad, rates q̇ (n, 2) rad/s, the arm's own inverse-dynamics torques
    (n, 2) Nm (inertia and Coriolis) and the Jacobians (n, 2, 2) along the hand trajectory
    ``xd``, ``vd``, ``ad`` (n, 2) (m, m/s, m/s²)."""
    l1, l2 = ARM_LENGTHS
    q1, q2 = inverse_kinematics(xd, shoulder)
    j = jacobian(q1, q2)
    det = j[:, 0, 0] * j[:, 1, 1] - j[:, 0, 1] * j[:, 1, 0]
    jinv = (
        np.stack(
            [np.stack([j[:, 1, 1], -j[:, 0, 1]], -1), np.stack([-j[:, 1, 0], j[:, 0, 0]], -1)],
            1,
        )
        / det[:, None, None]
    )
    dq = np.einsum("nij,nj->ni", jinv, vd)
    w1, w12 = dq[:, 0], dq[:, 0] + dq[:, 1]
    jdq = np.stack(
        [
            -l1 * np.cos(q1) * w1**2 - l2 * np.cos(q1 + q2) * w12**2,
            -l1 * np.sin(q1) * w1**2 - l2 * np.sin(q1 + q2) * w12**2,
        ],
        -1,
    )
    ddq = np.einsum("nij,nj->ni", jinv, ad - jdq)
    h = ARM_MASSES[1] * l1 * ARM_COM[1] * np.sin(q2)
    cor = np.stack([-h * (2 * dq[:, 0] * dq[:, 1] + dq[:, 1] ** 2), h * dq[:, 0] ** 2], -1)
    tau = np.einsum("nij,nj->ni", mass_matrix(q2), ddq) + cor
    return np.stack([q1, q2], -1), dq, tau, j
