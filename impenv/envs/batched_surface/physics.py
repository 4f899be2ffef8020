"""The probes of N SurfaceForce sub-envs: PD control, penalty contact with Coulomb friction and
pymunk's free-body update, integrated together in numpy.

Per physics step and sub-env this is, operation for operation, the single env's loop
(:meth:`impenv.envs.sliding_probe.SlidingProbeEnv._simulate`): the PD force with ripple and
gravity compensation, the contact force of :class:`impenv.envs.contact.PenaltyContact` from
the contact-free end-of-step velocity, and ``pymunk.Space.step`` of a lone body with infinite
moment (``x ← x + v dt``, then ``v ← v + (g + F m⁻¹) dt``). Branches become masks; the result
is bit-identical. Arrays are axis-major, (2, N) (x row, y row), so that both axes share one
numpy call where the single env's formula is the same for both. The SurfaceForce surface
passes through the world origin (surface point q = 0). Units SI (m, m/s, N, kg, s).
"""

from __future__ import annotations

from typing import Any

import numpy as np


class ProbeBatch:
    """Positions ``X`` and velocities ``V`` (2, N) of ``num_envs`` probes, the gap ``z`` (N,)
    m of each to its surface, and the surfaces' contact parameters (config ``cfg``: the
    SlidingProbe physics keys)."""

    def __init__(self, cfg: dict[str, Any], num_envs: int) -> None:
        self.num_envs = num_envs
        self.m, self.r, self.dt = cfg["probe_mass"], cfg["probe_radius"], cfg["physics_dt"]
        self.kp, self.kd = cfg["p_gain"], cfg["d_gain"]
        self.gy = -cfg["gravity"]
        self.comp = self.m * cfg["gravity"] if cfg["gravity_compensation"] else 0.0
        self.minv = 1.0 / self.m  # pymunk's inverse mass
        self.gravity = np.array([[0.0], [self.gy]])
        self.X = np.zeros((2, num_envs))
        self.V = np.zeros((2, num_envs))
        self.z = np.zeros(num_envs)
        self.normal = np.zeros((2, num_envs))
        self.tangent = np.zeros((2, num_envs))
        self.neg_k = np.zeros(num_envs)  # -k (N/m)
        self.kdt_c = np.zeros(num_envs)  # k dt + c (Ns/m)
        self.lin = np.ones(num_envs)  # 1 + (k dt + c) dt / m
        self.mu = np.zeros(num_envs)

    def place(
        self,
        i: int,
        tangent: np.ndarray,
        normal: np.ndarray,
        stiffness: float,
        damping: float,
        friction: float,
        position: np.ndarray,
        velocity: np.ndarray,
    ) -> None:
        """Sub-env ``i``'s surface frame, contact stiffness (N/m), damping (Ns/m) and friction
        μ, and its probe's position (m) and velocity (m/s), as the single env's reset sets
        them (the contact constants as :class:`~impenv.envs.contact.PenaltyContact` has them)."""
        k, c, m, dt = float(stiffness), float(damping), self.m, self.dt
        self.tangent[:, i] = tangent
        self.normal[:, i] = normal
        self.neg_k[i] = -k
        self.kdt_c[i] = k * dt + c
        self.lin[i] = 1.0 + (k * dt + c) * dt / m
        self.mu[i] = float(friction)
        x, y = (float(v) for v in position)
        self.X[:, i] = (x, y)
        self.V[:, i] = velocity
        nx, ny = (float(v) for v in normal)
        self.z[i] = nx * x + ny * y - self.r

    def advance(
        self, targets: np.ndarray, target_velocity: np.ndarray, ripple: np.ndarray
    ) -> tuple[np.ndarray, ...]:
        """Integrate all probes over ``len(ripple)`` physics steps towards the PD ``targets``
        (n + 1, 2, N) m at the step boundaries, moving with ``target_velocity`` (2, N) m/s,
        with the actuator ``ripple`` (n, 2, N) N. Returns, after each physics step, the
        positions and velocities (n, 2, N), the contact forces on the probes (n, 2, N) and
        the gaps (n, N); the state is kept."""
        m, dt, minv, r = self.m, self.dt, self.minv, self.r
        kp, kd, gy, comp = self.kp, self.kd, self.gy, self.comp
        normal, tangent, gravity = self.normal, self.tangent, self.gravity
        nx, ny = normal
        tx, ty = tangent
        neg_k, kdt_c, lin, mu, neg_m = self.neg_k, self.kdt_c, self.lin, self.mu, -m
        X, V, z = self.X, self.V, self.z
        xs, vs, cfs, zs = [], [], [], []
        for j in range(len(ripple)):
            F = kp * (targets[j] - X) + kd * (target_velocity - V) + ripple[j]
            if comp:
                F[1] += comp
            fx, fy = F
            vx, vy = V
            # contact-free velocity at the end of the step, as the single env computes it
            vfx = vx + dt * fx / m
            vfy = vy + dt * (fy / m + gy)
            # PenaltyContact.force: implicit normal force, Coulomb clamp, masks for its branches
            vfz = nx * vfx + ny * vfy
            fn = (neg_k * z - kdt_c * vfz) / lin
            on = (z + dt * vfz < 0.0) & (fn > 0.0)
            ft = neg_m * (tx * vfx + ty * vfy) / dt
            fmax = mu * fn
            ft = np.minimum(np.maximum(ft, -fmax), fmax)
            CF = (fn * normal + ft * tangent) * on
            # pymunk.Space.step of the lone body: position with the old velocity, then velocity
            X_new = X + V * dt
            V = V + (gravity + (F + CF) * minv) * dt
            X = X_new
            P = normal * X
            z = P[0] + P[1] - r
            xs.append(X)
            vs.append(V)
            cfs.append(CF)
            zs.append(z)
        self.X, self.V, self.z = X, V, z
        return np.array(xs), np.array(vs), np.array(cfs), np.array(zs)
