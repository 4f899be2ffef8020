"""Impedance perception (paper 2, section II) with surface-property extraction (section III).

Conventions (SI): ``position`` is the measured end-effector position p_r (m); ``force`` is the
force applied BY the end-effector ON the environment (N), so pressing into a surface with
outward normal n gives n·f < 0 and the perceived normal stiffness κ is positive. Feed both
through the same low-pass filter (filtering only the force biases κ).

Per sample (:meth:`ImpedancePerception.update`, no np.linalg call):

1. virtual soft finger p = p_r + Δp_v (:mod:`.soft_finger`, bilinear transform);
2. regressor z = [x; y] of the bilinear-transformed model in the conditioned basis of
   :mod:`.rls`, from the last three samples;
3. forgetting λ_k = 2^(−max(|Δp_r| / ``halving_distance``, dt / ``halving_time``)): the
   weights halve after the probe has moved ``halving_distance`` or after ``halving_time`` has
   elapsed, whichever comes first at the current speed; the stacked sums are rescaled,
   G ← λ_k G + z zᵀ (no stored history);
4. the discontinuity detector (:mod:`.detector`) tests the sample; on an alarm the sums are
   reset, the event is recorded, and no sample is accumulated during ``holdoff`` seconds (the
   filtered impact transient). Alarms that are physically impossible (two contacts or two
   separations in a row, a contact without a force above ``contact_force``) only restart the
   detector's model (a weak contact alarm is accepted if the force exceeds ``contact_force``
   within the arming time);
5. the force-level test of :mod:`.detector` (item 5 there), from the smoothed force
   y_k = (f_k + 2 f_k-1 + f_k-2)/4 alone, runs even during the hold-off: a lift-off is
   reported when the compressive force along the contact direction has stayed at the noise
   level (``release_force``) for ``release_samples`` samples, which also covers the filter's
   ≈ 8 ms delay; a rigid bounce (separation and re-contact 20-40 ms after touchdown, inside
   the hold-off) is reported as a separation and a contact. Either test may report an event
   first; the other's later alarm is then rejected (two of a kind in a row).

:meth:`ImpedancePerception.surface` solves the sums (Θ̂, K̂, B̂, M̂, ĉ, S, P, Π) and runs the
section III search. Its ``in_contact`` is the paper's gate k̂ᵀΠ_c⁻¹k̂ > 1 (Π_c = c Π, c the
residual correlation of the filtered data, see ``filter_cutoff``) AND a significant
compressive normal force: the weighted mean force and the latest force (extrapolated over the
sensor filter's group delay) must both satisfy −n̂·f > ``contact_force`` and the mean also
−n̂·f̄ > ``force_significance`` · σ_n, σ_n being the
rms fit residual along n̂ (the gate alone opens on free-space noise through the soft finger).
``valid`` additionally needs κ̂ larger than its bound (Φ_n > 1), ``min_segment_time`` of data
since the last event, and finite numbers.

Quantisation floor: S is floored by Σw·σ₀²·I with σ₀² = ((K_v q_p)² + q_f²)/12 N², q_p the
position resolution (m) and q_f the force resolution (N): the variance of uniform rounding,
mapped to force through the finger.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal
from scipy.linalg.blas import dger as _dger

from impenv.estimators.perception.detector import (
    CONTACT,
    NO_EVENT,
    SEPARATION,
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
from impenv.estimators.perception.soft_finger import SoftFingerCoefficients
from impenv.estimators.perception.surface import SurfaceEstimate, search_surface

_RECENTRE_LIMIT = 20.0  # |p̄ − p_ref| / ℓ beyond which p_ref is moved (20 mm)


def _filtered_noise_correlation(order: int, cutoff: float, dt: float) -> tuple[float, float, float]:
    """Integrated autocorrelation time (samples, >= 1) of white noise through a digital
    Butterworth low-pass, (Σh)² / Σh², its DC group delay Σ k h_k / Σ h_k (samples), and its
    ring ratio: the largest |h_k| after the first negative lobe of h, over max h (how far a
    filtered impact pulse or force step rings back); h is the impulse response."""
    sos = signal.butter(order, cutoff, fs=1.0 / dt, output="sos")
    impulse = np.zeros(max(int(40.0 / (cutoff * dt)), 256))
    impulse[0] = 1.0
    h = signal.sosfilt(sos, impulse)
    neg = np.flatnonzero(h < 0.0)
    ring = 0.0
    if neg.size:  # end of the first negative lobe: the next non-negative sample after it
        after = np.flatnonzero(h[neg[0] :] >= 0.0)
        if after.size:
            ring = float(np.max(np.abs(h[neg[0] + after[0] :])) / np.max(h))
    corr = max(1.0, float(np.sum(h) ** 2 / np.sum(h * h)))
    return corr, float(np.arange(h.size) @ h / h.sum()), ring


@dataclass(frozen=True)
class DetectedEvent:
    """A discontinuity found by the detector: time (s since reset) and kind."""

    time: float
    kind: str  # "contact" or "separation"


def _check_positive(name: str, value: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return v


def _check_nonnegative(name: str, value: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and v >= 0.0):
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    return v


class ImpedancePerception:
    """Online stiffness-matrix estimator and surface-property search for d = 2 or 3.

    Args:
        dim: 2 or 3.
        dt: sampling period (s).
        soft_finger_stiffness: K_v (N/m); soft_finger_damping: B_v (Ns/m, 0 = pure spring).
        halving_distance: travel (m) after which the weights halve; halving_time: time (s).
        position_resolution: q_p (m); force_resolution: q_f (N) for the S floor.
        holdoff: seconds without accumulation after a detected event.
        min_segment_time: seconds of accumulated data before an estimate can be valid.
        contact_force: minimum compressive normal force (N) for ``in_contact``.
        force_significance: the mean normal force must exceed this many residual rms (σ_n).
        dof_correction: rescale S by Σw / (Σw − m) (see :func:`.rls.solve_sums`).
        filter_cutoff: cutoff (Hz) of the Butterworth low-pass the sensor data went through
            (the paper's 50 Hz), or None for unfiltered data; filter_order: its order.
            Filtered noise makes the residuals correlated; the reported bounds and the gate
            use S multiplied by their integrated autocorrelation time ``correlation`` =
            (Σh)² / Σh² samples (h: the digital filter's impulse response; 4.87 for the
            paper's filter), see :meth:`.surface.SearchResult.calibrated`.
        detect: run the discontinuity detector (False: never reset the sums).
        detector: :class:`DetectorConfig`.
        grid: grid points of each 1-D search; iterations: ascent iterations of step 3.
    """

    def __init__(
        self,
        dim: int,
        dt: float,
        soft_finger_stiffness: float = 700.0,
        soft_finger_damping: float = 10.0,
        halving_distance: float = 1e-3,
        halving_time: float = 0.1,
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
    ) -> None:
        if dim not in (2, 3):
            raise ValueError(f"dim must be one of (2, 3), got {dim!r}")
        self.dim = int(dim)
        self.dt = _check_positive("dt", dt)
        self.soft_finger_stiffness = _check_positive("soft_finger_stiffness", soft_finger_stiffness)
        self.soft_finger_damping = _check_nonnegative("soft_finger_damping", soft_finger_damping)
        self.halving_distance = _check_positive("halving_distance", halving_distance)
        self.halving_time = _check_positive("halving_time", halving_time)
        self.position_resolution = _check_nonnegative("position_resolution", position_resolution)
        self.force_resolution = _check_nonnegative("force_resolution", force_resolution)
        self.holdoff = _check_nonnegative("holdoff", holdoff)
        self.min_segment_time = _check_nonnegative("min_segment_time", min_segment_time)
        self.contact_force = _check_nonnegative("contact_force", contact_force)
        self.force_significance = _check_nonnegative("force_significance", force_significance)
        if int(grid) != grid or grid < 8:
            raise ValueError(f"grid must be an integer >= 8, got {grid!r}")
        if int(iterations) != iterations or iterations < 0:
            raise ValueError(f"iterations must be an integer >= 0, got {iterations!r}")
        self.grid, self.iterations = int(grid), int(iterations)
        self.detect = bool(detect)
        self.dof_correction = bool(dof_correction)
        self.correlation = 1.0
        self._lag = 0.0  # s, group delay of the sensor filter
        self._ring = 0.0  # ring ratio of the sensor filter's impulse response
        if filter_cutoff is not None:
            fc = _check_positive("filter_cutoff", filter_cutoff)
            if int(filter_order) != filter_order or filter_order < 1:
                raise ValueError(f"filter_order must be an integer >= 1, got {filter_order!r}")
            if not fc < 0.5 / self.dt:
                raise ValueError(f"filter_cutoff must be below 1 / (2 dt), got {filter_cutoff!r}")
            self.correlation, delay, self._ring = _filtered_noise_correlation(
                int(filter_order), fc, self.dt
            )
            self._lag = delay * self.dt
        self.detector_config = detector if detector is not None else DetectorConfig()
        d = self.dim
        self.m = 1 + 3 * d
        self.noise_floor = (
            (self.soft_finger_stiffness * self.position_resolution) ** 2 + self.force_resolution**2
        ) / 12.0
        self._finger = SoftFingerCoefficients.bilinear(
            self.soft_finger_stiffness, self.soft_finger_damping, self.dt
        )
        self._map = regressor_map(d, self.dt)
        self._finger_map = self._finger.history_map(d)
        self._mz = self.m + d
        self._holdoff_samples = round(self.holdoff / self.dt)
        self._min_segment_samples = max(round(self.min_segment_time / self.dt), 1)
        self._time_decay = self.dt / self.halving_time
        _check_positive("detector.halving_distance", self.detector_config.halving_distance)
        _check_positive("detector.halving_time", self.detector_config.halving_time)
        self._det_time_decay = self.dt / self.detector_config.halving_time
        self._det_halving_distance = self.detector_config.halving_distance
        dc = self.detector_config
        _check_nonnegative("detector.release_force", dc.release_force)
        _check_nonnegative("detector.recontact_margin", dc.recontact_margin)
        _check_nonnegative("detector.drift", dc.drift)
        for name in ("threshold", "p_initial", "p_cap", "clip"):
            _check_positive(f"detector.{name}", getattr(dc, name))
        if not 0.0 < float(dc.variance_forgetting) <= 1.0:
            raise ValueError(
                f"detector.variance_forgetting must be in (0, 1], got {dc.variance_forgetting!r}"
            )
        for name in ("release_samples", "arm_samples"):
            v = getattr(dc, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
                raise ValueError(f"detector.{name} must be an integer >= 1, got {v!r}")
        self._release_samples = int(self.detector_config.release_samples)
        self._bounce_samples = self._holdoff_samples + int(self.detector_config.arm_samples)
        self._detector = DiscontinuityDetector(self.m, d, self.noise_floor, self.detector_config)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Return to the initial state (no data, no events, counters zero)."""
        d, m = self.dim, self.m
        self._k = -1  # index of the latest sample (time = k dt)
        self.n_skipped = 0
        self._nhist = 0  # consecutive finite samples in the history (saturates at 2)
        self._hist = np.zeros((3, 3 * d))  # rows newest first: [p_r, f, Δp_v]
        self._offset = np.zeros(m + d)
        self._offset[0] = 1.0
        self._p_ref = np.zeros(d)
        self._g = np.zeros((m + d, m + d), order="F")  # Fortran order for BLAS dger
        self._z = np.zeros(m + d)
        self._segment_samples = 0
        self._holdoff_until = -1
        self._fresh_segment = True
        self.events: list[DetectedEvent] = []
        self._detector.reset()
        # force test state: contact state (NO_EVENT until the first event), compressive
        # direction u (unit), peak of u·f in the current contact, release counter, bounce window
        self._state = NO_EVENT
        self._u = np.zeros(d)
        self._peak = 0.0
        self._below = 0
        self._bounce_until = -1
        self._released = False
        self._pending_until = -1  # a contact alarm awaits force confirmation until this sample
        self._recontact_force = math.inf

    @property
    def n_samples(self) -> int:
        """Number of update() calls since reset (finite or not)."""
        return self._k + 1

    @property
    def time(self) -> float:
        """Time (s) of the latest sample, sample 0 at t = 0."""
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
        """The discontinuity detector (its CUSUM and statistic are inspectable)."""
        return self._detector

    # ----------------------------------------------------------------- update
    def update(self, position: np.ndarray, force: np.ndarray) -> int:
        """Absorb one sample: measured position (d,) m and force (d,) N on the environment.

        Returns 1 if a contact, -1 if a separation was detected at this sample, else 0.
        Non-finite samples are skipped and counted in ``n_skipped``.
        """
        self._k += 1
        d = self.dim
        h = self._hist
        h[1:] = h[:-1]
        h[0, :d] = position
        h[0, d : 2 * d] = force
        row = h[0, : 2 * d]
        if not math.isfinite(float(row @ row)):
            self.n_skipped += 1
            self._nhist = 0
            return NO_EVENT
        if self._nhist == 0:  # (re)start: finger at rest under the current force
            h[0, 2 * d :] = h[0, d : 2 * d] * (1.0 / self.soft_finger_stiffness)
            self._nhist = 1
            return NO_EVENT
        h[0, 2 * d :] = self._finger_map @ h[:2].ravel()
        if self._nhist < 2:
            self._nhist = 2
            return NO_EVENT
        zx = self._map @ h.ravel()
        y = zx[self.m : self._mz]  # (f_k + 2 f_k-1 + f_k-2) / 4, N (no offset on y)
        if self.detect:
            if self._k < self._pending_until and float(y @ y) > self.contact_force**2:
                return self._accept(CONTACT, y)  # a weak contact alarm, now confirmed
            if self._state != NO_EVENT:
                event = self._force_test(y)
                if event != NO_EVENT:
                    return event
        if self._k < self._holdoff_until:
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
        if decay < self._time_decay:
            decay = self._time_decay
        lam = 2.0**-decay
        if self.detect:
            decay = dist / self._det_halving_distance
            if decay < self._det_time_decay:
                decay = self._det_time_decay
            event = self._detector.step(z[: self.m], z[self.m :], 2.0**-decay)
            if event != NO_EVENT:
                event = self._on_event(event)
                if event != NO_EVENT:
                    return event
        g = self._g
        g *= lam
        _dger(1.0, z, z, a=g, overwrite_a=1)
        self._segment_samples += 1
        if (self._segment_samples & 15) == 0 and self._state == CONTACT:
            fm = g[0, self.m :]  # contact direction u follows the segment's mean force
            nf = math.sqrt(float(fm @ fm))
            if nf > 0.0:
                self._u = fm * (1.0 / nf)
        if (self._segment_samples & 15) == 0 and np.max(np.abs(z[1 : 1 + d])) > _RECENTRE_LIMIT:
            shift = z[1 : 1 + d] * LENGTH_SCALE
            recentre(g, d, shift)
            self._detector.change_basis(
                recentre_map(self.m, d, shift), recentre_map(self.m, d, -shift)
            )
            self._set_reference(self._p_ref + shift)
        return NO_EVENT

    def _set_reference(self, p_ref: np.ndarray) -> None:
        self._p_ref = np.array(p_ref, dtype=np.float64)
        self._offset[1 : 1 + self.dim] = -self._p_ref / LENGTH_SCALE

    def _on_event(self, event: int) -> int:
        """Label and accept (reset the sums) or reject (re-arm the detector only) an alarm.

        Label: "contact" if the force now exceeds the mean force of the segment just closed
        (free space has f̄ ≈ 0), else "separation" (the detector's own label is the fallback).
        Accepted only if physically possible: contacts and separations alternate, a contact
        needs |f_k| > ``contact_force`` and a separation a closed segment with
        |f̄| > ``contact_force``. A rejected alarm (a model change within one contact state, or
        noise in free space) keeps the sums and restarts the detector's reference model.
        """
        g = self._g
        y_now = self._z[self.m :]
        f_mean = g[0, self.m :] / g[0, 0] if g[0, 0] > 0.0 else None
        if f_mean is not None:
            event = CONTACT if float(y_now @ y_now) > float(f_mean @ f_mean) else SEPARATION
        kind = "contact" if event == CONTACT else "separation"
        cf2 = self.contact_force**2
        if event == CONTACT:
            ok = float(y_now @ y_now) > cf2
        else:
            ok = f_mean is not None and float(f_mean @ f_mean) > cf2
        if not ok or (self.events and self.events[-1].kind == kind):
            if event == CONTACT and not (self.events and self.events[-1].kind == kind):
                # the model changed but the force is still weak (a soft, slow touchdown):
                # accept the contact if the force exceeds contact_force within the arming time
                self._pending_until = self._k + self.detector_config.arm_samples + 1
            self._detector.reset()
            return NO_EVENT
        return self._accept(event, y_now)

    def _force_test(self, y: np.ndarray) -> int:
        """Force-level test, complementary to the CUSUM (see the module docstring).

        In contact: a separation when u·y (the compressive force along the contact direction
        u) stays below ``release_force`` for ``release_samples`` samples. Within the bounce
        window after a separation (while the CUSUM is held off or arming): a contact when u·y
        exceeds the re-contact level (above the filter's ringing of the closed contact).
        """
        fn = float(self._u @ y)
        if self._state == CONTACT:
            if fn > self._peak:
                self._peak = fn
            if fn < self.detector_config.release_force:
                self._below += 1
                if self._below >= self._release_samples:
                    return self._accept(SEPARATION, y)
            else:
                self._below = 0
        elif self._k < self._bounce_until:
            if fn < self.detector_config.release_force:
                self._released = True  # the force has vanished since the separation
            elif self._released and fn > self._recontact_force:
                return self._accept(CONTACT, y)
        return NO_EVENT

    def _accept(self, event: int, y: np.ndarray) -> int:
        """Record an event at the current sample, reset the sums, hold off, set the state."""
        self.events.append(
            DetectedEvent(self.time, "contact" if event == CONTACT else "separation")
        )
        self._g[...] = 0.0
        self._segment_samples = 0
        self._holdoff_until = self._k + self._holdoff_samples + 1
        self._fresh_segment = True
        self._detector.reset()
        self._pending_until = -1
        # re-contact is armed once the force has vanished (at once for a force-test release)
        self._released = float(self._u @ y) < self.detector_config.release_force
        self._state = event
        self._below = 0
        if event == CONTACT:
            ny = math.sqrt(float(y @ y))
            self._u = y * (1.0 / ny)  # ny > contact_force >= 0 (checked by the caller)
            self._peak = ny
        else:
            self._bounce_until = self._k + self._bounce_samples + 1
            cfg = self.detector_config
            self._recontact_force = max(
                self.contact_force, cfg.recontact_margin * self._ring * self._peak
            )
        return event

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
