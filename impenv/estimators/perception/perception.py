"""Impedance perception (paper 2, section II) with surface-property extraction (section III).

Conventions (SI): ``position`` is the measured end-effector position p_r (m); ``force`` is the
force applied BY the end-effector ON the environment (N), so pressing into a surface with
outward normal n gives n·f < 0 and the perceived normal stiffness κ is positive. Feed both
through the same low-pass filter (filtering only the force biases κ).

Per sample (:meth:`ImpedancePerception.update`, no np.linalg call):

1. input check: a sample that is not finite, exceeds ``max_position`` (m) or ``max_force``
   (N) on any axis, or lies farther than ``max_speed`` · dt from the previous sample is
   skipped and counted in ``n_skipped`` (the regression history restarts after it);
2. virtual soft finger p = p_r + Δp_v (:mod:`.soft_finger`, bilinear transform);
3. regressor z = [x; y] of the bilinear-transformed model in the conditioned basis of
   :mod:`.rls`, from the last three samples;
4. forgetting λ_k = 2^(−decay_k): the weights halve after the probe has moved
   ``halving_distance`` or after ``halving_time`` has elapsed, whichever comes first at the
   current speed, but (``min_halving_samples``) never within fewer samples than the fit needs:
   decay_k = max(min(|Δp_r| / ``halving_distance``, 1 / n_min), dt / ``halving_time``); the
   stacked sums are rescaled, G ← λ_k G + z zᵀ (no stored history);
5. contact events (:mod:`.detector`): the force-level test and the CUSUM residual test of
   :class:`.detector.ContactStateMachine`; on an accepted event the sums are reset and nothing
   is accumulated during ``holdoff`` seconds (the filtered impact transient).

:meth:`ImpedancePerception.surface` solves the sums (Θ̂, K̂, B̂, M̂, ĉ, S, P, Π) and runs the
section III search. Its ``in_contact`` is the paper's gate k̂ᵀΠ_c⁻¹k̂ > 1 (Π_c = c Π, c the
residual correlation of the filtered data, see ``filter_cutoff``) AND a significant
compressive normal force: the weighted mean force and the latest force (extrapolated over the
sensor filter's group delay) must both satisfy −n̂·f > ``contact_force`` and the mean also
−n̂·f̄ > ``force_significance`` · σ_n, σ_n being the rms fit residual along n̂ (the gate alone
opens on free-space noise through the soft finger). ``valid`` additionally needs κ̂ larger
than its bound (Φ_n > 1), ``min_segment_time`` of data since the last event, and finite
numbers.

Sample-count floor of the forgetting. With the paper's 1 mm at a few cm/s the weights halve
within ~10 samples of low-pass filtered (correlated) data: fewer independent samples than the
1 + 3d regression parameters, so K̂, hence n̂, κ̂, μ̂, scatter widely on soft surfaces.
``min_halving_samples="auto"`` sets n_min = (1 + 3d) · c, c the filter's integrated
autocorrelation time in samples: one halving then holds at least one independent sample per
parameter. At low speed the distance rule still applies unchanged;
``min_halving_samples=0`` is the paper's rule exactly.

Quantisation floor: S is floored by Σw·σ₀²·I with σ₀² = ((K_v q_p)² + q_f²)/12 N², q_p the
position resolution (m) and q_f the force resolution (N): the variance of uniform rounding,
mapped to force through the finger.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from scipy.linalg.blas import dger as _dger

from impenv.estimators._validation import (
    as_vector,
    check_choice,
    check_int,
    check_nonnegative,
    check_positive,
    check_range,
)
from impenv.estimators.perception.detector import (
    NO_EVENT,
    ContactStateMachine,
    DetectedEvent,
    DetectorConfig,
    DiscontinuityDetector,
)
from impenv.estimators.perception.rls import (
    LENGTH_SCALE,
    ImpedanceFit,
    recentre,
    recentre_map,
    regressor_map,
    solve_sums,
)
from impenv.estimators.perception.sensor_filter import SensorFilter
from impenv.estimators.perception.soft_finger import SoftFingerCoefficients
from impenv.estimators.perception.surface import SurfaceEstimate, search_surface

__all__ = ["DetectedEvent", "ImpedancePerception"]

_RECENTRE_LIMIT = 20.0  # |p̄ − p_ref| / ℓ beyond which p_ref is moved (20 mm)
# Bounds of the cost-driving parameters (each 1-D search has ``grid`` points; the sensor
# filter's are in :mod:`.sensor_filter`).
_DT_RANGE = (1e-6, 1.0)  # s
_GRID_RANGE = (8, 10_000)
_MAX_ITERATIONS = 10_000


class ImpedancePerception:
    """Online stiffness-matrix estimator and surface-property search for d = 2 or 3.

    Args:
        dim: 2 or 3.
        dt: sampling period (s), in [1e-6, 1].
        soft_finger_stiffness: K_v (N/m); soft_finger_damping: B_v (Ns/m, 0 = pure spring).
        halving_distance: travel (m) after which the weights halve; halving_time: time (s).
        min_halving_samples: the weights never halve within fewer samples than this (see the
            module docstring); "auto" = (1 + 3d) × the filter's correlation time, 0 = the
            paper's rule.
        position_resolution: q_p (m); force_resolution: q_f (N) for the S floor.
        holdoff: seconds without accumulation after a detected event.
        min_segment_time: seconds of accumulated data before an estimate can be valid.
        contact_force: minimum compressive normal force (N) for ``in_contact``.
        force_significance: the mean normal force must exceed this many residual rms (σ_n).
        dof_correction: rescale S by Σw / (Σw − m) (see :func:`.rls.solve_sums`).
        filter_cutoff: cutoff (Hz) of the Butterworth low-pass the sensor data went through
            (the paper's 50 Hz), or None for unfiltered data; filter_cutoff · dt must lie in
            [1e-4, 0.5); filter_order: its order, 1 to 16. Filtered noise makes the residuals
            correlated; the reported bounds and the gate use S multiplied by their integrated
            autocorrelation time ``correlation`` = (Σh)² / Σh² samples (h: the digital
            filter's impulse response), see :meth:`.surface.SearchResult.calibrated`.
        detect: run the discontinuity detector (False: never reset the sums).
        detector: :class:`DetectorConfig`.
        grid: grid points of each 1-D search (8 to 10,000); iterations: cap of the search's
            polish (0 to 10,000).
        max_position: a sample with |p_r| above this (m) on any axis is absurd (skipped).
        max_force: a sample with |f| above this (N) on any axis is absurd (skipped).
        max_speed: a sample farther than ``max_speed`` · dt (m/s) from the previous one is
            absurd (skipped; the history restarts after it, so a true jump costs 1 sample).
    """

    def __init__(
        self,
        dim: int,
        dt: float,
        soft_finger_stiffness: float = 700.0,
        soft_finger_damping: float = 10.0,
        halving_distance: float = 1e-3,
        halving_time: float = 0.1,
        min_halving_samples: float | Literal["auto"] = "auto",
        position_resolution: float = 1e-5,
        force_resolution: float = 1e-3,
        holdoff: float = 0.05,
        min_segment_time: float = 0.03,
        contact_force: float = 0.05,
        force_significance: float = 3.0,
        dof_correction: bool = True,
        filter_cutoff: float | None = 50.0,
        filter_order: int = 4,
        detect: bool = True,
        detector: DetectorConfig | None = None,
        grid: int = 180,
        iterations: int = 60,
        max_position: float = 1e3,
        max_force: float = 1e4,
        max_speed: float = 10.0,
    ) -> None:
        self.dim = int(check_choice("dim", dim, (2, 3)))
        self.dt = check_range("dt", dt, *_DT_RANGE, unit="s")
        self.soft_finger_stiffness = check_positive("soft_finger_stiffness", soft_finger_stiffness)
        self.soft_finger_damping = check_nonnegative("soft_finger_damping", soft_finger_damping)
        self.halving_distance = check_positive("halving_distance", halving_distance)
        self.halving_time = check_positive("halving_time", halving_time)
        self.position_resolution = check_nonnegative("position_resolution", position_resolution)
        self.force_resolution = check_nonnegative("force_resolution", force_resolution)
        self.holdoff = check_range("holdoff", holdoff, 0.0, 1e4 * self.dt, unit="s")
        self.min_segment_time = check_range(
            "min_segment_time", min_segment_time, 0.0, 1e9 * self.dt, unit="s"
        )
        self.contact_force = check_nonnegative("contact_force", contact_force)
        self.force_significance = check_nonnegative("force_significance", force_significance)
        self.grid = check_int("grid", grid, *_GRID_RANGE)
        self.iterations = check_int("iterations", iterations, 0, _MAX_ITERATIONS)
        self.max_position = check_range("max_position", max_position, 0.0, 1e100, unit="m")
        self.max_force = check_range("max_force", max_force, 0.0, 1e100, unit="N")
        self.max_speed = check_range("max_speed", max_speed, 0.0, 1e100, unit="m/s")
        self.detect = bool(detect)
        self.dof_correction = bool(dof_correction)
        if detector is not None and not isinstance(detector, DetectorConfig):
            raise TypeError(f"detector must be a DetectorConfig, got {type(detector).__name__}")
        self.detector_config = detector if detector is not None else DetectorConfig()
        sensor = SensorFilter.design(filter_cutoff, filter_order, self.dt)
        self.filter_cutoff = sensor.cutoff
        self.correlation = sensor.correlation
        self._lag = sensor.delay  # s, group delay of the sensor filter
        d = self.dim
        self.m = 1 + 3 * d
        if isinstance(min_halving_samples, str):
            if min_halving_samples != "auto":
                raise ValueError(
                    f"min_halving_samples must be 'auto' or a number in [0, 1e6], got "
                    f"{min_halving_samples!r}"
                )
            n_min = self.m * self.correlation
        else:
            n_min = check_range("min_halving_samples", min_halving_samples, 0.0, 1e6)
        self.min_halving_samples = n_min
        self._max_distance_decay = 1.0 / n_min if n_min > 0.0 else math.inf
        self.noise_floor = (
            (self.soft_finger_stiffness * self.position_resolution) ** 2 + self.force_resolution**2
        ) / 12.0
        self._finger = SoftFingerCoefficients.bilinear(
            self.soft_finger_stiffness, self.soft_finger_damping, self.dt
        )
        self._map = regressor_map(d, self.dt)
        self._finger_map = self._finger.history_map(d)
        self._mz = self.m + d
        self._min_segment_samples = max(round(self.min_segment_time / self.dt), 1)
        self._time_decay = self.dt / self.halving_time
        self._det_time_decay = self.dt / self.detector_config.halving_time
        self._det_halving_distance = self.detector_config.halving_distance
        self._max_step2 = (self.max_speed * self.dt) ** 2
        self._detector = DiscontinuityDetector(self.m, d, self.noise_floor, self.detector_config)
        self._contacts = ContactStateMachine(
            self.detector_config,
            self.dt,
            self.contact_force,
            round(self.holdoff / self.dt),
            sensor.ring,
            self._detector,
        )
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Return to the initial state (no data, no events, counters zero)."""
        d, m = self.dim, self.m
        self._k = -1  # index of the latest sensor slot (time = k dt), skipped samples included
        self._n_accepted = 0
        self.n_skipped = 0
        self._nhist = 0  # consecutive accepted samples in the history (saturates at 2)
        self._last_position: list[float] = []  # latest accepted p_r (m)
        self._hist = np.zeros((3, 3 * d))  # rows newest first: [p_r, f, Δp_v]
        self._offset = np.zeros(m + d)
        self._offset[0] = 1.0
        self._p_ref = np.zeros(d)
        self._g = np.zeros((m + d, m + d), order="F")  # Fortran order for BLAS dger
        self._z = np.zeros(m + d)
        self._segment_samples = 0
        self._fresh_segment = True
        self._contacts.reset()

    @property
    def events(self) -> list[DetectedEvent]:
        """Accepted contact/separation events since reset, oldest first."""
        return self._contacts.events

    @property
    def n_samples(self) -> int:
        """Number of accepted samples since reset (skipped ones are in ``n_skipped``)."""
        return self._n_accepted

    @property
    def time(self) -> float:
        """Time (s) of the latest sample (accepted or skipped), sample 0 at t = 0."""
        return self._k * self.dt

    @property
    def sums(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of (R, Q, F) in the scaled basis of :mod:`.rls` (y = φ/4)."""
        m = self.m
        g = self._g
        return g[:m, :m].copy(), g[:m, m:].copy(), g[m:, m:].copy()

    @property
    def p_ref(self) -> np.ndarray:
        """Current reference position (m) of the regressor."""
        return self._p_ref.copy()

    @property
    def weight_sum(self) -> float:
        """Σ w of the current sums (effective number of samples)."""
        return float(self._g[0, 0])

    @property
    def detector(self) -> DiscontinuityDetector:
        """The residual (CUSUM) test (its statistic and RLS model are inspectable)."""
        return self._detector

    @property
    def contacts(self) -> ContactStateMachine:
        """The contact state machine (state, events, hold-off)."""
        return self._contacts

    # ----------------------------------------------------------------- update
    def update(self, position: np.ndarray, force: np.ndarray) -> int:
        """Absorb one sample: measured position (d,) m and force (d,) N on the environment.

        Returns 1 if a contact, -1 if a separation was detected at this sample, else 0.
        Wrong shapes raise ValueError (non-numbers TypeError) before any state changes;
        non-finite and absurd samples (see the class docstring) are skipped, counted in
        ``n_skipped`` and not in ``n_samples``; they still occupy their time slot.
        """
        d = self.dim
        pos = as_vector("position", position, d)
        frc = as_vector("force", force, d)
        self._k += 1
        # plain-Python checks (d <= 3 numbers; comparisons with NaN are False, no overflow)
        pl, mp, mf = pos.tolist(), self.max_position, self.max_force
        ok = True
        for v in pl:
            if not -mp <= v <= mp:
                ok = False
        for v in frc.tolist():
            if not -mf <= v <= mf:
                ok = False
        if ok and self._nhist > 0:
            s2 = 0.0
            for a, b in zip(pl, self._last_position, strict=True):
                s2 += (a - b) * (a - b)
            ok = s2 <= self._max_step2
        if not ok:
            self.n_skipped += 1
            self._nhist = 0
            return NO_EVENT
        self._last_position = pl
        h = self._hist
        h[1:] = h[:-1]
        h[0, :d] = pos
        h[0, d : 2 * d] = frc
        self._n_accepted += 1
        if self._nhist == 0:  # (re)start: finger at rest under the current force
            h[0, 2 * d :] = frc * (1.0 / self.soft_finger_stiffness)
            self._nhist = 1
            return NO_EVENT
        h[0, 2 * d :] = self._finger_map @ h[:2].ravel()
        if self._nhist < 2:
            self._nhist = 2
            return NO_EVENT
        zx = self._map @ h.ravel()
        y = zx[self.m : self._mz]  # (f_k + 2 f_k-1 + f_k-2) / 4, N (no offset on y)
        contacts = self._contacts
        if self.detect:
            event = contacts.force_test(self._k, y)
            if event != NO_EVENT:
                self._clear_sums()
                return event
        if contacts.holding_off(self._k):
            return NO_EVENT
        if self._fresh_segment:
            self._fresh_segment = False
            pv = h[:, :d] + h[:, 2 * d :]
            self._set_reference(0.25 * pv[0] + 0.5 * pv[1] + 0.25 * pv[2])
        zx[: self._mz] += self._offset
        z = zx[: self._mz]
        self._z = z
        dpr = zx[self._mz :]
        dist = math.sqrt(float(dpr @ dpr))
        decay = dist / self.halving_distance
        if decay > self._max_distance_decay:
            decay = self._max_distance_decay
        if decay < self._time_decay:
            decay = self._time_decay
        lam = 2.0**-decay
        g = self._g
        if self.detect:
            decay = dist / self._det_halving_distance
            if decay < self._det_time_decay:
                decay = self._det_time_decay
            event = self._detector.step(z[: self.m], z[self.m :], 2.0**-decay)
            if event != NO_EVENT:
                mean = g[0, self.m :] / g[0, 0] if g[0, 0] > 0.0 else None
                event = contacts.alarm(self._k, event, z[self.m :], mean)
                if event != NO_EVENT:
                    self._clear_sums()
                    return event
        g *= lam
        _dger(1.0, z, z, a=g, overwrite_a=1)
        self._segment_samples += 1
        if (self._segment_samples & 15) == 0:
            contacts.follow(g[0, self.m :])  # contact direction: the segment's mean force
            if np.max(np.abs(z[1 : 1 + d])) > _RECENTRE_LIMIT:
                shift = z[1 : 1 + d] * LENGTH_SCALE
                recentre(g, d, shift)
                self._detector.change_basis(
                    recentre_map(self.m, d, shift), recentre_map(self.m, d, -shift)
                )
                self._set_reference(self._p_ref + shift)
        return NO_EVENT

    def _clear_sums(self) -> None:
        """An accepted event: start a new segment (empty sums, new reference position)."""
        self._g[...] = 0.0
        self._segment_samples = 0
        self._fresh_segment = True

    def _set_reference(self, p_ref: np.ndarray) -> None:
        self._p_ref = np.array(p_ref, dtype=np.float64)
        self._offset[1 : 1 + self.dim] = -self._p_ref / LENGTH_SCALE

    # ---------------------------------------------------------------- outputs
    def fit(self) -> ImpedanceFit:
        """Θ̂, K̂, B̂, M̂, ĉ, S (floored), P of the current sums (``valid=False`` if singular)."""
        return solve_sums(
            self._g,
            self.dim,
            self._p_ref,
            self.noise_floor,
            dof_correction=self.dof_correction,
        )

    def surface(self) -> SurfaceEstimate:
        """Section III search on the current K̂ and its ellipsoid; never raises."""
        d = self.dim
        if self._segment_samples < 1:
            return SurfaceEstimate.invalid(d)
        fit = self.fit()
        if not fit.valid:
            return SurfaceEstimate.invalid(d)
        # necessary conditions for in_contact, checked before the (costlier) search:
        # |f̄| and |f_k| above contact_force (−n·f <= |f| for any unit n)
        y_now = self._z[self.m :]
        cf = self.contact_force
        if float(fit.mean_force @ fit.mean_force) <= cf * cf or float(y_now @ y_now) <= cf * cf:
            return SurfaceEstimate.invalid(d)
        try:
            res = search_surface(
                fit.stiffness, fit.p_matrix, fit.residual, self.grid, self.iterations
            )
        except np.linalg.LinAlgError:
            res = None
        if res is None:
            return SurfaceEstimate.invalid(d)
        res = res.oriented(fit.mean_force, fit.mean_velocity).calibrated(self.correlation)
        n = res.normal
        sigma_n = math.sqrt(max(float(n @ fit.residual @ n) / fit.weight_sum, 0.0))
        fn_mean = -float(n @ fit.mean_force)
        # latest normal force, extrapolated over the sensor filter's group delay: the filtered
        # force lags the contact by that much, so a lift-off in progress is not reported valid
        h = self._hist
        rate = (h[0, d : 2 * d] - h[2, d : 2 * d]) * (0.5 / self.dt)
        fn_now = -float(n @ y_now) - max(float(n @ rate), 0.0) * self._lag
        kb, mu, mub = res.stiffness_bound, res.friction, res.friction_bound
        numbers = np.array([res.kappa, kb, mu, mub, res.distance, *n, *res.tangent])
        finite = bool(np.all(np.isfinite(numbers)))
        in_contact = bool(
            finite
            and res.calibrated_gate > 1.0
            and fn_mean > max(self.contact_force, self.force_significance * sigma_n)
            and fn_now > self.contact_force
        )
        valid = bool(
            in_contact and res.kappa > kb and self._segment_samples >= self._min_segment_samples
        )
        if not finite:
            return SurfaceEstimate.invalid(d)
        return SurfaceEstimate(
            normal=n.copy(),
            tangent=res.tangent.copy(),
            stiffness=res.kappa,
            stiffness_bound=kb,
            friction=mu,
            friction_bound=mub,
            in_contact=in_contact,
            valid=valid,
            criterion=res.criterion,
            distance=res.distance,
            gate=res.gate,
        )
