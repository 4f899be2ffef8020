"""The single-row x_d posterior at a new state (``sparse._desired_one``: one weight evaluation and
one kernel geometry for every GP on the grid) against the generic paths: GPs without closed-form
rows (the models' own ``cross_xd``) fed the same data, and the batched (n > 1) query."""

from __future__ import annotations

import numpy as np
import pytest

from impenv.estimators.gp import IntentionEstimator
from impenv.estimators.gp.impedance import ImpedanceModel
from impenv.estimators.gp.sparse import FusedLocalGPs, LocalSparseGP, make_local_grid

_MUS = [
    {"mu_d": 14.0, "mu_k": 260.0},
    {"mu_d": 31.0, "mu_k": 90.0},
]


class _Generic:
    """``z`` rows -> the models' inputs, as ``columns_to_inputs`` but another type: the GP then
    takes its generic path (no closed-form rows)."""

    def __call__(self, z):
        from impenv.estimators.gp.inputs import GPInputs

        return GPInputs(z[:, :2], z[:, 2:4], None)


def _gps(grid, mass: float, variance: str, generic: bool) -> list[LocalSparseGP]:
    return [
        LocalSparseGP(
            [ImpedanceModel(axis=i, theta="state", zero_higher=True, mu_m=mass, **mu)],
            grid.centres,
            grid.inducing,
            desired_variance=variance,
            to_inputs=_Generic() if generic else None,
        )
        for i, mu in enumerate(_MUS)
    ]


def _queries(rng) -> np.ndarray:
    """States on a centre (one local model), at a cell corner (four), outside the workspace
    (the nearest model only) and random ones near the data."""
    fixed = [
        [0.0, 0.0, 0.05, -0.02],  # a centre
        [0.03, 0.03, -0.04, 0.1],  # equidistant from four centres
        [0.31, -0.27, 0.2, 0.0],  # outside the workspace
        [-0.02, 0.045, 0.0, 0.0],
    ]
    rand = np.column_stack([rng.uniform(-0.06, 0.06, (6, 2)), rng.uniform(-0.1, 0.1, (6, 2))])
    return np.vstack([fixed, rand])


@pytest.mark.parametrize("variance", ["projected", "fitc"])
@pytest.mark.parametrize("mass", [0.0, 2.0])
def test_uncached_single_row_desired_equals_generic_paths(variance, mass):
    """Fused and single-GP queries at states that are not the last update's input: equal to
    GPs with the models' own ``cross_xd`` fed the same data, and to the batched query, to
    rtol 1e-9 (mean relative to its deviation from the prior mean x)."""
    g = make_local_grid()
    fast, slow = _gps(g, mass, variance, False), _gps(g, mass, variance, True)
    assert all(gp._stacked is not None for gp in fast) and slow[0]._fast is None
    fused = FusedLocalGPs.of(fast)
    assert fused is not None
    rng = np.random.default_rng(31)
    n = 300
    Z = np.column_stack(
        [np.cumsum(rng.normal(0, 0.003, (n, 2)), axis=0), rng.uniform(-0.1, 0.1, (n, 2))]
    )
    Y = 200.0 * 0.004 * np.sin(30.0 * Z[:, :2]) + 0.05 * rng.standard_normal((n, 2))
    for z, y in zip(Z, Y, strict=True):
        fused.update(z, [y[:1], y[1:]])
        for i, gp in enumerate(slow):
            gp.update(z, y[i : i + 1])
    axes = [np.array([0]), np.array([1])]
    touched = set()
    for q in _queries(rng):
        touched.add(fast[0]._touched(q)[0].size)
        mean, var = np.empty((1, 2)), np.empty((1, 2))
        fused.predict_desired_one(q[None], axes, mean, var)
        for i in range(2):
            want_m, want_v = slow[i].predict_desired(q[None])
            batch_m, batch_v = fast[i].predict_desired(np.vstack([q, q + 1e-3]))
            one_m, one_v = fast[i].predict_desired(q[None])
            dev = abs(want_m[0, 0] - q[i])
            for m, v in ((mean[0, i], var[0, i]), (one_m[0, 0], one_v[0, 0]),
                         (batch_m[0, 0], batch_v[0, 0])):  # fmt: skip
                np.testing.assert_allclose(m - q[i], want_m[0, 0] - q[i], rtol=1e-9,
                                           atol=1e-9 * dev)  # fmt: skip
                np.testing.assert_allclose(v, want_v[0, 0], rtol=1e-9)
    assert 1 in touched and max(touched) >= 3
    # the data moved the posterior: the comparisons are not between priors
    m0, v0 = fast[0].predict_desired(np.array([[0.0, 0.0, 0.0, 0.0]]))
    assert v0[0, 0] < 0.9 * fast[0]._fast.var and abs(m0[0, 0]) > 1e-5


@pytest.mark.parametrize("mass", [0.0, 2.0])
def test_cross_rows_equal_the_stacked_rows(mass):
    """``cross_of`` (massless: from the exponent and α only) equals the ``c`` of ``rows_of``
    and of each evaluator's own closed form."""
    g = make_local_grid()
    gps = _gps(g, mass, "projected", False)
    evs = [gp._fast for gp in gps]
    stacked = type(evs[0]).stack(evs)
    assert stacked.massless == (mass == 0.0)
    U = g.inducing[[6, 7, 11]].reshape(-1, 4)
    pre = evs[0].prepared(U)
    for z1 in _queries(np.random.default_rng(5)):
        c = stacked.cross_of(evs[0], U, z1, pre)
        kc, _ = stacked.rows_of(evs[0], U, z1, pre)
        np.testing.assert_allclose(c, kc[:, 1], rtol=1e-12, atol=1e-14 * np.abs(c).max())
        for j, ev in enumerate(evs):
            want = ev.rows(U, z1)[2]
            np.testing.assert_allclose(c[j], want, rtol=1e-12, atol=1e-14 * np.abs(want).max())


def test_estimator_single_rows_equal_its_batch_with_nan_rows():
    """A non-isotropic given impedance (two fused GPs): each row queried alone (the single-row
    fast path) equals the same row in a batch query (the batched path), NaN rows stay NaN."""
    est = IntentionEstimator(mu_k=np.array([[250.0, 40.0], [40.0, 120.0]]), mu_d=12.0)
    assert len(est.sparse_groups) == 2 and est._set._fused is not None
    rng = np.random.default_rng(8)
    n = 400
    X = np.cumsum(rng.normal(0, 0.002, (n, 2)), axis=0)
    V = rng.uniform(-0.1, 0.1, (n, 2))
    U = 250.0 * 0.003 * np.sin(40.0 * X) + 0.05 * rng.standard_normal((n, 2))
    for k in range(n):
        est.update(X[k], V[k], None, U[k])
    Xq = np.array([[0.0, 0.0], [np.nan, 0.01], [0.03, 0.03], [0.4, -0.3], X[-1] + 1e-3])
    Vq = np.array([[0.02, 0.0], [0.0, 0.0], [-0.05, 0.08], [0.1, 0.1], V[-1]])
    bm, bv = est.predict_desired(Xq, Vq)
    assert np.all(np.isnan(bm[1])) and np.all(np.isnan(bv[1]))
    for i in (0, 2, 3, 4):
        m, v = est.predict_desired(Xq[i], Vq[i])
        np.testing.assert_allclose(m[0] - Xq[i], bm[i] - Xq[i], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(v[0], bv[i], rtol=1e-9)
