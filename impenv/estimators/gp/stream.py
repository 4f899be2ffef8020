"""The sample pipeline of :class:`~impenv.estimators.gp.IntentionEstimator` (a mixin).

Screening (:data:`~impenv.estimators.gp.validation.SAMPLE_LIMITS`) → excitation-response split
and identifier (:mod:`~impenv.estimators.gp.excited`) → GP rows in the model frame (the
principal axes of the stiffness in use) → model rebuilds when the identified impedance
changes; plus the frames, input validation and state properties the public methods share.
"""

from __future__ import annotations

from operator import le
from typing import Any

import numpy as np

from impenv.estimators._validation import as_batch, as_vector
from impenv.estimators.gp.inputs import GPInputs
from impenv.estimators.gp.kernels import SquaredExponential
from impenv.estimators.gp.learning import fit_impedance_hyperparameters, get_impedance_params
from impenv.estimators.gp.modelset import AxisParameters, ModelSet, impedance_models
from impenv.estimators.gp.naive import NaiveModel
from impenv.estimators.gp.validation import SAMPLE_LIMITS, rows_within_limits

__all__ = ["MAX_RESPLIT_SAMPLES", "RESPLIT_MARGIN", "RHO_REFRESH", "RowLog", "StreamMixin"]

#: innovations after which the model-error scale ρ is re-read (it changes slowly)
RHO_REFRESH = 16
#: s of excitation re-run before the oldest kept row when re-splitting (the closed-loop
#: response to earlier excitation has decayed by then)
RESPLIT_MARGIN = 2.0
#: most excitation samples stored for re-splitting (bounds the memory)
MAX_RESPLIT_SAMPLES = 200_000


_F64 = np.dtype(np.float64)


def _is_row(value: Any, dim: int) -> bool:
    """Whether ``value`` is already one native float64 sample of shape (dim,) (no
    conversion; another byte order takes the converting path)."""
    return type(value) is np.ndarray and value.dtype is _F64 and value.shape == (dim,)


class RowLog:
    """The latest ``capacity`` rows of aligned arrays (same row count), appended in order.

    Amortised O(rows appended): rows go into spare room at the end of the buffers, which are
    compacted (or grown, up to ``2 · capacity`` rows) only when full. :meth:`arrays` returns
    views of the kept rows, valid until the next :meth:`append`.
    """

    def __init__(self, arrays: tuple[np.ndarray, ...], capacity: int) -> None:
        self.capacity = max(1, int(capacity))
        self._bufs = [np.array(a[-self.capacity :]) for a in arrays]
        self._lo, self._hi = 0, self._bufs[0].shape[0]

    def arrays(self) -> tuple[np.ndarray, ...]:
        """The kept rows, oldest first (views)."""
        return tuple(b[self._lo : self._hi] for b in self._bufs)

    def append(self, *rows: np.ndarray) -> None:
        """Add rows (k, ...) to every array, in the arrays' order."""
        k, m = rows[0].shape[0], self.capacity
        if k >= m:
            self._bufs = [np.array(r[-m:]) for r in rows]
            self._lo, self._hi = 0, m
            return
        if self._hi + k > self._bufs[0].shape[0]:
            keep = min(self._hi - self._lo, m - k)
            size = min(2 * m, max(64, 2 * (keep + k)))
            new = []
            for b in self._bufs:
                nb = np.empty((size, *b.shape[1:]), dtype=b.dtype)
                nb[:keep] = b[self._hi - keep : self._hi]
                new.append(nb)
            self._bufs, self._lo, self._hi = new, 0, keep
        for b, r in zip(self._bufs, rows, strict=True):
            b[self._hi : self._hi + k] = r
        self._hi += k
        self._lo = max(self._lo, self._hi - m)

    def __getstate__(self) -> dict[str, Any]:
        return {"capacity": self.capacity, "arrays": tuple(a.copy() for a in self.arrays())}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(state["arrays"], state["capacity"])


class StreamMixin:
    """Pipeline and state of the estimator; the attributes are set by its constructor."""

    @property
    def _hist(self) -> tuple[np.ndarray, ...]:
        """Rows kept for rebuilds (``"identify"``): model rows Z (n, ncols) in the Cartesian
        frame, forces (n, dim), excitation responses (n, 3, dim), sample indices (n,); the
        latest ``max_points`` (:class:`RowLog` views)."""
        return self._hist_log.arrays()

    @_hist.setter
    def _hist(self, value: tuple[np.ndarray, ...]) -> None:
        self._hist_log = RowLog(value, self.max_points)

    def _default_models(self) -> list:
        d = self.dim
        nls = np.concatenate(
            [np.full(d, self.naive_length_scale[0]), np.full(d, self.naive_length_scale[1])]
        )
        if self.model == "naive":
            kernel = SquaredExponential(self.naive_variance, nls, length_scale_bounds=(1e-3, 1e2))
            return [NaiveModel(d, kernel, self.noise_variance) for _ in range(d)]
        ls = self.xd_length_scale
        ls = (
            np.concatenate([np.full(d, ls[0]), np.full(d, ls[1])])
            if len(ls) == 2
            else (np.full(d, ls[0]) if self.theta == "position" else np.array([ls[0]]))
        )
        xd_prior = (
            [self.xd_prior] * d
            if self.xd_prior == "equilibrium"
            else list(self.rotation @ np.full(d, self.xd_prior))
        )
        k_hat = SquaredExponential(self.residual_variance, nls) if self.residual_variance else None
        mus = (self.mu_m, self.mu_d, self.mu_k)
        return impedance_models(
            d, self.theta, mus, self.xd_variance, ls, xd_prior, k_hat, self.noise_variance
        )

    def _set_models(self, models: list) -> None:
        """Use ``models`` (one per model axis) with fresh, empty GPs."""
        self.models = models
        kw = {
            "weight_lengthscale": self.weight_lengthscale,
            "threshold": self.threshold,
            "forgetting": self.forgetting,
            "desired_variance": self.desired_variance,
        }
        self._set = ModelSet(
            models, self._grid, self._to_inputs, self._ncols, self.uses_acceleration, kw,
            self.max_points, record_innovations=self._cal is not None,
        )  # fmt: skip
        if self._cal is not None:
            self._cal.reset()
        self._rho: np.ndarray | None = None

    # ------------------------------------------------------------------ state
    @property
    def valid(self) -> bool:
        """Whether any sample has been accepted (predictions are the prior before that)."""
        return self.n_samples > 0

    @property
    def has_intention(self) -> bool:
        """Whether the model has a desired trajectory (the impedance model)."""
        return self.model == "impedance"

    @property
    def impedance_matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M, D, K) (dim, dim) in use: kg, Ns/m, N/m (given, or the identified estimate)."""
        return tuple(m.copy() for m in self._matrices)  # type: ignore[return-value]

    @property
    def impedance_estimate(self):
        """The identifier's latest :class:`HandImpedance` (``"identify"``), else None."""
        return self._source.estimate

    @property
    def identifier(self):
        """The :class:`~impenv.estimators.identification.HandImpedanceIdentifier` fed the
        stream (``"identify"``; its settings, e.g. ``band`` and ``period``), else None."""
        self._flush_identifier()
        return self._source.identifier

    @property
    def model_error_scale(self) -> np.ndarray:
        """ρ (dim,) per model axis: the long-run variance of the GP's standardised force
        innovations (1 under the model; ones without ``calibrate``), the factor on the x_d
        posterior variance (:mod:`~impenv.estimators.gp.calibration`)."""
        if self._cal is None:
            return np.ones(self.dim)
        if self._rho is None or self._set.pending_innovations() >= RHO_REFRESH:
            z, replace = self._set.innovations()
            if replace:
                self._cal.reset()
            self._cal.add(z)
            self._rho = self._cal.ratio()
        return self._rho.copy()

    @property
    def impedance_rel_var(self) -> np.ndarray:
        """Relative variance s² of the stiffness along each model axis (in the x_d variance)."""
        return self._s2.copy()

    @property
    def last_state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, float] | None:
        """(x, ẋ, ẍ, t) of the latest accepted sample as the GP sees it (with
        ``split_excitation`` the slow state, excitation response removed), or None: the state
        at which to evaluate ``predict_*`` for the current intention."""
        if self._last is None:
            return None
        x, v, a, t = self._last
        return x.copy(), v.copy(), a.copy(), t

    def parameters(self) -> list[AxisParameters]:
        """Current hyperparameters, one entry per model axis."""
        return self._set.parameters()

    # ------------------------------------------------------------------ inputs
    def _time_inputs(self, z: np.ndarray) -> GPInputs:
        d = self.dim
        return GPInputs(z[:, :d], z[:, d : 2 * d], z[:, 2 * d : 3 * d], t=z[:, 3 * d])

    def _to_model(self, a: np.ndarray) -> np.ndarray:
        """Cartesian rows (n, dim) -> model-axis rows (the principal axes of ``mu_k``)."""
        return a @ self.rotation.T if self.rotated else a

    def _rows_to_model(self, Z: np.ndarray) -> np.ndarray:
        """Cartesian rows [x, ẋ(, ẍ)(, t)] -> model frame (t unchanged)."""
        if not self.rotated:
            return Z
        d = self.dim
        nb = (self._ncols - int(self.uses_time)) // d
        if Z.shape[0] == 1 and not self.uses_time:  # one product for a single row's blocks
            return (Z[0].reshape(nb, d) @ self.rotation.T).reshape(1, -1)
        if Z.shape[0] == 1:
            out = Z.copy()
            out[0, : nb * d] = (Z[0, : nb * d].reshape(nb, d) @ self.rotation.T).ravel()
            return out
        out = Z.copy()
        for j in range(nb):
            out[:, j * d : (j + 1) * d] = Z[:, j * d : (j + 1) * d] @ self.rotation.T
        return out

    def _to_cartesian(self, mean: np.ndarray, var: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Model-axis (mean, var) rows -> Cartesian; the model axes are independent."""
        if not self.rotated:
            return mean, var
        return mean @ self.rotation, var @ self.rotation**2

    def _signals(
        self, x: Any, xdot: Any, xddot: Any, u: Any, t: Any, excitation: Any, one: bool
    ) -> tuple[np.ndarray, ...]:
        """Validated (n, dim) X, V, A, U, E and (n,) T; ``ValueError`` on a bad shape."""
        d = self.dim
        if (
            one and t is None and _is_row(x, d) and _is_row(xdot, d) and _is_row(u, d)
            and (xddot is None or _is_row(xddot, d))
            and (excitation is None or _is_row(excitation, d))
        ):  # fmt: skip
            return self._signals_one(x, xdot, xddot, u, excitation)
        X = (
            as_vector("x", x, d, allow_row=True)[None]
            if one
            else as_batch("x", x, d, allow_single=True)
        )
        n = X.shape[0]

        def rows(name: str, value: Any) -> np.ndarray:
            return (
                as_vector(name, value, d, allow_row=True)[None]
                if one
                else as_batch(name, value, d, n, allow_single=True)
            )

        V = rows("xdot", xdot)
        need_a = self.uses_acceleration or self.split_excitation
        if xddot is None and need_a:
            raise ValueError(f"xddot is required for theta={self.theta!r} / split_excitation")
        A = np.zeros_like(X) if xddot is None else rows("xddot", xddot)
        U = rows("u", u)
        E = np.zeros_like(X) if excitation is None else rows("excitation", excitation)
        if t is None and (self.uses_time or self.split_excitation):
            T = self._calls * self.dt + np.arange(n) * self.dt
            if self.uses_time:
                raise ValueError("theta='time' needs the sample times t (s)")
        else:
            T = np.zeros(n) if t is None else as_batch("t", t, None, n, allow_single=True)
        return X, V, A, U, E, T

    def _signals_one(self, x, xdot, xddot, u, excitation) -> tuple[np.ndarray, ...]:
        """:meth:`_signals` of one sample given as float64 (dim,) rows and no ``t``."""
        if xddot is None and (self.uses_acceleration or self.split_excitation):
            raise ValueError(f"xddot is required for theta={self.theta!r} / split_excitation")
        if self.uses_time:
            raise ValueError("theta='time' needs the sample times t (s)")
        X = x[None]
        A = np.zeros_like(X) if xddot is None else xddot[None]
        E = np.zeros_like(X) if excitation is None else excitation[None]
        T = np.array([self._calls * self.dt]) if self.split_excitation else np.zeros(1)
        return X, xdot[None], A, u[None], E, T

    def _cartesian_rows(self, X, V, A, T) -> np.ndarray:
        cols = (
            [X, V]
            + ([A] if self.uses_acceleration else [])
            + ([T[:, None]] if self.uses_time else [])
        )
        return np.concatenate(cols, axis=1)

    # ------------------------------------------------------------------ stream
    def _stream(self, X, V, A, U, E, T) -> int:
        """Absorb validated samples in order; returns how many were accepted."""
        if X.shape[0] == 1:
            return self._stream_one(X, V, A, U, E, T)
        ok = rows_within_limits({"x": X, "xdot": V, "xddot": A, "u": U, "t": T})
        if not self.split_excitation:  # the GP alone: every accepted sample
            self._absorb_rows(X[ok], V[ok], A[ok], U[ok], T[ok], None)
            self._count(ok, X, V, A, T)
            return int(ok.sum())
        E = np.where(rows_within_limits({"excitation": E})[:, None], E, 0.0)
        self._flush_identifier()
        n, start = X.shape[0], 0
        while start < n:  # chunks end where the identifier is read (same as per sample)
            end = min(n, start + self._check_every - self._calls % self._check_every)
            sl = slice(start, end)
            F = self._split.run(E[sl])
            if self._ehist is not None:
                self._ehist.append(E[sl])
            if self._source.identifier is not None:
                idf = self._source.identifier
                if end - start == 1:
                    idf.update(X[start], V[start], A[start], U[start], E[start])
                else:
                    idf.update_batch(X[sl], V[sl], A[sl], U[sl], E[sl])
            pos = self._calls + np.arange(end - start)
            take = ok[sl] & (pos % self.gp_every == 0)
            Xs, Vs, As = X[sl] - F[:, 0], V[sl] - F[:, 1], A[sl] - F[:, 2]
            rows = (Xs[take], Vs[take], As[take], U[sl][take], T[sl][take], F[take], pos[take])
            self._absorb_rows(*rows)
            self._count(ok[sl], Xs, Vs, As, T[sl], F, pos)
            if self._calls % self._check_every == 0 and self._source.refresh():
                self._rebuild()
            elif self._calls % self._check_every == 0:
                self._s2 = self._source.stiffness_rel_var(self.rotation)
                self._mixture, self._mixture_of = None, self._source.deferred_mixture()
            start = end
        return int(ok.sum())

    def _limits_row(self) -> np.ndarray:
        """:data:`SAMPLE_LIMITS` of one sample's row [x, ẋ, ẍ, u, t, excitation]."""
        lim = self.__dict__.get("_sample_limits")
        if lim is None:
            names = ("x", "xdot", "xddot", "u")
            lim = np.repeat([SAMPLE_LIMITS[k] for k in names], self.dim)
            lim = np.concatenate(
                [lim, [SAMPLE_LIMITS["t"]], np.full(self.dim, SAMPLE_LIMITS["excitation"])]
            )
            self._sample_limits = lim
        return lim

    def _limits_list(self) -> list[float]:
        """:meth:`_limits_row` as floats (a NaN entry compares False, as with arrays)."""
        lim = self.__dict__.get("_sample_limits_list")
        if lim is None:
            lim = self._sample_limits_list = self._limits_row().tolist()
        return lim

    def _one_within_limits(self, X, V, A, U, T) -> bool:
        """``rows_within_limits`` of one sample ((1, dim) each, T (1,)), in one comparison."""
        row = np.concatenate((X[0], V[0], A[0], U[0], T))
        return bool((np.abs(row) <= self._limits_row()[: row.size]).all())

    def _stream_one(self, X, V, A, U, E, T) -> int:
        """:meth:`_stream` for one sample (X, V, A, U, E (1, dim), T (1,)): the same steps
        without the chunk bookkeeping, on one row [x, ẋ, ẍ, u, t, excitation] screened in
        one comparison."""
        d = self.dim
        row = np.concatenate((X[0], V[0], A[0], U[0], T, E[0]))
        good = list(map(le, map(abs, row.tolist()), self._limits_list()))  # same length
        ok = all(good[: 4 * d + 1])
        if not self.split_excitation:
            if ok:
                self._absorb_rows(X, V, A, U, T, None)
            self._count_one(ok, X, V, A, T)
            return int(ok)
        if not all(good[4 * d + 1 :]):
            row[4 * d + 1 :] = 0.0
        e = row[4 * d + 1 :]
        F = self._split.run_one(e)
        if self._ehist is not None:
            self._ehist.append_one(e)
        if self._source.identifier is not None:
            self._defer_identifier(row)
        pos = self._calls
        slow = (row[: 3 * d] - F.reshape(-1))[None]  # [x_s, ẋ_s, ẍ_s]
        Xs, Vs, As = slow[:, :d], slow[:, d : 2 * d], slow[:, 2 * d :]
        if ok and pos % self.gp_every == 0:
            Z = slow if self.uses_acceleration else slow[:, : 2 * d]
            if self.uses_time:
                Z = np.concatenate((Z, T[:, None]), axis=1)
            self._absorb_one(Z, U, F, pos)
        self._count_one(ok, Xs, Vs, As, T, F, pos)
        if self._calls % self._check_every == 0:
            self._flush_identifier()
            if self._source.refresh():
                self._rebuild()
            else:
                self._s2 = self._source.stiffness_rel_var(self.rotation)
                self._mixture, self._mixture_of = None, self._source.deferred_mixture()
        return int(ok)

    def _absorb_one(self, Z: np.ndarray, U: np.ndarray, F: np.ndarray, pos: int) -> None:
        """:meth:`_absorb_rows` of one slow row ``Z`` (1, ncols), its force
        ``U`` (1, dim), excitation response ``F`` (1, 3, dim) and sample index ``pos``."""
        if self._source.identifier is not None:  # kept for rebuilds
            self._hist_log.append(Z, U, F, np.array([pos]))
        self._set.absorb(self._rows_to_model(Z), self._to_model(self._slow_force(U, F)))

    def _defer_identifier(self, row: np.ndarray) -> None:
        """Hold one sample's row [x, ẋ, ẍ, u, t, excitation] for the identifier until it is
        next read (``check_time``, or the :attr:`identifier` property), then feed the held
        samples in one ``update_batch`` (equal to per-sample updates to rounding). A hold that
        does not end at the current sample is from before a reset and is dropped."""
        held = self.__dict__.get("_idf_held")
        if held is None or held[0].shape != (self._check_every, row.size):
            held = self._idf_held = [np.empty((self._check_every, row.size)), 0, 0]
        buf, start, n = held
        if start + n != self._calls or n == buf.shape[0]:
            self._flush_identifier()
            start, n = self._calls, 0
        buf[n] = row
        held[1:] = start, n + 1

    def _flush_identifier(self) -> None:
        """Feed the held samples (:meth:`_defer_identifier`) to the identifier."""
        held = self.__dict__.get("_idf_held")
        if held is None or held[2] == 0:
            return
        buf, start, n = held
        held[2] = 0
        if start + n == self._calls and self._source.identifier is not None:
            d = self.dim
            x, v, a, u = (buf[:n, j * d : (j + 1) * d] for j in (0, 1, 2, 3))
            self._source.identifier.update_batch(x, v, a, u, buf[:n, 4 * d + 1 :])

    def _count_one(self, ok: bool, X, V, A, T, F=None, pos: int = 0) -> None:
        """:meth:`_count` of one sample (``F`` (1, 3, dim) and its index ``pos`` if split)."""
        self._calls += 1
        if not ok:
            self.n_skipped += 1
            return
        self.n_samples += 1
        if F is None:
            self._last = (X[0].copy(), V[0].copy(), A[0].copy(), float(T[0]))
            self._last_split = None
        else:  # split: the slow state and the response are this sample's own arrays
            self._last = (X[0], V[0], A[0], float(T[0]))
            self._last_split = (int(pos), F[0])

    def _count(self, ok, X, V, A, T, F=None, P=None) -> None:
        """Count the samples; the latest accepted one is the state for predictions (with its
        excitation response ``F`` and sample index ``P`` when split)."""
        self._calls += ok.shape[0]
        self.n_samples += int(ok.sum())
        self.n_skipped += int(ok.shape[0] - ok.sum())
        good = np.flatnonzero(ok)
        if good.size:
            k = good[-1]
            self._last = (X[k].copy(), V[k].copy(), A[k].copy(), float(T[k]))
            self._last_split = None if F is None else (int(P[k]), F[k].copy())

    def _slow_force(self, U: np.ndarray, F: np.ndarray) -> np.ndarray:
        """u_s = u + M ẍ_f + D ẋ_f + K x_f with the matrices in use (N): one product of the
        rows [x_f, ẋ_f, ẍ_f] with the stacked [Kᵀ; Dᵀ; Mᵀ]."""
        held = self.__dict__.get("_stacked_impedance")
        if held is None or held[0] is not self._matrices:
            M, D, K = self._matrices
            held = self._stacked_impedance = (self._matrices, np.vstack([K.T, D.T, M.T]))
        return U + F.reshape(F.shape[0], -1) @ held[1]

    def _absorb_rows(self, X, V, A, U, T, F, P=None) -> None:
        """GP rows from slow states; ``F`` the excitation responses removed (None: no split),
        ``P`` the rows' sample indices (kept with them for rebuilds when identifying)."""
        Z = self._cartesian_rows(X, V, A, T)
        if F is not None:
            if self._source.identifier is not None:  # kept for rebuilds
                self._hist_log.append(Z, U, F, P)
            U = self._slow_force(U, F)
        self._set.absorb(self._rows_to_model(Z), self._to_model(U))

    def _rebuild(self) -> None:
        """Adopt the identifier's matrices: new models, refilled with the kept samples, whose
        slow states are re-split with the new impedance (:meth:`_resplit`)."""
        self._set_impedance(*self._source.matrices)
        self.n_rebuilds += 1
        self._resplit()
        hz, hu, hf, _ = self._hist
        if hz.shape[0]:
            U = self._slow_force(hu, hf)
            self._set.absorb(self._rows_to_model(hz), self._to_model(U))

    def _resplit(self) -> None:
        """Recompute the excitation response with the impedance now in use over the stored
        excitation (from rest, :data:`RESPLIT_MARGIN` s before the oldest kept row, or from
        the stream's start), and move the kept rows' slow states onto it; rows older than
        the stored excitation allows keep theirs. The split continues from the new run."""
        hz, hu, hf, hp = self._hist
        hist = self._ehist
        if hist is None or hist.count == 0:
            return
        margin = round(RESPLIT_MARGIN / self.dt)
        lo = max(hist.first, int(hp[0]) - margin) if hp.size else hist.first
        F = self._split.restart(hist.since(lo))
        if self._last_split is not None and self._last_split[0] >= lo:  # the latest state too
            pos, old = self._last_split
            new = F[pos - lo]
            x, v, a, t = self._last
            self._last = (x + old[0] - new[0], v + old[1] - new[1], a + old[2] - new[2], t)
            self._last_split = (pos, new)
        if not hp.size:
            return
        redo = (hp >= lo + margin) | (lo == 0)
        new = F[hp[redo] - lo]
        shift = hf[redo] - new  # old response - new response, added to the slow state
        d = self.dim
        hz = hz.copy()
        for j in range(3 if self.uses_acceleration else 2):
            hz[redo, j * d : (j + 1) * d] += shift[:, j]
        hf = hf.copy()
        hf[redo] = new
        self._hist = (hz, hu, hf, hp)

    def _learn(self, X, V, A, U, E, T) -> None:
        ok = rows_within_limits({"x": X, "xdot": V, "xddot": A, "u": U, "t": T})
        if self._split is not None:  # learn on the slow stream
            F = self._split.run(np.where(rows_within_limits({"excitation": E})[:, None], E, 0.0))
            self._split.reset()
            X, V, A, U = X - F[:, 0], V - F[:, 1], A - F[:, 2], self._slow_force(U, F)
        Z = self._rows_to_model(self._cartesian_rows(X, V, A, T))[ok]
        Um = self._to_model(U)[ok]
        if Z.shape[0] < 2:
            return
        idx = np.linspace(0, Z.shape[0] - 1, min(self.optimize_points, Z.shape[0]))
        idx = np.unique(idx.round().astype(int))
        inputs = self._to_inputs(Z[idx])
        rng = np.random.default_rng(self.seed)
        centres = self._default_models()  # hyperprior centres: the constructor's values
        failed = 0
        for i, m in enumerate(self.models):
            try:
                if isinstance(m, NaiveModel):
                    m.fit_hyperparameters(
                        inputs, Um[idx, i], n_restarts=self.n_restarts, random_state=rng,
                        max_points=self.optimize_points,
                    )  # fmt: skip
                else:
                    fit_impedance_hyperparameters(
                        m, inputs, Um[idx, i], n_restarts=self.n_restarts, random_state=rng,
                        max_points=self.optimize_points, log_prior_std=self.hyperprior_std,
                        log_prior_mean=get_impedance_params(centres[i]),
                    )  # fmt: skip
            except (ValueError, np.linalg.LinAlgError):
                failed += 1  # uninformative data: keep this axis' current hyperparameters
        self._set_models(self.models)
        self.n_fit_failed = failed

    # ------------------------------------------------------------------ prediction
    def _query_one(self, x: np.ndarray, xdot: np.ndarray) -> tuple[np.ndarray, ...]:
        """:meth:`_query` of one state (x, ẋ float64 (dim,); ẍ and t zero): the same rows."""
        if self.uses_time:
            raise ValueError("theta='time' needs the sample times t (s)")
        d = self.dim
        row = np.concatenate((x, xdot))  # ẍ, u and t are zero: within their limits
        lim = self._limits_list()  # x, ẋ first
        ok = np.array([all(map(le, map(abs, row.tolist()), lim))])  # x, ẋ: the first limits
        if self.uses_acceleration:
            row = np.concatenate((row, np.zeros(d)))
        return self._rows_to_model(row[None]), ok, x[None]

    def _query(self, x, xdot, xddot, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Validated model-frame rows, their finite/in-limits mask and Cartesian x (n, dim)."""
        d = self.dim
        if xddot is None and t is None and _is_row(x, d) and _is_row(xdot, d):
            return self._query_one(x, xdot)
        X = as_batch("x", x, d, allow_single=True)
        n = X.shape[0]
        V = as_batch("xdot", xdot, d, n, allow_single=True)
        A = np.zeros_like(X) if xddot is None else as_batch("xddot", xddot, d, n, allow_single=True)
        if self.uses_time and t is None:
            raise ValueError("theta='time' needs the sample times t (s)")
        T = np.zeros(n) if t is None else as_batch("t", t, None, n, allow_single=True)
        if n == 1:  # u is not screened: zero
            ok = np.array([self._one_within_limits(X, V, A, np.zeros_like(X), T)])
        else:
            ok = rows_within_limits({"x": X, "xdot": V, "xddot": A, "t": T})
        return self._rows_to_model(self._cartesian_rows(X, V, A, T)), ok, X
