"""Contact model of the SlidingProbe envs: a ball on a flat surface with Coulomb friction.

Per physics step, linear-implicit so the stiff rigid contact is stable at any stiffness:

- Gap ``g = n·(p - q) - r`` (m): ball-to-surface distance, ``n`` the unit outward normal,
  ``q`` a point of the surface, ``r`` the ball radius; contact while ``g < 0``.
- Normal force on the probe ``f_n = max(0, -k g' - c ġ')`` (N), evaluated at the end of the
  step (backward Euler), with ``k``, ``c`` the contact's stiffness and damping. Rigid surfaces
  use a stiff penalty contact whose damping ratio sets the restitution, so a ball touching
  down bounces briefly before it settles into sliding, as a real ball on a board does.
- Coulomb friction, solved like a velocity-level constraint: the tangential force that would
  stop the tangential motion this step, clipped to ``±μ f_n``. While sliding it is exactly
  ``-μ f_n`` along the sliding direction; sticking is handled without chatter.
"""

from __future__ import annotations

import numpy as np


class PenaltyContact:
    """Contact force on the probe (N, world frame) for one physics step of ``dt`` s.

    ``stiffness`` N/m, ``damping`` Ns/m, ``friction`` μ, probe ``mass`` kg and ``radius`` m;
    ``tangent``/``normal`` the surface frame and ``point`` a surface point (m).
    """

    __slots__ = ("_c", "_dt", "_k", "_kdt_c", "_lin", "_m", "_mu", "_n", "_q", "_r", "_t")

    def __init__(
        self,
        stiffness: float,
        damping: float,
        friction: float,
        mass: float,
        radius: float,
        dt: float,
        tangent: np.ndarray,
        normal: np.ndarray,
        point: np.ndarray,
    ) -> None:
        self._k, self._c, self._mu = float(stiffness), float(damping), float(friction)
        self._m, self._r, self._dt = float(mass), float(radius), float(dt)
        self._t = tuple(np.asarray(tangent, dtype=float).tolist())
        self._n = tuple(np.asarray(normal, dtype=float).tolist())
        self._q = tuple(np.asarray(point, dtype=float).tolist())
        k, c, m = self._k, self._c, self._m
        self._lin = 1.0 + (k * dt + c) * dt / m
        self._kdt_c = k * dt + c

    def gap(self, x: float, y: float) -> float:
        """Ball-to-surface distance (m) of a probe centred at (x, y); negative in contact."""
        (nx, ny), (qx, qy) = self._n, self._q
        return nx * (x - qx) + ny * (y - qy) - self._r

    def force(self, x: float, y: float, vfx: float, vfy: float) -> tuple[float, float]:
        """Contact force (N) on a probe at (x, y) whose contact-free velocity at the end of the
        step would be (vfx, vfy) (m/s)."""
        (tx, ty), (nx, ny), (qx, qy) = self._t, self._n, self._q
        dt = self._dt
        vfz = nx * vfx + ny * vfy
        z = nx * (x - qx) + ny * (y - qy) - self._r
        fn = ft = 0.0
        if z + dt * vfz < 0.0:
            fn = (-self._k * z - self._kdt_c * vfz) / self._lin
            if fn > 0.0:
                # Coulomb: the force that stops tangential motion, clipped to ±μ f_n
                vft = tx * vfx + ty * vfy
                ft = -self._m * vft / dt
                fmax = self._mu * fn
                ft = fmax if ft > fmax else (-fmax if ft < -fmax else ft)
            else:
                fn = 0.0
        return fn * nx + ft * tx, fn * ny + ft * ty
