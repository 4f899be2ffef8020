"""``IntentionEstimator``: one facade over the impedance / naive GPs, exact or local sparse online.

Signals (SI units, one row per sample, one column per Cartesian axis, ``dim`` axes): ``x``
handle position (m), ``xdot`` velocity (m/s), ``xddot`` acceleration (m/s²), ``u`` the force
the human applies to the handle (N; positive accelerates the handle along +axis),
``excitation`` a known robot probing force on the handle (N).

What each model sees (docs "admittance leak": under admittance control ``u = M_r ẍ + D_r ẋ``
exactly, so a black box given ẍ predicts the force without learning the human):

=========================== ================================ ====================================
model, theta                covariance inputs                desired trajectory
=========================== ================================ ====================================
impedance, ``"state"``      x, ẋ (θ = [x, ẋ], θ̇ = [ẋ, 0],    x_d(θ), equilibrium prior (eq. 18)
                            θ̈ = 0: the paper's approximation)
impedance, ``"position"``   x, ẋ, ẍ (θ = x, θ̇ = ẋ, θ̈ = ẍ     x_d(x), equilibrium prior
                            through the mass term)
impedance, ``"time"``       x, ẋ, ẍ, t (θ = t; exact only)    x_d(t), constant prior mean
                                                             ``xd_prior`` (default 0 m)
naive                       ξ = [x, ẋ] (never ẍ)             none (``predict_desired`` raises)
=========================== ================================ ====================================

θ = t with a constant prior learns the desired trajectory itself rather than the deviation
e(θ) = x_d − x, so its force prediction follows the test motion when the robot changes;
equilibrium priors and the naive GP learn a state → force map instead.

Coupled impedance: the paper's model is diagonal (one independent model per Cartesian axis); a
real arm's Cartesian impedance ``J⁻ᵀ X J⁻¹`` is not. Given a symmetric (dim, dim) ``mu_k`` (or
an identified one) the per-axis models run along the principal axes of ``mu_k``.

Impedance (``impedance``): ``"given"`` (the ``mu_*`` values, optionally uncertain by
``impedance_rel_std``) or ``"identify"`` (a
:class:`~impenv.estimators.identification.HandImpedanceIdentifier` runs on the same stream with
the known ``excitation``; its running estimate replaces the ``mu_*``, which become its prior).
With ``split_excitation`` (default with ``"identify"``) the GP runs on the slow stream: the
closed-loop response to the excitation is removed from the state and its force added back
through the impedance (:mod:`~impenv.estimators.gp.excited`), so θ, θ̇ and x_d stay on the
intention's time scale while the fast motion keeps the full mass-damping-stiffness model.
With ``"identify"`` a changed estimate rebuilds the model on the kept samples, re-split with
the new impedance. With ``mass_observer`` (default with the split) the hand's mass term is taken
out of the slow force before the GP sees it (``MassTermObserver`` in
:mod:`~impenv.estimators.gp.excited`: ``ũ = u_s − M ë = D ė + K e``, with ``e`` the deviation
the hand's dynamics give for the measured force) and the models run with ``μ_m = 0``: the
state-θ model cannot carry ``M ë`` (it zeroes ``ẍ`` and the jerk in θ̇, θ̈), and near the
hand's natural frequency that term is as large as ``K e``.
Honest x_d bands (:mod:`~impenv.estimators.gp.calibration`, :mod:`~impenv.estimators.gp.posture`).
The local sparse model's x_d variance is the inducing-span posterior rescaled to the prior
without data, its local models combined as a mixture (``desired_variance="projected"``, the
default; ``"fitc"`` keeps the local conditional's data-independent residual, a floor of the
sparse approximation that made the band too wide wherever the impedance model is right,
:mod:`~impenv.estimators.gp.sparse`). With ``calibrate`` (default) the GP's variance is
multiplied by the model-error scale ρ, the long-run variance of its own standardised force
innovations, which covers coloured noise and misfit that leaves force unexplained. Uncertain
impedance then widens it by a stiffness mixture (a scale mixture for ``impedance_rel_std``, the
identifier's full covariance of vech K, i.e. every direction of the matrix, with
``"identify"``); with ``"identify"`` and the identifier's posture model (``posture=True``, as
the wrapper runs it) by the second moment of the x_d error under the identified posture-local
stiffness (``local_stiffness``; :class:`~impenv.estimators.gp.posture.LocalStiffnessBand`:
exact in the offset of K̂(x) from the K in use, the fit's Gaussian spread of K(x) integrated
by a cubature rule), which covers the x_d error of a GP run with the average stiffness on an
arm whose stiffness changes along the path: no force innovation shows that error (the GP's
x_d(θ) absorbs it). A given impedance declares that spread either as a given posture model
(``posture_impedance``, e.g. :meth:`PostureImpedance.fit
<impenv.estimators.identification.PostureImpedance.fit>` of an arm's known K(x) with its
declared relative uncertainty), whose band is exact in the local stiffness for a declared
scale (:class:`~impenv.estimators.gp.calibration.PostureScaleBand`; the
:class:`~impenv.estimators.gp.posture.LocalStiffnessBand` for a model with a general
covariance), or, for one constant matrix, in ``impedance_rel_std``. With the mass observer
(the slow stream) the damping and mass uncertainty is added too: ``−K⁻¹ (ΔD ė + ΔM ë)`` with
the stationary second moments of the deviation's rate and acceleration from the observer's
rows (the same for every query; :func:`~impenv.estimators.gp.calibration.dynamic_variance`),
``ΔD``, ``ΔM`` of the declared scales (given), the identifier's covariance (identified) and a
posture model's local offsets. Calibration is measured on the slow stream with the mass
observer (``benchmarks/intention_coverage.py``, ``benchmarks/intention_identified.py``) for
the local sparse model (θ = state, ``"projected"``) and the exact GPs (θ = state, x, t): the
2σ band covers the truth at about its nominal rate with the identified impedance and its
posture fit, and with a given impedance whose declared spread covers the hand's (a given
posture model on an arm whose impedance changes with posture, ``impedance_rel_std`` on a hand
whose impedance does not). Not covered: one constant given matrix on an arm whose impedance
changes with posture (``impedance_rel_std`` is a scale, not the posture change), a given
impedance declared exact that is not, and the band without the mass observer (it has no
damping and mass term). A declared scale error is one draw per episode and its x_d error is
a deterministic function of the path (it follows the deviation), so within one episode the
errors are not Gaussian: the band's standardised errors can have an RMS of one while it covers
nearly every sample (the nominal rate is over scale errors, not over the samples of one).
Each axis has its own single-output model; axes with identical covariance share one local
sparse GP. ``sparse=True``: :class:`~impenv.estimators.gp.sparse.LocalSparseGP` on a grid of
local models (O(B²) per sample); ``sparse=False``: exact GPs on the ``max_points`` most recent
samples, refitted lazily before the next prediction (O(n³)).

Defaults are sized for the paper's 4 cm paths (standard SE convention ``exp(−Σ (z − z')² /
(2 l²))``): under the equilibrium prior the k_xd variance is ``(force_scale / μ_k)²``
(quasi-statically |x_d − x| ≈ |u| / k), length scales 0.02 m (position) and 0.3 m/s
(velocity); for θ = t variance 1e-2 m² and 0.1 s; force noise 1e-2 N²; no k_îint term (it can
absorb the signal). The local sparse grid is 5 per axis over (−0.15, 0.15) m with 3 positions ×
3 velocities (±0.12 m/s) per axis and local model, weights of length scale half the centre
spacing, models below half the largest weight untouched.

Totality: every public method checks shapes (``ValueError`` before any state changes); stream
samples that are non-finite or beyond :data:`~impenv.estimators.gp.validation.SAMPLE_LIMITS`
are skipped and counted in ``n_skipped``; prediction rows like that give NaN.
"""

from __future__ import annotations

from collections.abc import Sequence
from operator import add, mul, sub
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from impenv.estimators._validation import check_choice, check_int, check_positive
from impenv.estimators.gp.calibration import (
    DynamicBand,
    LongRunVariance,
    PostureScaleBand,
    RateMoments,
    StiffnessMixture,
    doubling_horizons,
)
from impenv.estimators.gp.excited import (
    IMPEDANCE_MODES,
    MIN_OBSERVER_MASS,
    ExcitationHistory,
    ExcitationSplit,
    ImpedanceSource,
    MassTermObserver,
    psd,
)
from impenv.estimators.gp.learning import (
    DEFAULT_HYPERPRIOR_STD,
)
from impenv.estimators.gp.modelset import AxisParameters
from impenv.estimators.gp.posture import LocalStiffnessBand
from impenv.estimators.gp.sparse import (
    DESIRED_VARIANCES,
    LocalSparseGP,
    columns_to_inputs,
    make_local_grid,
)
from impenv.estimators.gp.stream import MAX_RESPLIT_SAMPLES, RESPLIT_MARGIN, StreamMixin
from impenv.estimators.gp.validation import hyperprior, impedance_matrix, principal_axes
from impenv.estimators.identification import PostureImpedance, vech_indices

__all__ = ["MODELS", "THETAS", "AxisParameters", "IntentionEstimator", "principal_axes"]

MODELS = ("impedance", "naive")
THETAS = ("state", "position", "time")
_DEFAULT_XD = {  # (variance m² (None: from force_scale), length scales: m / m/s / s)
    "state": (None, (0.02, 0.3)),
    "position": (None, (0.02,)),
    "time": (1e-2, (0.1,)),
}
#: largest sparse grid (L · B², local models × inducing inputs²) built at construction
MAX_SPARSE_SIZE = 2_000_000
#: period (s) of the slow-stream rows the GP absorbs by default (``gp_every=None``)
GP_PERIOD = 0.01


class IntentionEstimator(StreamMixin):
    """Online estimate of the human's interaction force and desired trajectory.

    Args:
        dim: number of Cartesian axes.
        model: ``"impedance"`` (Medina et al. eqs. 9-18, equilibrium prior) or ``"naive"``
            (GP(0, SE) on [x, ẋ]).
        theta: ``"state"`` (θ = [x, ẋ], default, the paper's local sparse setting),
            ``"position"`` (θ = x) or ``"time"`` (θ = t, exact GP only; pass ``t``).
        sparse: local sparse online GP (default) or exact GP.
        mu_m, mu_d, mu_k: human mass (kg), damping (Ns/m), stiffness (N/m); a scalar, one value
            per axis, or a symmetric (dim, dim) matrix. With a non-diagonal ``mu_k`` each model
            runs along one principal axis of ``mu_k`` (rows of :attr:`rotation`); ``mu_d`` and
            ``mu_m`` enter as their diagonals in that frame (exact for D ∝ K). With
            ``impedance="identify"`` they are the identifier's prior.
        impedance: ``"given"`` or ``"identify"`` (see the module docstring).
        impedance_rel_std: ``"given"``: relative standard deviation (>= 0) of the given
            impedance (one scale error each for M, D and K), carried into the x_d variance;
            0 = exact (the paper's model).
        split_excitation: run the GP on the slow stream (excitation response removed); default
            True with ``"identify"``, False with ``"given"``. Needs every sample at period
            ``dt`` in order (``update``/``update_batch``/``fit``) and ``xddot``.
        dt: sample period (s) of the split and the identifier.
        robot_mass, robot_damping: the handle's admittance M_r (kg), D_r (Ns/m), scalar or per
            axis, for the split.
        gp_every: with ``split_excitation``: the GP absorbs every ``gp_every``-th sample (the
            split and the identifier see all); None: the slow stream at
            :data:`GP_PERIOD` (``round(GP_PERIOD / dt)``, at least 1). The intention lives
            below the excitation band (θ length scales of 0.1 s and more), so the GP needs no
            more rows than the agent rate gives; every 1 kHz row costs ten times the update
            time for the same x_d (``benchmarks/intention_identified.py --gp-every 1``).
        mass_observer: with ``split_excitation`` (default True there): remove the hand's mass
            term from the slow force and run the models with ``μ_m = 0`` (module docstring);
            the models' ``mu_m`` then reads 0, :attr:`impedance_matrices` keeps the M in use.
        identifier_kwargs: extra arguments of ``HandImpedanceIdentifier`` (e.g. ``band``).
        posture_impedance: ``"given"``: a given posture model of M, D, K with its declared
            uncertainty (:class:`~impenv.estimators.identification.PostureImpedance`, e.g.
            ``PostureImpedance.fit``); with ``local_stiffness`` its band (stiffness, and with
            the mass observer damping and mass) replaces that of ``impedance_rel_std``.
            ``mu_*`` stay the matrices the models run with (e.g. the model's average over the
            path).
        local_stiffness: widen the x_d band by how far the posture-local stiffness K(x) at the
            query position may be from the K in use (:mod:`~impenv.estimators.gp.posture`):
            the identified one (``"identify"`` with the identifier's ``posture=True``) or
            ``posture_impedance``.
        rebuild_tolerance: ``"identify"``: relative change of the identified M, D or K after
            which the model is rebuilt on the kept samples (at most once per ``check_time``).
        check_time: ``"identify"``: seconds of samples between reads of the identifier.
        calibrate: impedance model: multiply the x_d posterior variance by the model-error
            scale ρ learned from the GP's own standardised force innovations
            (:attr:`model_error_scale`, :mod:`~impenv.estimators.gp.calibration`); False: the
            GP's variance as the model states it.
        calibration_blocks: longest batch-means block (GP samples, >= 1) of ρ; blocks of 1, 2,
            4, … up to it are used.
        xd_prior: ``"equilibrium"`` (eq. 18, μ_xd = x) or a constant μ_xd (m); ``None``: the
            equilibrium for state/position, 0 m for time.
        xd_variance: k_xd signal variance (m²); ``None``: ``(force_scale / μ_k)²`` per axis under
            the equilibrium prior, 1e-2 for θ = t.
        force_scale: typical interaction force (N) that sets the default ``xd_variance``.
        xd_length_scale: k_xd length scales (standard convention): (position m, velocity m/s)
            for state, (position m,) for position, (time s,) for time; ``None``: the defaults.
        noise_variance: force noise σ_τ² (N²).
        residual_variance: variance of k_îint (N², SE with ``naive_length_scale``); 0 = absent.
        naive_variance, naive_length_scale: initial naive SE hyperparameters (N²; m, m/s).
        n_centres: local models per axis (grid over ``workspace``, m).
        n_position, n_velocity: inducing grid per local model, per axis (B = n_position^dim ·
            n_velocity^dim); velocities over ``velocity_range`` (m/s). The sparse grid must
            satisfy L · B² <= ``MAX_SPARSE_SIZE`` (L = n_centres^dim).
        weight_lengthscale: λ_w of the local weights (m); default half the centre spacing.
        threshold: relative weight below which a local model is not touched.
        forgetting: KRLS-T forgetting factor λ in (0, 1] (1 = none).
        desired_variance: sparse x_d variance: ``"projected"`` (the inducing-span posterior,
            without the local conditional's data-independent residual) or ``"fitc"`` (with it;
            :mod:`~impenv.estimators.gp.sparse`).
        max_points: exact GP: most recent samples kept; ``"identify"``: samples kept for
            rebuilding the model.
        optimize_points, n_restarts, seed, hyperprior_std: ``fit(optimize=True)``: samples
            (evenly spaced) used, random restarts, their seed, and the log-normal hyperprior std
            (natural-log units) on μ_m, μ_d, μ_k and the k_xd length scales centred at the given
            values (MAP-II; ``None``: pure ML). The likelihood sees μ·σ_xd only, so it cannot
            fix the absolute impedance; identification (``"identify"``) does.

    Attributes:
        rotation: (dim, dim) orthogonal, rows = the model axes; ``mu_m``, ``mu_d``, ``mu_k``
            hold the per-model-axis values in use.
        n_samples: samples accepted; n_skipped: samples skipped (non-finite or beyond
            ``SAMPLE_LIMITS``); n_fit_failed: axes whose last ``fit(optimize=True)`` failed
            (they keep their hyperparameters); n_rebuilds: model rebuilds (``"identify"``).
        valid: True once at least one sample was accepted.
    """

    def __init__(
        self,
        dim: int = 2,
        model: str = "impedance",
        theta: str = "state",
        sparse: bool = True,
        mu_m: float | Sequence[float] | np.ndarray = 3.0,
        mu_d: float | Sequence[float] | np.ndarray = 15.0,
        mu_k: float | Sequence[float] | np.ndarray = 300.0,
        impedance: str = "given",
        impedance_rel_std: float = 0.0,
        split_excitation: bool | None = None,
        dt: float = 1e-3,
        robot_mass: float | Sequence[float] = 2.0,
        robot_damping: float | Sequence[float] = 6.0,
        gp_every: int | None = None,
        mass_observer: bool | None = None,
        identifier_kwargs: dict[str, Any] | None = None,
        posture_impedance: PostureImpedance | None = None,
        local_stiffness: bool = True,
        rebuild_tolerance: float = 0.1,
        check_time: float = 0.5,
        calibrate: bool = True,
        calibration_blocks: int = 32,
        xd_prior: str | float | None = None,
        xd_variance: float | None = None,
        force_scale: float = 0.8,
        xd_length_scale: Sequence[float] | None = None,
        noise_variance: float = 1e-2,
        residual_variance: float = 0.0,
        naive_variance: float = 1.0,
        naive_length_scale: tuple[float, float] = (0.02, 0.1),
        n_centres: int = 5,
        workspace: tuple[float, float] = (-0.15, 0.15),
        n_position: int = 3,
        n_velocity: int = 3,
        velocity_range: tuple[float, float] = (-0.12, 0.12),
        weight_lengthscale: float | None = None,
        threshold: float = 0.5,
        forgetting: float = 1.0,
        desired_variance: str = "projected",
        max_points: int = 2000,
        optimize_points: int = 200,
        n_restarts: int = 0,
        seed: int = 0,
        hyperprior_std: float | dict[str, float] | None = DEFAULT_HYPERPRIOR_STD,
    ) -> None:
        if isinstance(dim, bool) or not (isinstance(dim, int | np.integer) and dim >= 1):
            raise ValueError(f"dim must be a positive integer, got {dim!r}")
        if model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}, got {model!r}")
        if theta not in THETAS:
            raise ValueError(f"theta must be one of {THETAS}, got {theta!r}")
        if impedance not in IMPEDANCE_MODES:
            raise ValueError(f"impedance must be one of {IMPEDANCE_MODES}, got {impedance!r}")
        self.dim, self.model, self.theta, self.sparse = int(dim), model, theta, bool(sparse)
        self.impedance = impedance
        d = self.dim
        prior = tuple(
            impedance_matrix(n, v, d) for n, v in (("mu_m", mu_m), ("mu_d", mu_d), ("mu_k", mu_k))
        )
        rel = float(impedance_rel_std) if np.isscalar(impedance_rel_std) else np.nan
        if not (np.isfinite(rel) and rel >= 0):
            raise ValueError(f"impedance_rel_std must be a finite value >= 0, got {rel!r}")
        if theta == "time" and self.sparse and model == "impedance":
            raise ValueError("theta='time' needs sparse=False (the inducing grid is in x, ẋ)")
        split = impedance == "identify" if split_excitation is None else bool(split_excitation)
        if split and model != "impedance":
            raise ValueError("split_excitation and impedance='identify' need model='impedance'")
        self.split_excitation = split
        self.dt = check_positive("dt", dt)
        if gp_every is None:
            gp_every = max(1, round(GP_PERIOD / self.dt)) if split else 1
        self.gp_every = check_int("gp_every", gp_every, 1)
        rm, rd = (np.broadcast_to(np.asarray(v, float), (d,)) for v in (robot_mass, robot_damping))
        if not (np.all(np.isfinite(rm) & (rm > 0)) and np.all(np.isfinite(rd) & (rd >= 0))):
            raise ValueError("robot_mass must be > 0 and robot_damping >= 0 (finite, per axis)")
        self.rebuild_tolerance = check_positive("rebuild_tolerance", rebuild_tolerance)
        self._check_every = max(1, round(check_positive("check_time", check_time) / self.dt))
        self._source = ImpedanceSource(
            impedance, prior, rel, d, self.dt, identifier_kwargs, self.rebuild_tolerance
        )
        self._split = ExcitationSplit(d, self.dt, rm, rd) if split else None
        observer = split if mass_observer is None else bool(mass_observer)
        if observer and not split:
            raise ValueError("mass_observer needs split_excitation (the slow stream)")
        self.mass_observer = observer
        self._observer = MassTermObserver(d) if observer else None
        self._rates = RateMoments(d) if observer else None
        self._dyn: tuple[tuple, DynamicBand] | None = None
        self.calibrate = bool(calibrate) and model == "impedance"
        blocks = check_int("calibration_blocks", calibration_blocks, 1)
        self._cal = LongRunVariance(d, doubling_horizons(blocks)) if self.calibrate else None
        dvar, dls = _DEFAULT_XD[theta]
        if xd_prior is None:
            xd_prior = 0.0 if theta == "time" else "equilibrium"
        if not (xd_prior == "equilibrium" or (np.isscalar(xd_prior) and np.isfinite(xd_prior))):
            raise ValueError(f"xd_prior must be 'equilibrium' or a finite float, got {xd_prior!r}")
        self.xd_prior = xd_prior if xd_prior == "equilibrium" else float(xd_prior)
        self.force_scale = check_positive("force_scale", force_scale)
        self._xd_variance = (
            None if xd_variance is None else check_positive("xd_variance", xd_variance)
        )
        self._default_xd_variance = dvar
        ls = dls if xd_length_scale is None else tuple(xd_length_scale)
        if len(ls) != len(dls):
            raise ValueError(f"xd_length_scale for theta={theta!r} has {len(dls)} entries")
        self.xd_length_scale = tuple(check_positive("xd_length_scale", v) for v in ls)
        self.noise_variance = check_positive("noise_variance", noise_variance)
        self.residual_variance = float(residual_variance)
        if not (np.isfinite(self.residual_variance) and self.residual_variance >= 0):
            raise ValueError(f"residual_variance must be >= 0, got {residual_variance!r}")
        self.naive_variance = check_positive("naive_variance", naive_variance)
        self.naive_length_scale = tuple(
            check_positive("naive_length_scale", v) for v in naive_length_scale
        )
        if len(self.naive_length_scale) != 2:
            raise ValueError("naive_length_scale is (position m, velocity m/s)")
        lo, hi = (float(v) for v in workspace)
        vlo, vhi = (float(v) for v in velocity_range)
        if not lo < hi:
            raise ValueError(f"workspace must be (low, high) with low < high, got {workspace!r}")
        if not vlo < vhi:
            raise ValueError(f"velocity_range must be (low, high), low < high: {velocity_range!r}")
        nc = check_int("n_centres", n_centres, 1)
        npos = check_int("n_position", n_position, 1)
        nvel = check_int("n_velocity", n_velocity, 1)
        size = nc**d * (npos**d * nvel**d) ** 2
        if self.sparse and size > MAX_SPARSE_SIZE:
            raise ValueError(
                f"the sparse grid for dim={d} has L·B² = {size:.3g} > {MAX_SPARSE_SIZE:.3g} "
                "(n_centres^dim local models, (n_position·n_velocity)^dim inducing inputs "
                "each): reduce n_centres, n_position or n_velocity, or use sparse=False"
            )
        self._grid = None
        if self.sparse:
            self._grid = make_local_grid(
                (nc,) * d, ((lo, hi),) * d, (npos,) * d, (nvel,) * d, ((vlo, vhi),) * d
            )
        self.weight_lengthscale = (
            0.5 * (hi - lo) / nc
            if weight_lengthscale is None
            else check_positive("weight_lengthscale", weight_lengthscale)
        )
        if not 0 <= threshold <= 1:
            raise ValueError(f"threshold must be in [0, 1], got {threshold!r}")
        if not 0 < forgetting <= 1:
            raise ValueError(f"forgetting must be in (0, 1], got {forgetting!r}")
        self.threshold, self.forgetting = float(threshold), float(forgetting)
        self.desired_variance = check_choice(
            "desired_variance", desired_variance, DESIRED_VARIANCES
        )
        if not isinstance(local_stiffness, bool):
            raise ValueError(f"local_stiffness must be True or False, got {local_stiffness!r}")
        self.local_stiffness = local_stiffness
        self.posture_impedance = _check_posture(posture_impedance, d, impedance)
        self._posture: tuple[Any, np.ndarray, LocalStiffnessBand | PostureScaleBand] | None = None
        self.max_points = check_int("max_points", max_points, 1)
        self.optimize_points = check_int("optimize_points", optimize_points, 2)
        self.n_restarts = check_int("n_restarts", n_restarts, 0)
        self.seed = int(seed)
        self.hyperprior_std = hyperprior(hyperprior_std)
        self.uses_acceleration = model == "impedance" and theta != "state"
        self.uses_time = model == "impedance" and theta == "time"
        self._ncols = (3 if self.uses_acceleration else 2) * d + int(self.uses_time)
        self._to_inputs = self._time_inputs if self.uses_time else columns_to_inputs(d)
        self._ehist = None  # the excitation kept for re-splitting after a rebuild
        if split and impedance == "identify":
            cap = self.max_points * self.gp_every + round(RESPLIT_MARGIN / self.dt)
            self._ehist = ExcitationHistory(min(cap, MAX_RESPLIT_SAMPLES), d)
        self._set_impedance(*prior)
        self.reset()

    # ------------------------------------------------------------------ construction
    def _set_impedance(self, mass: np.ndarray, damping: np.ndarray, stiffness: np.ndarray) -> None:
        """Model axes, per-axis μ's and models for (dim, dim) matrices (kg, Ns/m, N/m)."""
        self.rotation = principal_axes(stiffness)
        self.rotated = not np.array_equal(self.rotation, np.eye(self.dim))
        self._rotation_columns = self.rotation.T.tolist()  # one-row paths (_desired_one)
        self._rotation_squares = (self.rotation**2).T.tolist()
        R = self.rotation
        self.mu_m, self.mu_d, self.mu_k = (
            np.diag(R @ m @ R.T).copy() for m in (mass, damping, stiffness)
        )
        if np.any(np.concatenate([self.mu_m, self.mu_d, self.mu_k]) < 0):
            raise ValueError("mu_m, mu_d, mu_k must be >= 0 along the principal axes of mu_k")
        if self._xd_variance is not None:
            self.xd_variance = np.full(self.dim, self._xd_variance)
        elif self._default_xd_variance is not None:
            self.xd_variance = np.full(self.dim, self._default_xd_variance)
        else:
            if np.any(self.mu_k <= 0):
                raise ValueError("mu_k must be > 0 unless xd_variance is given")
            self.xd_variance = (self.force_scale / self.mu_k) ** 2
        if self._split is not None:
            self._split.set_impedance(mass, damping, stiffness)
        if self._observer is not None:  # the models carry no mass term: the observer removes it
            self._observer.set_impedance(mass, damping, stiffness, self.gp_every * self.dt)
            minv = np.linalg.inv(psd(mass, MIN_OBSERVER_MASS))
            self._rates.set_impedance(minv, damping, stiffness, self.gp_every * self.dt)
            self.mu_m = np.zeros(self.dim)
        self._matrices = (mass, damping, stiffness)
        self._s2 = self._source.stiffness_rel_var(self.rotation)
        self._mixture: StiffnessMixture | None = None  # built when a query needs it
        self._mixture_of = self._source.deferred_mixture()
        self._set_models(self._default_models())

    def reset(self) -> None:
        """Forget all data (hyperparameters kept; an identified impedance returns to its prior)."""
        if self._source.mode == "identify" and self._source.valid:
            self._source.reset()
            self._set_impedance(*self._source.matrices)
        self._source.reset()
        self._set.reset()
        if self._cal is not None:
            self._cal.reset()
        self._rho = None
        if self._split is not None:
            self._split.reset()
        if self._observer is not None:
            self._observer.reset()
            self._rates.reset()
        if self._ehist is not None:
            self._ehist.reset()
        self._hist = (
            np.empty((0, self._ncols)),
            np.empty((0, self.dim)),
            np.empty((0, 3, self.dim)),
            np.empty(0, dtype=np.int64),
        )
        self._calls = 0
        self._last: tuple[np.ndarray, ...] | None = None
        self._last_split: tuple[int, np.ndarray] | None = None  # its sample index and x_f
        self.n_samples = self.n_skipped = self.n_fit_failed = self.n_rebuilds = 0

    def update(
        self,
        x: ArrayLike,
        xdot: ArrayLike,
        xddot: ArrayLike | None,
        u: ArrayLike,
        t: float | None = None,
        excitation: ArrayLike | None = None,
    ) -> bool:
        """Absorb one sample: ``x`` m, ``xdot`` m/s, ``xddot`` m/s² (needed with θ = x or t and
        with ``split_excitation``), ``u`` N, ``excitation`` N (the known robot probing force;
        zeros if None), each (dim,); ``t`` s (needed with θ = t).

        Returns False (counted in ``n_skipped``) for a non-finite or absurd sample.
        """
        X, V, A, U, E, T = self._signals(x, xdot, xddot, u, t, excitation, one=True)
        return self._stream(X, V, A, U, E, T) == 1

    def update_batch(
        self,
        x: ArrayLike,
        xdot: ArrayLike,
        xddot: ArrayLike | None,
        u: ArrayLike,
        t: ArrayLike | None = None,
        excitation: ArrayLike | None = None,
    ) -> int:
        """Absorb (n, dim) samples in order, as ``update`` per row; returns how many were
        accepted (the sparse GP's batch update equals its per-row one to rounding)."""
        X, V, A, U, E, T = self._signals(x, xdot, xddot, u, t, excitation, one=False)
        return self._stream(X, V, A, U, E, T)

    def fit(
        self,
        x: ArrayLike,
        xdot: ArrayLike,
        xddot: ArrayLike | None,
        u: ArrayLike,
        optimize: bool = False,
        t: ArrayLike | None = None,
        excitation: ArrayLike | None = None,
    ) -> IntentionEstimator:
        """Forget previous data and absorb a batch (n, dim) of samples in order.

        With ``optimize=True`` (``impedance="given"`` only: with ``"identify"`` the impedance
        comes from the excitation) the hyperparameters are first learned by the log marginal
        likelihood on ``optimize_points`` evenly spaced accepted samples: the naive SE per axis,
        or μ_m, μ_d, μ_k, the k_xd length scales and the noise (the k_xd variance stays fixed:
        the likelihood depends on μ·σ_xd only) with the log-normal hyperpriors of
        ``hyperprior_std`` (MAP-II); an axis whose fit fails keeps its hyperparameters and is
        counted in ``n_fit_failed``. Skipped samples are counted in ``n_skipped``.
        """
        if optimize and self.impedance == "identify":
            raise ValueError(
                "fit(optimize=True) learns priors for impedance='given'; with "
                "impedance='identify' the impedance is identified from the excitation"
            )
        if optimize and self._observer is not None:
            raise ValueError(
                "fit(optimize=True) learns mu_m, which the mass observer removes; pass "
                "mass_observer=False to learn priors on the slow stream"
            )
        X, V, A, U, E, T = self._signals(x, xdot, xddot, u, t, excitation, one=False)
        self.reset()
        if optimize and X.shape[0] >= 2:
            self._learn(X, V, A, U, E, T)
        self._stream(X, V, A, U, E, T)
        return self

    def predict_force(
        self,
        x: ArrayLike,
        xdot: ArrayLike,
        xddot: ArrayLike | None = None,
        include_noise: bool = False,
        t: ArrayLike | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Posterior of u_int at (n, dim) states: mean (n, dim) N, variance (n, dim) N².

        ``xddot`` is used only by the impedance model with θ = x or t, ``t`` (n,) s only with
        θ = t. With ``include_noise`` the variance is that of a measured force. With
        ``split_excitation`` the states are slow states and the force is the slow part u_s
        (without the mass term with ``mass_observer``).
        Rows with non-finite or absurd inputs give NaN.
        """
        Z, ok, _ = self._query(x, xdot, xddot, t)
        mean = np.full((Z.shape[0], self.dim), np.nan)
        var = mean.copy()
        if ok.any():
            mean[ok], var[ok] = self._set.predict(Z[ok], False, self.n_samples)
            if include_noise:
                var[ok] += self._set.noise_variances()
        return self._to_cartesian(mean, var)

    def predict_desired(
        self, x: ArrayLike, xdot: ArrayLike, t: ArrayLike | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Posterior of the desired position x_d at (n, dim) states: mean (n, dim) m, var m².

        Only for the impedance model; ``t`` (n,) s for θ = t. The variance includes the
        impedance uncertainty (``impedance_rel_var``). With ``split_excitation`` the states are
        slow states (``last_state``). Rows with non-finite or absurd inputs give NaN.
        """
        if not self.has_intention:
            raise ValueError("model='naive' has no desired trajectory; use model='impedance'")
        Z, ok, _ = self._query(x, xdot, None, t)
        if Z.shape[0] == 1 and ok[0]:
            return self._desired_one(Z)
        every = bool(ok.all())  # the usual case: no masking
        if not every and not ok.any():
            mean = np.full((Z.shape[0], self.dim), np.nan)
            return self._to_cartesian(mean, mean.copy())
        Zk = Z if every else Z[ok]
        m, v = self._set.predict(Zk, True, self.n_samples)
        if self._cal is not None:
            v = v * self.model_error_scale
        band = self._posture_band()
        if band is None and self._stiffness_mixture().moments is None:
            mean_c, var_c = self._to_cartesian(m, v)
        else:  # the impedance uncertainty acts on the Cartesian covariance and deviation
            R = self.rotation  # model frame -> Cartesian (rows of R are the model axes)
            cov = (R.T[None] * v[:, None, :]) @ R
            dev = (m - Zk[:, : self.dim]) @ R
            mean_c = m @ R
            if band is not None:
                var_c = band.variance(Zk[:, : self.dim] @ R, dev, cov)
            else:
                var_c = self._mixture.variance(cov, dev)
        dynamic = self._dynamic_variance(Zk[:, : self.dim] @ self.rotation)
        if dynamic is not None:
            var_c = var_c + dynamic
        if every:
            return mean_c, var_c
        mean = np.full((Z.shape[0], self.dim), np.nan)
        var = mean.copy()
        mean[ok], var[ok] = mean_c, var_c
        return mean, var

    def _desired_one(self, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`predict_desired` of one valid model-frame row ``Z`` (1, ncols): the same
        formulas on floats (the rotation and the Cartesian covariance ``Rᵀ diag(v) R``), the
        bands' one-row paths."""
        m, v = self._set.predict(Z, True, self.n_samples)
        ml, vl, zl = m[0].tolist(), v[0].tolist(), Z[0, : self.dim].tolist()
        if self._cal is not None:
            vl = list(map(mul, vl, self.model_error_scale.tolist()))
        if self.rotated:  # vector @ R: the columns of R
            cols = self._rotation_columns
            mean = [sum(map(mul, ml, c)) for c in cols]
            xc = [sum(map(mul, zl, c)) for c in cols]
        else:
            mean, xc = ml, zl
        band = self._posture_band()
        if band is None and self._stiffness_mixture().moments is None:
            var = [sum(map(mul, vl, c2)) for c2 in self._rotation_squares] if self.rotated else vl
        else:
            dev = list(map(sub, mean, xc))
            if self.rotated:
                cols = self._rotation_columns
                vc = [list(map(mul, vl, c)) for c in cols]
                cov = [[sum(map(mul, a, c)) for c in cols] for a in vc]
            else:
                cov = [[w if i == j else 0.0 for j in range(self.dim)] for i, w in enumerate(vl)]
            if band is not None:
                var = band.variance_one(xc, dev, cov)
            else:
                var = self._mixture.variance(np.array([cov]), np.array([dev]))[0].tolist()
        dynamic = self._dynamic_variance(xc)
        if dynamic is not None:
            var = list(map(add, var, dynamic))
        return np.array([mean]), np.array([var])

    @property
    def sparse_groups(self) -> list[tuple[np.ndarray, LocalSparseGP]]:
        """(model axes, local sparse GP) of every group of model axes that share one sparse
        GP (their covariance is the same); empty for exact GPs."""
        return [(g.axes.copy(), g.sparse) for g in self._set.groups if g.sparse is not None]

    @property
    def model_error_estimator(self) -> LongRunVariance | None:
        """The batch-means estimator behind :attr:`model_error_scale` (``calibrate``), else
        None: its ``horizons`` and ``prior_blocks``."""
        return self._cal

    def _posture_band(self) -> LocalStiffnessBand | PostureScaleBand | None:
        """The local-stiffness band of the current valid identification with a posture fit
        (``local_stiffness``) or of the given ``posture_impedance``, else None; rebuilt when
        the posture model or the K in use changes."""
        model = self._local_model()
        if model is None:
            return None
        k = self._matrices[2]
        kept = self._posture
        if kept is None or kept[0] is not model or kept[1] is not k:
            declared = model is self.posture_impedance and model.rel_std is not None
            band = PostureScaleBand(k, model) if declared else LocalStiffnessBand(k, model)
            kept = self._posture = (model, k, band)
        return kept[2]

    def _stiffness_mixture(self) -> StiffnessMixture:
        """The stiffness mixture of the impedance in use, built at the first query after the
        impedance or its estimate changed."""
        if self._mixture is None:
            self._mixture = self._mixture_of()
        return self._mixture

    def _local_model(self) -> PostureImpedance | None:
        """The posture model of the local matrices (``local_stiffness``): the given
        ``posture_impedance`` or the valid identification's fit, else None."""
        if not self.local_stiffness:
            return None
        if self.posture_impedance is not None:
            return self.posture_impedance
        est = self._source.estimate if self._source.valid else None
        return None if est is None or not est.valid else est.posture

    def _dynamic_variance(self, x: np.ndarray | list[float]) -> np.ndarray | list[float] | None:
        """x_d variance (n or 1, dim) m² from damping and mass uncertainty at Cartesian
        positions ``x`` (n, dim) m, or (dim,) floats at one position ``x`` (dim,) floats
        (:class:`~impenv.estimators.gp.calibration.DynamicBand` with the stream's rate
        moments), or None: no mass observer, no rows yet, or a given impedance declared
        exact."""
        rates = self._rates
        if rates is None:
            return None
        if self._source.mode == "given" and not self._source.rel_std:
            if self.posture_impedance is None:
                return None
        rate, accel = rates.moments()
        if rates.count == 0:
            return None
        band = self._dynamic_band()
        if band.count != rates.count:
            band.update(rate, accel, rates.count)
        return band.variance(x) if isinstance(x, np.ndarray) else band.variance_one(x)

    def _dynamic_band(self) -> DynamicBand:
        """The damping and mass band of the impedance in use, rebuilt when it changes. Given:
        the declared scales (and a posture model's local offsets), times E[c²] of the
        stiffness scale; identified: the identifier's D and M covariance (and its posture
        fit's offsets)."""
        model = self._local_model()
        est = self._source.estimate
        kept = self._dyn
        if kept is not None:
            m0, mats0, est0 = kept[0]
            if m0 is model and mats0 is self._matrices and est0 is est:
                return kept[1]
        key = (model, self._matrices, est)
        mass, damping, stiffness = self._matrices
        q = self.dim * (self.dim + 1) // 2
        if model is not None:
            declared = model.rel_std
            factor = 1.0 if declared is None else float(np.exp(declared[2] ** 2))
            band = DynamicBand(posture=model, damping=damping, mass=mass, factor=factor)
        elif self._source.mode == "given":
            s2 = self._source.rel_std**2
            vd, vm = (
                np.array([a[i, j] for i, j in vech_indices(self.dim)]) for a in (damping, mass)
            )
            band = DynamicBand(
                compliance=np.linalg.inv(stiffness), damping_cov=s2 * np.outer(vd, vd),
                mass_cov=s2 * np.outer(vm, vm), factor=float(np.exp(s2)),
            )  # fmt: skip
        else:
            cov = (est or self._source.identifier.estimate()).covariance
            band = DynamicBand(
                compliance=np.linalg.inv(stiffness), damping_cov=cov[q : 2 * q, q : 2 * q],
                mass_cov=cov[:q, :q],
            )  # fmt: skip
        self._dyn = (key, band)
        return band

    def _slow_force(self, U: np.ndarray, F: np.ndarray) -> np.ndarray:
        """The GP's force for slow rows (consecutive GP rows, in stream order): u_s, and with
        the mass observer ``u_s − M ë`` (it filters, so every slow row passes here once, and a
        rebuild refills the kept rows through it from rest)."""
        if U.shape[0] == 0:
            return np.empty((0, self.dim))
        us = super()._slow_force(U, F)
        if self._observer is None:
            return us
        massless = self._observer.run(us)
        self._rates.add(us, massless)
        return massless


def _check_posture(
    model: PostureImpedance | None, dim: int, impedance: str
) -> PostureImpedance | None:
    """``posture_impedance`` checked: None, or with ``impedance="given"`` a
    :class:`PostureImpedance` of ``dim`` axes with finite parameters and covariance."""
    if model is None:
        return None
    if impedance != "given":
        raise ValueError("posture_impedance is for impedance='given' (identify fits its own)")
    if not isinstance(model, PostureImpedance):
        raise ValueError(f"posture_impedance must be a PostureImpedance, got {type(model)!r}")
    q = dim * (dim + 1) // 2
    groups = 1 + dim + (q if model.quadratic else 0)
    size = groups * 3 * q
    shapes = (model.center.shape, model.theta.shape, model.covariance.shape)
    if shapes != ((dim,), (groups, 3 * q), (size, size)):
        raise ValueError(
            f"posture_impedance must have center ({dim},), theta ({groups}, {3 * q}) and "
            f"covariance ({size}, {size}) for dim={dim}, got {shapes}"
        )
    arrays = (model.center, model.theta, model.covariance, np.array([model.scale]))
    if not all(np.all(np.isfinite(a)) for a in arrays) or not model.scale > 0:
        raise ValueError("posture_impedance must have finite parameters and a scale > 0 m")
    return model
