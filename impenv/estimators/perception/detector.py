"""Online contact/separation (discontinuity) detector for impedance perception.

The paper resets its sums at discontinuities found by a method we do not have (its ref. [13]).
This detector is designed here and uses the data alone:

1. A recursive least-squares (RLS) copy of the impedance regression y_k = Θᵀ x_k (same
   regressor as the weighted sums, but a slower forgetting: the weights halve after
   ``halving_distance`` of travel or ``halving_time``, so the reference model does not track
   a change of slope within the detection delay) gives, before each sample is used, the
   a-priori residual e_k = y_k − Θ̂ᵀ_{k-1} x_k and its variance factor r_k = 1 + x_kᵀ P_{k-1} x_k.
2. The normalised residual z_k = Σ_i e_{k,i}² / (σ̂_i² r_k d) is ≈ 1 on average while the
   linear impedance model holds; σ̂_i² is a forgetting average of e²/r (each sample's
   contribution clipped at ``clip`` σ̂², so an event does not inflate it), floored at
   ``noise_floor``.
3. A one-sided CUSUM g_k = max(0, g_{k-1} + z_k − ``drift``) accumulates evidence for a change
   of the model; an alarm is raised when g_k > ``threshold``. The drift and threshold are set
   high because the low-pass filtered noise makes consecutive residuals correlated.
4. The detector is armed only after ``arm_samples`` samples of the current segment (the
   a-priori residual of an unfitted model is meaningless). The caller resets it after an
   alarm and holds it off while the filtered impact transient passes.

5. A complementary force-level test (:class:`ContactStateMachine`, which also accepts or
   rejects the CUSUM alarms and holds the contact state): with u the unit compressive
   direction of the current contact (the force at the contact alarm, then the segment's mean
   force every 16 samples), a contact ends when u·f stays below ``release_force`` for
   ``release_samples`` samples (a soft lift-off where the force fades out; also a rigid
   bounce, whose filtered impulse returns to zero within the hold-off). During the bounce
   window after a separation (hold-off plus arming, when the CUSUM is blind), once u·f has
   fallen below ``release_force``, a re-contact is reported when u·f exceeds
   max(contact_force, ``recontact_margin`` · ring · peak), ring being the sensor filter's ring
   ratio and peak the largest u·f of the closed contact, so the filter's ringing is never
   taken for a contact. A CUSUM contact alarm rejected because the force was still below
   contact_force is confirmed if the force exceeds it within ``arm_samples`` samples (slow,
   soft touchdowns).

An alarm is labelled "contact" when the measured force is larger than the predicted one
(|y| > |ŷ|) and "separation" otherwise. No np.linalg call: the inverse is propagated with
Sherman-Morrison rank-one updates (re-symmetrised every 16 samples, re-initialised if round-off
ever makes it indefinite); its trace is capped (no forgetting once trace P exceeds
``p_cap``) so an unexcited direction cannot wind up over long motionless periods.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg.blas import dger as _dger

from impenv.estimators._validation import (
    check_int,
    check_nonnegative,
    check_positive,
    check_range,
)

NO_EVENT = 0
CONTACT = 1
SEPARATION = -1
# The RLS forgetting factor is floored at 2^-_MAX_DETECTOR_DECAY per sample: P grows by 1/λ
# between the trace checks (every 16 samples), so λ -> 0 (a jump of the probe) cannot
# overflow it or divide by zero.
_MAX_DETECTOR_DECAY = 1.0


@dataclass(frozen=True)
class DetectedEvent:
    """A discontinuity found by the detector: time (s since reset) and kind."""

    time: float
    kind: str  # "contact" or "separation"


@dataclass(frozen=True)
class DetectorConfig:
    """Detector tuning (dimensionless unless stated).

    Attributes:
        halving_distance: travel (m) after which the RLS weights halve; halving_time: s.
        drift: CUSUM drift ν subtracted per sample from z_k (mean of z_k is ≈ 1 under no change).
        threshold: CUSUM alarm level h.
        arm_samples: samples of the current segment before the test is armed.
        p_initial: initial P = p_initial · I of the RLS (regressors are scaled to O(1)).
        p_cap: trace of P above which forgetting is suspended (anti wind-up).
        variance_forgetting: per-sample forgetting of the residual variance average.
        clip: cap of one sample's contribution to σ̂², in units of the current σ̂².
        release_force: N; a contact ends (force test) when the compressive force along the
            contact direction stays below this level for ``release_samples`` samples.
        release_samples: persistence of the release condition (samples).
        recontact_margin: a re-contact within the bounce window needs the compressive force
            above ``recontact_margin`` × (filter ring ratio) × (peak force of the closed
            contact), and above the estimator's ``contact_force``.
    """

    halving_distance: float = 1e-2
    halving_time: float = 1.0
    drift: float = 6.0
    threshold: float = 60.0
    arm_samples: int = 15
    p_initial: float = 1e3
    p_cap: float = 1e6
    variance_forgetting: float = 0.99
    clip: float = 9.0
    release_force: float = 0.02
    release_samples: int = 5
    recontact_margin: float = 2.0

    def __post_init__(self) -> None:
        """Validate every field (ValueError naming it and its allowed range)."""
        for name in ("halving_distance", "halving_time", "threshold", "p_initial", "p_cap"):
            check_positive(f"DetectorConfig.{name}", getattr(self, name))
        check_positive("DetectorConfig.clip", self.clip)
        for name in ("drift", "release_force", "recontact_margin"):
            check_nonnegative(f"DetectorConfig.{name}", getattr(self, name))
        check_range(
            "DetectorConfig.variance_forgetting", self.variance_forgetting, 0.0, 1.0, low_open=True
        )
        for name in ("arm_samples", "release_samples"):
            check_int(f"DetectorConfig.{name}", getattr(self, name), 1, 100_000)


def change_basis(block: np.ndarray, m: int, c_inv: np.ndarray) -> None:
    """In place on an RLS block [P, Θ̂] (m × (m + d)): the model for regressors x' = C x,
    Θ ← C⁻ᵀ Θ, P ← C⁻ᵀ P C⁻¹ (re-symmetrised), given C⁻¹ (m × m)."""
    p = c_inv.T @ block[:, :m] @ c_inv
    th = c_inv.T @ block[:, m:]
    block[:, :m] = 0.5 * (p + p.T)
    block[:, m:] = th


class DiscontinuityDetector:
    """RLS-residual CUSUM test (see module docstring) for ``m`` regressors and ``d`` outputs."""

    def __init__(self, m: int, d: int, noise_floor: float, config: DetectorConfig) -> None:
        self.m = m
        self.d = d
        self.noise_floor = float(noise_floor)
        self.config = config
        self.reset()

    def reset(self) -> None:
        """Forget the model: start a new segment."""
        cfg = self.config
        m = self.m
        # [P | Θ] in one Fortran-ordered block: one mat-vec gives xᵀP and ŷ = Θᵀx, and BLAS
        # dger updates both in place.
        self._block = np.zeros((m, m + self.d), order="F")
        self._block[:, :m] = np.eye(m) * cfg.p_initial
        self.var = [max(self.noise_floor, 1e-300)] * self.d
        self.cusum = 0.0
        self.statistic = 0.0
        self.samples = 0
        self.skipped = 0
        self._capped = False

    @property
    def p(self) -> np.ndarray:
        """P, the RLS inverse of the (regularised) weighted R (m × m), a view."""
        return self._block[:, : self.m]

    @property
    def theta(self) -> np.ndarray:
        """Θ̂ of the RLS model (m × d), a view."""
        return self._block[:, self.m :]

    def change_basis(self, c: np.ndarray, c_inv: np.ndarray) -> None:
        """Re-express the model for regressors x' = C x: Θ ← C⁻ᵀ Θ, P ← C⁻ᵀ P C⁻¹ (m × m)."""
        m = self.m
        if np.shape(c) != (m, m) or np.shape(c_inv) != (m, m):
            raise ValueError(f"c and c_inv must have shape ({m}, {m})")
        change_basis(self._block, m, c_inv)

    def step(self, x: np.ndarray, y: np.ndarray, lam: float) -> int:
        """Test sample (x (m,), y (d,)) against the model, then absorb it with forgetting
        ``lam`` (clipped to [2^-1, 1]); return CONTACT/SEPARATION/0.

        Wrong shapes raise ValueError; a sample whose residual is not finite is skipped and
        counted in ``skipped`` (the model is unchanged)."""
        cfg = self.config
        m = self.m
        if x.shape != (m,) or y.shape != (self.d,):
            raise ValueError(
                f"x must have shape ({m},) and y ({self.d},), got {x.shape}, {y.shape}"
            )
        block = self._block
        out = x @ block  # [xᵀP, ŷᵀ]
        px = out[:m]
        yhat = out[m:]
        e = y - yhat
        r = float(x @ px)
        if not math.isfinite(r + float(e @ e)):
            self.skipped += 1
            return NO_EVENT
        if not r >= 0.0:  # P lost positive definiteness to round-off: re-initialise P only
            block[:, :m] = np.eye(m) * cfg.p_initial
            px = cfg.p_initial * x
            r = float(x @ px)
        rr = 1.0 + r
        self.samples += 1
        n = self.samples
        event = NO_EVENT
        var = self.var
        e2 = [v * v for v in e.tolist()]
        if n > cfg.arm_samples:
            z = sum(a / b for a, b in zip(e2, var, strict=False)) / (rr * self.d)
            self.statistic = z
            g = self.cusum + z - cfg.drift
            self.cusum = g if g > 0.0 else 0.0
            if self.cusum > cfg.threshold:
                event = CONTACT if float(y @ y) > float(yhat @ yhat) else SEPARATION
            # forgetting average of e²/r, one sample's contribution capped at clip·σ̂²
            cv = cfg.variance_forgetting
            cap = cfg.clip * rr
            floor = self.noise_floor
            self.var = [
                max(cv * v + (1.0 - cv) * min(a, cap * v) / rr, floor)
                for a, v in zip(e2, var, strict=False)
            ]
        else:  # cumulative mean while arming
            cv = 1.0 - 1.0 / n
            floor = self.noise_floor
            self.var = [
                max(cv * v + (1.0 - cv) * a / rr, floor) for a, v in zip(e2, var, strict=False)
            ]
        # RLS update with forgetting lam (suspended while trace P is capped; checked every
        # 16 samples so that an unexcited direction cannot wind up)
        if (n & 15) == 0:
            pm = block[:, :m]
            pm += pm.T
            pm *= 0.5
            self._capped = bool(pm.trace() > cfg.p_cap)
        if self._capped or not lam <= 1.0:  # (also NaN)
            lam = 1.0
        elif lam < 0.5**_MAX_DETECTOR_DECAY:
            lam = 0.5**_MAX_DETECTOR_DECAY
        inv = 1.0 / (lam + r)
        _dger(inv, px, np.concatenate((-px, e)), a=block, overwrite_a=1)
        if lam != 1.0:
            block[:, :m] *= 1.0 / lam
        return event


class ContactStateMachine:
    """Contact state, hold-off, force-level test and acceptance of the CUSUM alarms.

    Sample indices ``k`` count every sensor slot since reset (event time k·``dt``); ``y`` is the
    smoothed force (f_k + 2 f_k-1 + f_k-2)/4 (N, on the environment). The caller resets its
    sums whenever a method returns CONTACT or SEPARATION (an accepted event).

    Args:
        config: detector tuning (its force-test fields).
        dt: sample period (s).
        contact_force: N; a contact needs |y| above it, a separation a closed segment whose mean
            force exceeds it.
        holdoff_samples: samples after an event during which nothing is accumulated.
        ring: ring ratio of the sensor filter's impulse response (0 without a filter).
        cusum: the residual test, reset whenever an alarm is accepted or rejected.
    """

    def __init__(
        self,
        config: DetectorConfig,
        dt: float,
        contact_force: float,
        holdoff_samples: int,
        ring: float,
        cusum: DiscontinuityDetector,
    ) -> None:
        self.config = config
        self.dt = float(dt)
        self.contact_force = float(contact_force)
        self.holdoff_samples = int(holdoff_samples)
        self.ring = float(ring)
        self.cusum = cusum
        self._bounce_samples = self.holdoff_samples + int(config.arm_samples)
        self.reset()

    def reset(self) -> None:
        """No events; state NO_EVENT until the first event."""
        self.events: list[DetectedEvent] = []
        self.state = NO_EVENT
        self._u = np.zeros(self.cusum.d)  # unit compressive direction of the current contact
        self._peak = 0.0  # largest u·y in the current contact
        self._below = 0  # consecutive samples with u·y below release_force
        self._bounce_until = -1
        self._released = False
        self._pending_until = -1  # a weak contact alarm awaits force confirmation until then
        self._recontact_force = math.inf
        self._holdoff_until = -1
        self.cusum.reset()

    def holding_off(self, k: int) -> bool:
        """True while sample ``k`` falls in the hold-off after an accepted event."""
        return k < self._holdoff_until

    def follow(self, mean_force: np.ndarray) -> None:
        """In contact: the compressive direction u follows the segment's mean force (N)."""
        if self.state == CONTACT:
            nf = math.sqrt(float(mean_force @ mean_force))
            if nf > 0.0:
                self._u = mean_force * (1.0 / nf)

    def force_test(self, k: int, y: np.ndarray) -> int:
        """Confirm a pending weak contact, then the force-level test (module docstring, 5).

        In contact: a separation when u·y stays below ``release_force`` for
        ``release_samples`` samples. Within the bounce window after a separation: a contact
        when u·y exceeds the re-contact level (above the filter's ringing of the closed
        contact), once the force has vanished."""
        cfg = self.config
        if k < self._pending_until and float(y @ y) > self.contact_force**2:
            return self._accept(k, CONTACT, y)
        if self.state == NO_EVENT:
            return NO_EVENT
        fn = float(self._u @ y)
        if self.state == CONTACT:
            if fn > self._peak:
                self._peak = fn
            if fn < cfg.release_force:
                self._below += 1
                if self._below >= cfg.release_samples:
                    return self._accept(k, SEPARATION, y)
            else:
                self._below = 0
        elif k < self._bounce_until:
            if fn < cfg.release_force:
                self._released = True
            elif self._released and fn > self._recontact_force:
                return self._accept(k, CONTACT, y)
        return NO_EVENT

    def alarm(self, k: int, event: int, y: np.ndarray, mean_force: np.ndarray | None) -> int:
        """Label and accept or reject a CUSUM alarm at sample ``k``.

        Label: "contact" if |y| exceeds the mean force of the segment just closed (free space
        has f̄ ≈ 0), else "separation" (the CUSUM's own label without a segment). Accepted
        only if physically possible: contacts and separations alternate, a contact needs
        |y| > ``contact_force`` and a separation a closed segment with |f̄| > ``contact_force``.
        A rejected alarm keeps the caller's sums and restarts the residual test; a contact
        alarm rejected for a weak force alone is confirmed by :meth:`force_test` if the force
        exceeds ``contact_force`` within ``arm_samples`` samples (a soft, slow touchdown)."""
        yy = float(y @ y)
        if mean_force is not None:
            event = CONTACT if yy > float(mean_force @ mean_force) else SEPARATION
        kind = "contact" if event == CONTACT else "separation"
        cf2 = self.contact_force**2
        if event == CONTACT:
            ok = yy > cf2
        else:
            ok = mean_force is not None and float(mean_force @ mean_force) > cf2
        repeated = bool(self.events) and self.events[-1].kind == kind
        if not ok or repeated:
            if event == CONTACT and not repeated:
                self._pending_until = k + self.config.arm_samples + 1
            self.cusum.reset()
            return NO_EVENT
        return self._accept(k, event, y)

    def _accept(self, k: int, event: int, y: np.ndarray) -> int:
        """Record an event at sample ``k``, hold off, set the state; return the event."""
        cfg = self.config
        self.events.append(
            DetectedEvent(k * self.dt, "contact" if event == CONTACT else "separation")
        )
        self._holdoff_until = k + self.holdoff_samples + 1
        self.cusum.reset()
        self._pending_until = -1
        # re-contact is armed once the force has vanished (at once for a force-test release)
        self._released = float(self._u @ y) < cfg.release_force
        self.state = event
        self._below = 0
        if event == CONTACT:
            ny = math.sqrt(float(y @ y))
            self._u = y * (1.0 / ny)  # ny > contact_force >= 0 (checked before accepting)
            self._peak = ny
        else:
            self._bounce_until = k + self._bounce_samples + 1
            self._recontact_force = max(
                self.contact_force, cfg.recontact_margin * self.ring * self._peak
            )
        return event
