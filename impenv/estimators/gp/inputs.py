"""Inputs of the interaction-force GPs: kinematic samples and the paths theta(t) built from them.

:class:`GPInputs` holds the kinematic samples (x, xdot, xddot, jerk, t) a covariance model needs;
:func:`theta_path` builds theta, theta_dot and theta_ddot for ``theta = t`` ("time"), ``theta = x``
("position") and ``theta = [x, xdot]`` ("state", optionally with acceleration and jerk set to zero
as in the paper's human experiment) as a :class:`ThetaPath`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["THETA_MODES", "GPInputs", "ThetaPath", "theta_dim", "theta_path"]

THETA_MODES = ("time", "position", "state")


def _as_2d(name: str, a: np.ndarray | None, n: int | None = None) -> np.ndarray | None:
    if a is None:
        return None
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise ValueError(f"{name} must be a (n, dim) array, got shape {arr.shape}")
    if n is not None and arr.shape[0] != n:
        raise ValueError(f"{name} has {arr.shape[0]} rows, expected {n}")
    return arr


@dataclass(frozen=True)
class GPInputs:
    """Kinematic inputs of the interaction-force GP, all float64 ``(n, D)`` arrays in SI units.

    ``x`` position (m), ``xdot`` velocity (m/s), ``xddot`` acceleration (m/s^2), ``xdddot`` jerk
    (m/s^3), ``t`` time (s, shape ``(n,)``). Only what the chosen model needs must be given.
    """

    x: np.ndarray
    xdot: np.ndarray
    xddot: np.ndarray | None = None
    xdddot: np.ndarray | None = None
    t: np.ndarray | None = None

    def __post_init__(self) -> None:
        x = _as_2d("x", self.x)
        n = x.shape[0]
        xdot = _as_2d("xdot", self.xdot, n)
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "xdot", xdot)
        if xdot.shape[1] != x.shape[1]:
            raise ValueError("xdot must have the same number of columns as x")
        for name in ("xddot", "xdddot"):
            arr = _as_2d(name, getattr(self, name), n)
            if arr is not None and arr.shape[1] != x.shape[1]:
                raise ValueError(f"{name} must have the same number of columns as x")
            object.__setattr__(self, name, arr)
        if self.t is not None:
            t = np.asarray(self.t, dtype=np.float64).reshape(-1)
            if t.shape[0] != n:
                raise ValueError(f"t has {t.shape[0]} entries, expected {n}")
            object.__setattr__(self, "t", t)

    @property
    def n(self) -> int:
        """Number of samples."""
        return self.x.shape[0]

    @property
    def dim(self) -> int:
        """Number of Cartesian axes D."""
        return self.x.shape[1]

    @property
    def xi(self) -> np.ndarray:
        """``xi = [x, xdot]`` (n, 2D): input of k_d, k_k, k_hat and the naive GP (no xddot)."""
        return np.hstack([self.x, self.xdot])

    def finite_mask(self) -> np.ndarray:
        """Boolean (n,) mask of rows whose given fields are all finite."""
        mask = np.isfinite(self.x).all(1) & np.isfinite(self.xdot).all(1)
        for a in (self.xddot, self.xdddot):
            if a is not None:
                mask &= np.isfinite(a).all(1)
        if self.t is not None:
            mask &= np.isfinite(self.t)
        return mask

    def subset(self, index: np.ndarray | slice) -> GPInputs:
        """Rows ``index`` of every given field."""

        def take(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else a[index]

        return GPInputs(
            self.x[index], self.xdot[index], take(self.xddot), take(self.xdddot), take(self.t)
        )


@dataclass(frozen=True)
class ThetaPath:
    """theta (n, p) and its first and second time derivatives (n, p); ``ddtheta`` may be None."""

    theta: np.ndarray
    dtheta: np.ndarray
    ddtheta: np.ndarray | None = None

    def subset(self, index: np.ndarray | slice) -> ThetaPath:
        dd = None if self.ddtheta is None else self.ddtheta[index]
        return ThetaPath(self.theta[index], self.dtheta[index], dd)


def theta_dim(mode: str, dim: int) -> int:
    """Dimension p of theta for a mode and D Cartesian axes."""
    return {"time": 1, "position": dim, "state": 2 * dim}[mode]


def theta_path(
    inputs: GPInputs,
    mode: str,
    zero_higher: bool = False,
    need_dtheta: bool = True,
    need_ddtheta: bool = True,
) -> ThetaPath:
    """Build theta, theta_dot, theta_ddot from kinematic inputs.

    * ``"time"``: theta = t, theta_dot = 1, theta_ddot = 0 (needs ``t``).
    * ``"position"``: theta = x, theta_dot = xdot, theta_ddot = xddot.
    * ``"state"``: theta = [x, xdot], theta_dot = [xdot, xddot], theta_ddot = [xddot, xdddot];
      with ``zero_higher`` acceleration and jerk are set to 0 (theta_dot = [xdot, 0],
      theta_ddot = 0), the paper's approximation for the human experiment.

    Derivatives not requested (``need_*`` False) are returned as zeros or None without requiring
    the corresponding inputs.
    """
    if mode not in THETA_MODES:
        raise ValueError(f"theta mode must be one of {THETA_MODES}, got {mode!r}")
    n = inputs.n

    def require(name: str) -> np.ndarray:
        arr = getattr(inputs, name)
        if arr is None:
            raise ValueError(
                f"inputs.{name} is required for theta={mode!r} (zero_higher={zero_higher})"
            )
        return arr

    if mode == "time":
        th = require("t")[:, None]
        return ThetaPath(th, np.ones_like(th), np.zeros_like(th) if need_ddtheta else None)
    if mode == "position":
        th = inputs.x
        dth = inputs.xdot
        ddth = require("xddot") if need_ddtheta else None
        return ThetaPath(th, dth, ddth)
    th = np.hstack([inputs.x, inputs.xdot])
    zeros = np.zeros((n, inputs.dim))
    if zero_higher:
        dth = np.hstack([inputs.xdot, zeros])
        ddth = np.zeros_like(th) if need_ddtheta else None
        return ThetaPath(th, dth, ddth)
    dth = (
        np.hstack([inputs.xdot, require("xddot")])
        if need_dtheta
        else np.hstack([inputs.xdot, zeros])
    )
    ddth = np.hstack([require("xddot"), require("xdddot")]) if need_ddtheta else None
    return ThetaPath(th, dth, ddth)
