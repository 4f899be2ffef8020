"""Online closed-loop identification of the hand's impedance with a known excitation force.

Setting (SI units). An admittance-controlled handle ``M_r ẍ + D_r ẋ = u + u_robot`` is held by a
human whose force on the handle is ``u = M (ẍ_d − ẍ) + D (ẋ_d − ẋ) + K (x_d − x) + n`` (``x_d``
latent and slow, ``n`` the human's motor noise). The robot force contains a known zero-mean
excitation ``e`` (e.g. a multisine in a band above the intention's time scale). Because ``n``
moves the handle through the closed loop, ``x, ẋ, ẍ`` are correlated with ``n`` and a plain
regression of ``u`` on them returns the robot's admittance (``−M_r, −D_r``), not the hand. ``e``
is independent of ``n`` and of ``x_d``; it is the instrument.

Method: instrumental variables (two-stage least squares / GMM) on band-passed signals, one job
per module of this package:

- :mod:`.screening`: which samples are accumulated (rejected samples, gaps, settling);
- :mod:`.filters`: period differencing (``period``), the causal band-pass of every signal and
  the instruments built from the excitation;
- :mod:`.moments`: the sums of outer products in batch-mean blocks (O(1) work and memory per
  sample, independent of the stream length), with forgetting (``forgetting_time``);
- :mod:`.solve`: the 2SLS estimate, its batch-means sandwich covariance and the misfit scale;
- :mod:`.parameters`: ``θ = [vech M, vech D, vech K]`` and the result :class:`HandImpedance`.

Sample screening: a sample with a non-finite entry or an entry beyond ``limits`` (defaults:
``|x| ≤ 10 m``, ``|ẋ| ≤ 10 m/s``, ``|ẍ| ≤ 1e3 m/s²``, ``|u| ≤ 1e3 N``, ``|e| ≤ 1e3 N``) is
rejected and counted; the filters are fed the last accepted sample instead. A run of rejected
samples longer than ``bridge_time`` is a gap: the ``settle_time`` seconds after it (filter
transients) are filtered but not accumulated. The first accepted sample initialises the filters
at their steady state and starts the same settling.

Validity: ``valid`` is True only when the moments are identified (excitation present, ``Σ z zᵀ``
and ``H`` well conditioned), at least ``min_blocks`` effective blocks were seen and the relative
standard error of every diagonal entry of M, D and K is at most ``max_relative_se``. Otherwise
the estimate is the documented vague ``prior`` with its wide standard errors, never the
(possibly weak-instrument) data value.

Posture (``posture=True``): the impedance of an arm changes with its posture as the hand moves
over the workspace, and a constant M, D, K fitted to such data is not their time average: the
excitation moves the handle most where the hand is compliant, so those postures dominate the
moments (a constant fit sits below the time average). The posture model makes each matrix an
affine function of the handle position, ``X(x) = X_0 + Σ_i X_i (x_i − c_i) / POSTURE_SCALE``
(``c`` the first accepted position): the regressors and instruments are multiplied by the
features ``h = [1, (x − c) / POSTURE_SCALE]``. The returned M, D, K are the model averaged over
the positions of the accepted samples (with the forgetting's weights): the time average of the
posture-varying impedance, with its covariance; ``HandImpedance.posture`` is the fit itself
(:class:`PostureImpedance`, ``at(x)``). ``posture="quadratic"`` also makes K quadratic in the
position (features ``r_i r_j``, ``r = (x − c) / POSTURE_SCALE``, multiplying the position
regressor only, with the two position-shaped instrument stages): an arm's Cartesian stiffness
``J⁻ᵀ K_q J⁻¹`` curves with the posture, and on a two-link arm the misfit of an affine K, not
the motor noise, dominates the residual. Where the features do not vary (a hand held at
one posture) the affine fit is not identified and the constant fit on the same sums is used.

Coupling (``coupling=(k_c, d_c)``): a known spring-damper between the measured handle and the
hand (a compliant handle, sensor mount or grasp; the measured force is the one it transmits,
``u = k_c δ + d_c δ̇``, ``δ`` the hand's displacement from the handle) acts in series with the
hand and makes the impedance seen at the handle frequency dependent. The hand's motion is then
reconstructed before the filters, ``x_hand = x + δ`` with ``δ_k = (u_k + c δ_{k−1}) / (k_c +
c)``, ``c = d_c / dt`` (the backward-difference form of the coupling law, exact for a
semi-implicit Euler simulation), and its differences for ẋ and ẍ, so that M, D, K are the
hand's own.

Signs: ``u`` is the force the human applies TO the handle (positive accelerates the handle in
+x); ``excitation`` is the known robot force on the handle (N). The returned M, D, K are the
hand's, as in ``u = M (ẍ_d − ẍ) + D (ẋ_d − ẋ) + K (x_d − x)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.signal import lfilter

from impenv.estimators._validation import (
    as_batch,
    as_vector,
    check_int,
    check_interval,
    check_limits,
    check_matrix,
    check_nonnegative,
    check_optional_range,
    check_positive,
    check_range,
    within_limits,
)
from impenv.estimators.identification.filters import InstrumentFilters
from impenv.estimators.identification.moments import MomentSums, divisor_near
from impenv.estimators.identification.parameters import (
    HandImpedance,
    ParameterLayout,
    PostureImpedance,
    posture_features,
)
from impenv.estimators.identification.screening import SettlingGate
from impenv.estimators.identification.solve import solve_moments

__all__ = ["DEFAULT_LIMITS", "MAX_PERIOD", "POSTURE_SCALE", "HandImpedanceIdentifier"]

#: Screening thresholds (absolute value per entry): x m, ẋ m/s, ẍ m/s², u N, excitation N.
DEFAULT_LIMITS = (10.0, 10.0, 1.0e3, 1.0e3, 1.0e3)
MAX_PERIOD = 120.0  # s, longest task period (bounds the ring buffer of the differencing)
_CHUNK = 256  # single-sample updates buffered before they are processed together
POSTURE_SCALE = 0.1  # m, position scale of the posture features (conditioning only)


class HandImpedanceIdentifier:
    """Recursive instrumental-variable identifier of the hand's M, D, K (see the module doc).

    Parameters (SI units):
        dim: Cartesian axes, 1..6.
        dt: sample period (s), finite > 0.
        band: excitation band (Hz), ``0 < band[0] < band[1] < 0.5 / dt``.
        forgetting_time: time constant (s) of the exponential forgetting, ``None`` for none;
            at least ``4 block_time``.
        block_time: batch-means block (s) for the standard errors, ``>= 0.5 / band[0]`` and
            ``>= 4 dt``.
        n_instruments: instrument signals per axis, 3..8.
        min_blocks: effective blocks needed before ``valid`` can be True, >= 2.
        max_relative_se: largest relative standard error of a diagonal entry of M, D, K for
            ``valid``, finite > 0.
        settle_time: seconds not accumulated after start and after a long gap (s >= 0);
            ``None``: until the slowest filter mode has decayed to 1 %.
        bridge_time: longest run of rejected samples (s) bridged by holding the last accepted
            sample without a new settling period, finite >= 0.
        prior: (mass, damping, stiffness) returned while not valid: scalars (× identity),
            (dim,) diagonals or (dim, dim) symmetric matrices; default a typical human arm.
        prior_relative_se: standard error of the prior relative to its diagonal entries
            (off-diagonal (i, j): relative to ``sqrt(p_ii p_jj)``), finite > 0.
        limits: screening thresholds (x, ẋ, ẍ, u, e), see :data:`DEFAULT_LIMITS`.
        period: period (s) of a repeated task (the human's desired path), ``None``: not
            periodic. Every signal is then differenced over one period (rounded to whole
            samples, ``4 block_time <= period <= MAX_PERIOD``) before the band-pass, which
            cancels the periodic intention force; the settling periods grow by one period,
            ``block_time`` becomes the nearest block that tiles the period, and the batch
            means include the covariance of blocks one period apart.
        misfit_scale: multiply the covariance by ``max(1, R)``, ``R`` the over-identification
            misfit ratio (:mod:`.solve`): errors that grow when the moments disagree, i.e. when
            the constant M, D, K model does not explain the data.
        posture: True: M, D, K affine in the handle position, returned as their average over
            the visited positions and as the fit (``HandImpedance.posture``, see the module
            doc); ``"quadratic"`` (dim <= 2): K quadratic, M and D affine; False: constant M,
            D, K.
        coupling: ``(stiffness N/m, damping Ns/m)`` of a known spring-damper between the
            handle and the hand (see the module doc), stiffness finite > 0, damping finite
            >= 0; ``None``: the hand holds the handle rigidly.
    """

    def __init__(
        self,
        dim: int = 2,
        dt: float = 1e-3,
        *,
        band: tuple[float, float] = (2.0, 15.0),
        forgetting_time: float | None = None,
        block_time: float = 0.5,
        n_instruments: int = 4,
        min_blocks: int = 8,
        max_relative_se: float = 0.5,
        settle_time: float | None = None,
        bridge_time: float = 0.005,
        prior: tuple[Any, Any, Any] = (1.5, 30.0, 400.0),
        prior_relative_se: float = 1.5,
        limits: Sequence[float] = DEFAULT_LIMITS,
        period: float | None = None,
        misfit_scale: bool = True,
        posture: bool | str = False,
        coupling: tuple[float, float] | None = None,
    ) -> None:
        self.dim = check_int("dim", dim, 1, 6)
        self.dt = check_positive("dt", dt, unit="s")
        nyquist = 0.5 / self.dt
        lo, _ = self.band = check_interval(
            "band", band, 0.0, nyquist, unit="Hz", note="the Nyquist frequency 0.5 / dt"
        )
        least = max(0.5 / lo, 4.0 * self.dt)
        self.block_time = check_range(
            "block_time", block_time, least, unit="s", note="max(0.5 / band[0], 4 dt)"
        )
        self.forgetting_time = check_optional_range(
            "forgetting_time", forgetting_time, 4.0 * self.block_time, unit="s", note="4 block_time"
        )
        self.n_instruments = check_int("n_instruments", n_instruments, 3, 8)
        self.min_blocks = check_int("min_blocks", min_blocks, 2)
        self.max_relative_se = check_positive("max_relative_se", max_relative_se)
        self.prior_relative_se = check_positive("prior_relative_se", prior_relative_se)
        if len(prior) != 3:
            raise ValueError("prior must be (mass, damping, stiffness)")
        self.prior = tuple(
            check_matrix(f"prior {n}", v, self.dim)
            for n, v in zip(("mass", "damping", "stiffness"), prior, strict=True)
        )
        lim = check_limits("limits", limits, ("x", "ẋ", "ẍ", "u", "e"))
        self.limits = tuple(float(v) for v in lim)
        self.misfit_scale = bool(misfit_scale)
        if not (isinstance(posture, bool) or posture == "quadratic"):
            raise ValueError(f"posture must be False, True or 'quadratic', got {posture!r}")
        if posture == "quadratic" and self.dim > 2:
            raise ValueError(
                f"posture='quadratic' needs dim <= 2 (the moment sums grow as dim^8), got {dim}"
            )
        self.posture = posture
        if coupling is None:
            self.coupling = None
        else:
            if len(coupling) != 2:
                raise ValueError(f"coupling must be (stiffness, damping) or None, got {coupling!r}")
            self.coupling = (
                check_positive("coupling stiffness", coupling[0], unit="N/m"),
                check_nonnegative("coupling damping", coupling[1], unit="Ns/m"),
            )
        per = check_optional_range(
            "period", period, 4.0 * self.block_time, MAX_PERIOD, unit="s", note="4 block_time"
        )
        self._n_period = 0 if per is None else round(per / self.dt)
        self.period = None if per is None else self._n_period * self.dt
        d = self.dim
        # input row order: ẍ, ẋ, x, u, e (so that the filtered y = [ẍ, ẋ, x, u] is a prefix)
        self._lim_row = np.repeat(lim[[2, 1, 0, 3, 4]], d)
        self._filters = InstrumentFilters(d, self.dt, self.band, self.n_instruments, self._n_period)
        settle = check_optional_range("settle_time", settle_time, 0.0, unit="s")
        n_settle = self._filters.settle_samples() if settle is None else round(settle / self.dt)
        n_bridge = round(check_nonnegative("bridge_time", bridge_time, unit="s") / self.dt)
        self.bridge_time = n_bridge * self.dt
        n_settle = int(n_settle) + self._n_period
        self.settle_time = n_settle * self.dt
        self._gate = SettlingGate(n_settle, n_bridge)
        block = max(1, round(self.block_time / self.dt))
        lag = 0  # blocks per period: differenced moments are correlated at this lag
        if self._n_period:
            block = divisor_near(self._n_period, block, round(least / self.dt))
            self.block_time = block * self.dt
            lag = self._n_period // block
        decay = (
            1.0
            if self.forgetting_time is None
            else math.exp(-block * self.dt / self.forgetting_time)
        )
        self._sample_decay = decay ** (1.0 / block)  # the same forgetting per sample
        nh = 1 + d if posture else 1  # features of M, D, K: 1 (and the scaled position)
        nk = d * (d + 1) // 2 if posture == "quadratic" else 0  # stiffness-only features
        nz = self._filters.n_instrument_columns
        self._sums = MomentSums((3 * nh + nk + 1) * d, nh * nz + nk * 2 * d, block, lag, decay)
        self._layout = ParameterLayout(d, nh, nk)
        self._layout_constant = ParameterLayout(d)
        ny = self._layout.ny
        # the constant model's moments inside the posture model's sums (fallback)
        rows = np.r_[0 : 3 * d, ny - d : ny]
        self._sub = (rows, np.arange(nz), (np.arange(nz)[:, None] * ny + rows).ravel())
        self.reset()

    # --- state ------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget every sample: filters, sums, counters."""
        self._gate.reset()
        self._filters.reset()
        self._sums.reset()
        self._pending: list[np.ndarray] = []
        self._pending_flags: list[tuple[bool, bool]] = []
        self._cache: tuple[tuple[int, int, int], HandImpedance] | None = None
        self._center: np.ndarray | None = None  # position of the posture features' origin (m)
        self._feature_sum = np.zeros(self._layout.groups)  # Σ weighted h
        self._feature_weight = 0.0  # Σ weights
        # coupling state: last δ (m), δ̇ (m/s) and accepted u (N); None before the first sample
        self._coupling_state: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    @property
    def n_samples(self) -> int:
        """Samples accumulated since the last reset."""
        return self._gate.n_samples

    @property
    def n_rejected(self) -> int:
        """Samples rejected by the screening since the last reset."""
        return self._gate.n_rejected

    # --- input --------------------------------------------------------------------------------
    _SIGNALS = ("xddot", "xdot", "x", "u", "excitation")  # the input row order

    def update(self, x: Any, xdot: Any, xddot: Any, u: Any, excitation: Any) -> bool:
        """Add one sample ((dim,) each: m, m/s, m/s², N, N); True if it is accumulated (False:
        rejected by the screening, or within a settling period)."""
        values = (xddot, xdot, x, u, excitation)
        try:
            row = np.array(values)
        except (TypeError, ValueError):
            row = None
        if row is None or row.shape != (5, self.dim) or row.dtype.kind not in "iuf":
            # the precise error (a well-formed set of samples would have passed above)
            row = np.concatenate(
                [as_vector(k, v, self.dim) for k, v in zip(self._SIGNALS, values, strict=True)]
            )
        row = row.astype(np.float64, copy=False).ravel()
        ok = bool(within_limits(row, self._lim_row).all())
        used = self._gate.step(ok)
        self._pending.append(row)
        self._pending_flags.append((ok, used))
        if len(self._pending) >= _CHUNK:
            self._flush()
        return used

    def update_batch(self, x: Any, xdot: Any, xddot: Any, u: Any, excitation: Any) -> int:
        """Add ``n`` samples ((n, dim) each, same units as :meth:`update`); returns how many were
        accumulated. Equivalent to ``n`` calls of :meth:`update` (to rounding)."""
        n = as_batch("x", x, self.dim).shape[0]
        values = (xddot, xdot, x, u, excitation)
        cols = [as_batch(k, v, self.dim, n) for k, v in zip(self._SIGNALS, values, strict=True)]
        if n == 0:
            return 0
        self._flush()
        v = np.hstack(cols)
        ok = within_limits(v, self._lim_row)
        used = self._gate.classify(ok)
        self._process(v, ok, used)
        return int(used.sum())

    # --- processing ---------------------------------------------------------------------------
    def _flush(self) -> None:
        if not self._pending:
            return
        v = np.array(self._pending)
        flags = np.array(self._pending_flags, dtype=bool)
        self._pending, self._pending_flags = [], []
        self._process(v, flags[:, 0], flags[:, 1])

    def _process(self, v: np.ndarray, ok: np.ndarray, used: np.ndarray) -> None:
        if self.coupling is not None:
            v = self._hand_motion(v, ok)
        out = self._filters.run(v, ok)
        if out is None:
            return
        s, y, z, x = out
        if self.posture:
            y, z = self._posture_terms(y, z, x, ok[s:])
        self._sums.add(y, z, used[s:])

    def _hand_motion(self, v: np.ndarray, ok: np.ndarray) -> np.ndarray:
        """Rows with the handle's ẍ, ẋ, x replaced by the hand's (module doc, coupling)."""
        d = self.dim
        good = np.flatnonzero(ok)
        if self._coupling_state is None:
            if good.size == 0:
                return v
            u0 = v[good[0], 3 * d : 4 * d]
            self._coupling_state = (u0 / self.coupling[0], np.zeros(d), u0.copy())
        delta_prev, rate_prev, u_last = self._coupling_state
        src = np.maximum.accumulate(np.where(ok, np.arange(len(v)), -1))
        u = np.where((src >= 0)[:, None], v[np.maximum(src, 0), 3 * d : 4 * d], u_last)
        k, c = self.coupling[0], self.coupling[1] / self.dt
        a, b = c / (k + c), 1.0 / (k + c)
        delta, _ = lfilter([b], [1.0, -a], u, axis=0, zi=(a * delta_prev)[None])
        rate = np.diff(np.vstack([delta_prev, delta]), axis=0) / self.dt
        acc = np.diff(np.vstack([rate_prev, rate]), axis=0) / self.dt
        self._coupling_state = (delta[-1].copy(), rate[-1].copy(), u[-1].copy())
        out = v.copy()
        out[:, : 3 * d] += np.hstack([acc, rate, delta])
        return out

    def _posture_terms(
        self, y: np.ndarray, z: np.ndarray, x: np.ndarray, ok: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Regressors and instruments times the posture features; the features' running mean
        over the accepted rows (``ok``: the settling periods' positions count, the visited
        positions' time average)."""
        if self._center is None:
            self._center = x[0].copy()
        h = posture_features(x, self._center, POSTURE_SCALE, self.posture == "quadratic")
        w = ok.astype(np.float64)
        if self._sample_decay < 1.0:
            lam = self._sample_decay
            w = w * lam ** np.arange(len(w) - 1, -1, -1, dtype=np.float64)
            self._feature_sum *= lam ** len(w)
            self._feature_weight *= lam ** len(w)
        self._feature_sum += w @ h
        self._feature_weight += float(w.sum())
        d = self.dim
        nh = 1 + d
        motion, pos, z_pos = y[:, : 3 * d], y[:, 2 * d : 3 * d], z[:, -2 * d :]
        quad = range(nh, h.shape[1])  # stiffness-only features: position regressor only
        y_h = np.hstack(
            [motion * h[:, j : j + 1] for j in range(nh)]
            + [pos * h[:, j : j + 1] for j in quad]
            + [y[:, 3 * d :]]
        )
        # instruments: all for M, D, K; the position-shaped last two stages for K only
        z_h = np.hstack(
            [z * h[:, j : j + 1] for j in range(nh)] + [z_pos * h[:, j : j + 1] for j in quad]
        )
        return y_h, z_h

    # --- estimate -----------------------------------------------------------------------------
    def estimate(self) -> HandImpedance:
        """The current estimate (the prior with wide errors while not ``valid``)."""
        self._flush()
        key = (self._sums.k, self.n_samples, self.n_rejected)
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1]
        est = self._estimate()
        self._cache = (key, est)
        return est

    def _fit(
        self, Y: np.ndarray, Z: np.ndarray, Q: np.ndarray, n_blocks: float
    ) -> tuple[np.ndarray, np.ndarray, PostureImpedance | None] | None:
        """``(θ, cov, posture)`` of the reported M, D, K (the posture model's average over the
        visited positions with its affine fit, or the constant model and None), None when not
        identified."""
        fit = solve_moments(Y, Z, Q, n_blocks, self._layout, self.misfit_scale)
        if not self.posture:
            return None if fit is None else (fit[0], fit[1], None)
        if fit is not None and self._feature_weight > 0.0:
            lay = self._layout
            hbar = self._feature_sum / self._feature_weight
            avg = np.kron(hbar, np.eye(lay.block)) @ lay.expand  # θ̄ = Σ_j hbar_j θ_j
            affine = PostureImpedance(
                self._center.copy(),
                POSTURE_SCALE,
                (lay.expand @ fit[0]).reshape(lay.groups, lay.block),
                lay.expand @ fit[1] @ lay.expand.T,
                self.posture == "quadratic",
            )
            return avg @ fit[0], avg @ fit[1] @ avg.T, affine
        rows, cols, q_idx = self._sub  # features constant: the constant model's moments
        const = solve_moments(
            Y[np.ix_(rows, cols)],
            Z[np.ix_(cols, cols)],
            Q[np.ix_(q_idx, q_idx)],
            n_blocks,
            self._layout_constant,
            self.misfit_scale,
        )
        return None if const is None else (const[0], const[1], None)

    def _estimate(self) -> HandImpedance:
        Y, Z, Q, n_blocks = self._sums.totals()
        layout = self._layout_constant
        fit = self._fit(Y, Z, Q, n_blocks) if n_blocks >= 2 else None
        if fit is not None:
            theta, cov, affine = fit
            mats, ses = layout.unpack(theta), layout.unpack(np.sqrt(np.diag(cov)))
            rel = max(
                float(np.max(np.diag(se) / np.abs(np.diag(mat))))
                for mat, se in zip(mats, ses, strict=True)
            )
            if n_blocks >= self.min_blocks and rel <= self.max_relative_se:
                return HandImpedance(
                    *mats,
                    *ses,
                    cov,
                    self.n_samples,
                    self.n_rejected,
                    True,
                    float(n_blocks),
                    affine,
                )
        se_prior = []
        for mat in self.prior:
            dg = np.sqrt(np.abs(np.diag(mat)))
            se_prior.append(self.prior_relative_se * np.outer(dg, dg))
        cov = np.diag(layout.pack(se_prior) ** 2)
        return HandImpedance(
            *(p.copy() for p in self.prior),
            *se_prior,
            cov,
            self.n_samples,
            self.n_rejected,
            False,
            float(n_blocks),
        )
