"""Intention under robot excitation: the excitation response split and the impedance source.

Why a split. With a known zero-mean robot excitation force ``e`` on the handle (for identifying
the hand), the measured state ``x`` shakes in the excitation band. The impedance GP makes
``x_d`` a smooth function of θ(x, ẋ) and gets ``θ̇`` from the measured state, so the shake
enters its time derivatives, and the force the shake causes (``−M ẍ_f − D ẋ_f − K x_f``, of
the order of the excitation) is unexplained by a slow ``x_d``. The human's intention does not
follow the shake. Because the hand is linear in the model, ``u = M (ẍ_d − ẍ) + D (ẋ_d − ẋ) +
K (x_d − x)`` splits exactly for any ``x = x_s + x_f``::

    u_s = u + M ẍ_f + D ẋ_f + K x_f = M (ẍ_d − ẍ_s) + D (ẋ_d − ẋ_s) + K (x_d − x_s),

and the GP runs on the slow stream ``(x_s, ẋ_s, ẍ_s, u_s)``. The choice of ``x_f`` decides how
much an impedance error costs: the model error is ``(M̂ − M) ẍ_f + (D̂ − D) ẋ_f + (K̂ − K) x_f``
on top of the error the same impedance error makes on the slow part. A filter split (a
high-pass of ``x``) either leaves excitation in ``x_s`` or puts a phase-shifted copy of the
slow path motion into ``x_f`` (causal filters near the band edge), which an impedance error
then turns into a slow force error. :class:`ExcitationSplit` instead takes ``x_f`` as the
closed-loop response to the known excitation alone,
``(M_r + M̂) ẍ_f + (D_r + D̂) ẋ_f + K̂ x_f = e`` (robot admittance M_r, D_r, the current hand
estimate, semi-implicit Euler at the sample period): ``x_f`` has no content below the
excitation band, so the slow motion stays in ``x_s`` untouched. When the impedance in use
changes (a new identified estimate), the response of the kept samples is recomputed with it
from the stored excitation (:class:`ExcitationHistory`, :meth:`ExcitationSplit.restart`):
the slow states the split gave with the old impedance still hold the old response's error.

Impedance source. :class:`ImpedanceSource` supplies the (dim, dim) M, D, K the model uses and
their relative uncertainty: given matrices with a declared relative standard deviation, or the
running estimate of a :class:`~impenv.estimators.identification.HandImpedanceIdentifier` fed
the same stream (its vague prior, with its wide errors, while it is not ``valid``).

Uncertainty. :meth:`ImpedanceSource.mixture` gives the matrix-valued stiffness mixture of
:mod:`~impenv.estimators.gp.calibration`; for a pure scale uncertainty it reduces to the
closed form below. Under the equilibrium prior with the default k_xd variance ``(force_scale /
μ_k)²`` the x_d posterior is exactly covariant with the impedance scale: scaling M, D, K by c
scales the posterior deviation ``x̂_d − x`` by 1/c and its variance by 1/c². With the compliance
scale 1/c log-normal of mean 1 and log-standard deviation ``s`` per model axis (``s`` the
relative standard deviation of the stiffness along that axis), the mixture over c has the same
mean and the variance ``e^{s²} v + (e^{s²} − 1) (x̂_d − x)²`` (:func:`scale_mixture_variance`).
The shape of the impedance (ratios D/K, M/K, the principal axes) is taken at its estimate.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np

from impenv.estimators.gp.calibration import StiffnessMixture
from impenv.estimators.identification import HandImpedance, HandImpedanceIdentifier, vech_indices

__all__ = [
    "IMPEDANCE_MODES",
    "ExcitationHistory",
    "ExcitationSplit",
    "ImpedanceSource",
    "MassTermObserver",
    "scale_mixture_variance",
]

#: smallest hand-mass eigenvalue (kg) the mass-term observer uses (an identified M can be ~0)
MIN_OBSERVER_MASS = 1e-3

IMPEDANCE_MODES = ("given", "identify")


def scale_mixture_variance(var: np.ndarray, dev: np.ndarray, s2: np.ndarray) -> np.ndarray:
    """Variance (m²) of the log-normal impedance-scale mixture: ``e^{s²} var + (e^{s²} − 1)
    dev²`` for posterior variance ``var``, deviation ``dev = x̂_d − x`` (m) and log-variance
    ``s2`` of the compliance scale (broadcast per axis); ``var`` itself where ``s2 = 0``."""
    g = np.expm1(s2)
    return var + g * (var + dev * dev)


def psd(mat: np.ndarray, floor: float = 0.0) -> np.ndarray:
    """Symmetric part of ``mat`` with its eigenvalues clipped at ``floor``."""
    sym = 0.5 * (mat + mat.T)
    w, v = np.linalg.eigh(sym)
    if np.all(w >= floor):
        return sym
    return (v * np.maximum(w, floor)) @ v.T


class ExcitationSplit:
    """Response ``x_f`` of the closed loop to the known excitation (see the module docstring).

    ``robot_mass`` (kg) and ``robot_damping`` (Ns/m): the handle's admittance, (dim,) each;
    ``dt`` the sample period (s). :meth:`run` returns ``[x_f, ẋ_f, ẍ_f]`` at each sample and
    advances the state. An impedance estimate for which the discrete recursion would be
    unstable switches the split off (``x_f = 0``) until a stable one is set.
    """

    def __init__(self, dim: int, dt: float, robot_mass: np.ndarray, robot_damping: np.ndarray):
        self.dim, self.dt = int(dim), float(dt)
        self.robot_mass = np.diag(robot_mass)
        self.robot_damping = np.diag(robot_damping)
        self.stable = False
        self.reset()

    def reset(self) -> None:
        """Zero response (the excitation has not started)."""
        self._sv = np.zeros(3 * self.dim)  # [x_f, ẋ_f, the excitation of the next step]

    def set_impedance(self, mass: np.ndarray, damping: np.ndarray, stiffness: np.ndarray) -> None:
        """Use hand matrices (dim, dim) (kg, Ns/m, N/m) from the next sample on."""
        a = np.linalg.inv(self.robot_mass + mass)
        ad, ak = a @ (self.robot_damping + damping), a @ stiffness
        eye, dt = np.eye(self.dim), self.dt
        step = np.block([[eye - dt * dt * ak, dt * (eye - dt * ad)], [-dt * ak, eye - dt * ad]])
        self.stable = bool(np.max(np.abs(np.linalg.eigvals(step))) < 1.0)
        self._gain, self._ad, self._ak = a, ad, ak
        # one step as one affine map: [ẍ_f; x_f'; ẋ_f'] = T [x_f; ẋ_f; e] (:meth:`run_one`)
        zero = np.zeros_like(eye)
        acc = np.hstack([-ak, -ad, a])  # ẍ_f = a e − a_k x_f − a_d ẋ_f
        vel = np.hstack([zero, eye, zero]) + dt * acc  # ẋ_f' = ẋ_f + dt ẍ_f
        pos = np.hstack([eye, zero, zero]) + dt * vel  # x_f' = x_f + dt ẋ_f'
        self._step = np.vstack([acc, pos, vel])
        if not self.stable:
            self.reset()

    def run(self, excitation: np.ndarray) -> np.ndarray:
        """``excitation`` (n, dim) N -> (n, 3, dim): x_f (m), ẋ_f (m/s), ẍ_f (m/s²)."""
        d = self.dim
        out, x, v = self._simulate(excitation, self._sv[:d], self._sv[d : 2 * d])
        self._sv[:d], self._sv[d : 2 * d] = x, v
        return out

    def run_one(self, excitation: np.ndarray) -> np.ndarray:
        """:meth:`run` of one sample ``excitation`` (dim,) N -> (1, 3, dim), by one product
        with the step's affine map."""
        d = self.dim
        if not self.stable:
            return np.zeros((1, 3, d))
        sv = self._sv
        sv[2 * d :] = excitation
        y = self._step @ sv  # [ẍ_f, x_f', ẋ_f']
        out = np.concatenate((sv[: 2 * d], y[:d])).reshape(1, 3, d)
        sv[: 2 * d] = y[d:]
        return out

    def restart(self, excitation: np.ndarray) -> np.ndarray:
        """Re-run from rest over ``excitation`` (n, dim) N (the excitation since a time when
        the response had decayed) with the current impedance: the responses (n, 3, dim) as
        :meth:`run` gives them, and the state continues from the end of this run."""
        d = self.dim
        zero = np.zeros(d)
        out, x, v = self._simulate(excitation, zero, zero.copy())
        self._sv[:d], self._sv[d : 2 * d] = x, v
        return out

    def _simulate(
        self, excitation: np.ndarray, x: np.ndarray, v: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = excitation.shape[0]
        out = np.zeros((n, 3, self.dim))
        if not self.stable:
            return out, x, v
        dt = self.dt
        ge = excitation @ self._gain.T
        ad, ak = self._ad, self._ak
        for i in range(n):
            a = ge[i] - ad @ v - ak @ x
            out[i, 0], out[i, 1], out[i, 2] = x, v, a
            v = v + dt * a
            x = x + dt * v
        return out, x, v


class MassTermObserver:
    """The slow force without the hand's mass term, for a model that cannot carry it.

    Why. The state-θ impedance GP (θ = [x, ẋ], θ̇ = [ẋ, 0], θ̈ = 0) gets ``ë`` of the
    deviation ``e = x_d − x`` only through the curvature of ``x_d(θ)``; the parts driven by
    ``ẍ`` and the jerk are dropped. Near the hand's natural frequency ``√(K/M)`` (about 1.5 Hz
    for the low Table I preset with a 1.5 kg hand) ``M ë`` is as large as ``K e``, so the
    flexible ``x_d(θ)`` absorbs it as a wrong deviation. Because the hand is linear in the
    model, ``u_s = M ë + D ė + K e`` is a stable ODE for ``e`` driven by the measured slow
    force: its response gives ``ũ = u_s − M ë = D ė + K e``, the force a massless hand with
    the same deviation applies, which the GP then models with ``μ_m = 0``.

    ``ũ = G(s) u_s`` with ``G(s) = (M s² + D s + K)⁻¹ (D s + K)``, discretised by the bilinear
    (Tustin) transform at the row spacing ``step`` (A-stable: a stable hand stays stable at any
    step); :meth:`run` filters rows in stream order, starting from rest after :meth:`reset`.
    ``G(0) = I`` (the quasi-static force is kept) and ``G`` falls off above the hand's
    resonance, so the force noise ũ carries is coloured (the model-error scale ρ covers it).
    """

    def __init__(self, dim: int) -> None:
        self.dim = int(dim)
        self.step = 0.0
        eye = np.eye(self.dim)
        self._ad = np.eye(2 * self.dim)
        self._bd = np.zeros((2 * self.dim, self.dim))
        self._c = np.hstack([eye, 0.0 * eye])
        self.reset()

    def reset(self) -> None:
        """Deviation at rest, no previous row."""
        self._s = np.zeros(2 * self.dim)
        self._u: np.ndarray | None = None

    def set_impedance(
        self, mass: np.ndarray, damping: np.ndarray, stiffness: np.ndarray, step: float
    ) -> None:
        """Hand matrices (dim, dim) (kg, Ns/m, N/m) and row spacing ``step`` (s); restarts from
        rest (:meth:`reset`)."""
        d, h = self.dim, float(step)
        m = psd(mass, MIN_OBSERVER_MASS)
        minv = np.linalg.inv(m)
        eye, zero = np.eye(d), np.zeros((d, d))
        a = np.block([[zero, eye], [-minv @ stiffness, -minv @ damping]])
        b = np.vstack([zero, minv])
        left = np.linalg.inv(np.eye(2 * d) - 0.5 * h * a)
        self._ad = left @ (np.eye(2 * d) + 0.5 * h * a)
        self._bd = 0.5 * h * (left @ b)  # times (u_{k-1} + u_k): the trapezoidal input
        self._c = np.hstack([stiffness, damping])
        self.step = h
        self.reset()

    def run(self, force: np.ndarray) -> np.ndarray:
        """Slow-force rows (n, dim) N, consecutive at ``step`` -> ``D ė + K e`` (n, dim) N."""
        if force.shape[0] == 1 and self._u is not None:  # one row: one product
            u = force[0]
            self._s = self._ad @ self._s + self._bd @ (self._u + u)
            self._u = u.copy()
            return (self._c @ self._s)[None]
        out = np.empty_like(force, dtype=float)
        s, prev, ad, bd = self._s, self._u, self._ad, self._bd
        for i in range(force.shape[0]):
            u = force[i]
            s = ad @ s + bd @ ((u if prev is None else prev) + u)
            out[i] = self._c @ s
            prev = u
        self._s, self._u = s, (None if prev is None else prev.copy())
        return out


class ExcitationHistory:
    """The last ``capacity`` excitation samples (dim,) N of the stream, in a ring buffer, by
    absolute sample index (0 = first sample since the reset)."""

    def __init__(self, capacity: int, dim: int) -> None:
        self.capacity = int(capacity)
        self._buf = np.zeros((self.capacity, int(dim)))
        self.count = 0

    def reset(self) -> None:
        """Empty (the next sample is index 0)."""
        self.count = 0

    @property
    def first(self) -> int:
        """Index of the oldest sample held."""
        return max(0, self.count - self.capacity)

    def append(self, rows: np.ndarray) -> None:
        """Add (n, dim) samples in order."""
        n = rows.shape[0]
        if n >= self.capacity:
            rows, self.count = rows[-self.capacity :], self.count + n - self.capacity
            n = self.capacity
        i = self.count % self.capacity
        head = min(n, self.capacity - i)
        self._buf[i : i + head] = rows[:head]
        self._buf[: n - head] = rows[head:]
        self.count += n

    def append_one(self, row: np.ndarray) -> None:
        """Add one sample (dim,)."""
        self._buf[self.count % self.capacity] = row
        self.count += 1

    def since(self, start: int) -> np.ndarray:
        """Samples ``start`` .. the latest (``start >= first``), (count − start, dim)."""
        idx = np.arange(start, self.count) % self.capacity
        return self._buf[idx]


class ImpedanceSource:
    """The hand impedance the model uses: given, or identified online (see module docstring).

    Args:
        mode: ``"given"`` or ``"identify"``.
        prior: (mass, damping, stiffness) (dim, dim) matrices: the given impedance, or the
            identifier's prior (returned, with its wide errors, while it is not valid).
        rel_std: ``"given"``: relative standard deviation of the given matrices (>= 0).
        dim, dt: axes and sample period (s) of the identifier.
        identifier_kwargs: further arguments of ``HandImpedanceIdentifier`` (e.g. ``band``).
        rebuild_tolerance: relative (Frobenius) change of M, D or K since the matrices in use
            after which :meth:`refresh` adopts the new estimate.
    """

    def __init__(
        self,
        mode: str,
        prior: tuple[np.ndarray, np.ndarray, np.ndarray],
        rel_std: float,
        dim: int,
        dt: float,
        identifier_kwargs: dict[str, Any] | None,
        rebuild_tolerance: float,
    ) -> None:
        self.mode = mode
        self.prior = tuple(np.array(p, dtype=float) for p in prior)
        self.rel_std = float(rel_std)
        self.rebuild_tolerance = float(rebuild_tolerance)
        self.identifier: HandImpedanceIdentifier | None = None
        if mode == "identify":
            kw = dict(identifier_kwargs or {})
            kw.setdefault("prior", tuple(psd(p, 1e-3) + 0.0 for p in self.prior))
            self.identifier = HandImpedanceIdentifier(dim, dt, **kw)
        self.reset()

    def reset(self) -> None:
        """Back to the prior (identifier data forgotten)."""
        if self.identifier is not None:
            self.identifier.reset()
        self.estimate: HandImpedance | None = None
        self.matrices = self.prior
        self._valid = False

    @property
    def valid(self) -> bool:
        """``"identify"``: whether the matrices in use come from a valid identification."""
        return self._valid

    def refresh(self) -> bool:
        """Read the identifier; True when the matrices in use changed (the model is rebuilt)."""
        if self.identifier is None:
            return False
        est = self.identifier.estimate()
        self.estimate = est
        mats = (psd(est.mass), psd(est.damping), psd(est.stiffness, 1.0))
        change = max(
            np.linalg.norm(new - old) / max(np.linalg.norm(old), 1e-9)
            for new, old in zip(mats, self.matrices, strict=True)
        )
        if est.valid != self._valid or change > self.rebuild_tolerance:
            self.matrices, self._valid = mats, bool(est.valid)
            return True
        return False

    def deferred_mixture(self) -> Callable[[], StiffnessMixture]:
        """The stiffness mixture of the x_d band (:mod:`~impenv.estimators.gp.calibration`) of
        the current estimate and stiffness, built when called (a query may never need it):
        the declared scale uncertainty when given; the identifier's full covariance of vech K
        around the stiffness in use otherwise (its vague prior's while it is not valid)."""
        if self.identifier is None:
            return partial(StiffnessMixture.scale, self.rel_std**2, self.prior[2].shape[0])
        est = self.estimate if self.estimate is not None else self.identifier.estimate()
        self.estimate = est
        q = len(vech_indices(est.stiffness.shape[0]))
        return partial(StiffnessMixture.matrix, self.matrices[2], est.covariance[2 * q :, 2 * q :])

    def stiffness_rel_var(self, rotation: np.ndarray) -> np.ndarray:
        """Relative variance s² (dim,) of the stiffness along each model axis (rows of
        ``rotation``): ``rel_std²`` when given, from the identifier's covariance otherwise."""
        dim = rotation.shape[0]
        if self.identifier is None:
            return np.full(dim, self.rel_std**2)
        est = self.estimate if self.estimate is not None else self.identifier.estimate()
        self.estimate = est
        idx = vech_indices(dim)
        q = len(idx)
        cov = est.covariance[2 * q :, 2 * q :]
        k = self.matrices[2]
        out = np.empty(dim)
        for i, r in enumerate(rotation):
            g = np.array([r[a] * r[b] * (1.0 if a == b else 2.0) for a, b in idx])
            out[i] = float(g @ cov @ g) / max(float(r @ k @ r), 1e-9) ** 2
        return out
