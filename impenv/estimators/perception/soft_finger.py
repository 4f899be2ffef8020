"""Virtual soft finger (paper 2, section II): a simulated visco-elastic cover on the end-effector.

The virtual displacement Δp_v (m) solves ``f = K_v Δp_v + B_v dΔp_v/dt`` driven by the measured
force f (N, the force applied BY the end-effector ON the environment), discretised with the
bilinear (Tustin) transform, s -> (2/T)(z - 1)/(z + 1):

    (K_v + 2 B_v / T) Δp_k + (K_v - 2 B_v / T) Δp_{k-1} = f_k + f_{k-1}.

The virtual position is p = p_r + Δp_v. Pressing into a surface of stiffness k_s, the normal
components obey n·δf = κ n·δp with κ = k_s K_v / (k_s + K_v) (series coupling), so a rigid
wall reads κ = K_v. With ``B_v = 0`` the finger is a pure spring, Δp_v = f / K_v.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SoftFingerCoefficients:
    """Δp_k = alpha Δp_{k-1} + beta0 f_k + beta1 f_{k-1} (m, with f in N)."""

    alpha: float
    beta0: float
    beta1: float

    @classmethod
    def bilinear(cls, stiffness: float, damping: float, dt: float) -> SoftFingerCoefficients:
        """Coefficients for K_v = ``stiffness`` N/m, B_v = ``damping`` Ns/m, period ``dt`` s."""
        if damping == 0.0:
            return cls(alpha=0.0, beta0=1.0 / stiffness, beta1=0.0)
        a0 = stiffness + 2.0 * damping / dt
        a1 = stiffness - 2.0 * damping / dt
        return cls(alpha=-a1 / a0, beta0=1.0 / a0, beta1=1.0 / a0)

    def history_map(self, dim: int) -> np.ndarray:
        """W (d × 6d) with Δp_k = W · vec_rows(H[:2]), H rows [p_r, f, Δp] (newest first)."""
        d = dim
        w = np.zeros((d, 2, 3 * d))
        for j in range(d):
            w[j, 0, d + j] = self.beta0
            w[j, 1, d + j] = self.beta1
            w[j, 1, 2 * d + j] = self.alpha
        return w.reshape(d, 6 * d)
