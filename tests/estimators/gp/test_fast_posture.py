"""PostureBand's one-row variance (one precomputed quadratic form per axis) against its batch
formula (the einsum chain of the definition, tested in test_posture_band.py)."""

from __future__ import annotations

import numpy as np
import pytest

from impenv.estimators.gp.posture import PostureBand
from impenv.estimators.identification import PostureImpedance


def _band(rng, dim: int, quadratic: bool) -> PostureBand:
    q = dim * (dim + 1) // 2
    groups = 1 + dim + (q if quadratic else 0)
    theta = rng.normal(size=(groups, 3 * q))
    K = np.diag(rng.uniform(150.0, 400.0, dim))
    K[0, -1] = K[-1, 0] = 30.0
    A = rng.normal(size=(groups * 3 * q, groups * 3 * q))
    post = PostureImpedance(rng.normal(0, 0.01, dim), 0.1, 40.0 * theta, A @ A.T, quadratic)
    return PostureBand(K, post)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("quadratic", [False, True])
def test_one_row_band_equals_the_batch_formula(dim, quadratic):
    rng = np.random.default_rng(dim + 10 * quadratic)
    band = _band(rng, dim, quadratic)
    n = 5
    x = rng.uniform(-0.08, 0.08, (n, dim))
    dev = rng.normal(0, 2e-3, (n, dim))
    L = rng.normal(0, 1e-4, (n, dim, dim))
    cov = L @ L.transpose(0, 2, 1)
    batch = band.variance(x, dev, cov)
    extra = batch - np.einsum("nii->ni", cov)
    assert np.all(extra > 0)  # the band adds something: the comparison is not of diagonals
    for i in range(n):
        one = band.variance_one(x[i].tolist(), dev[i].tolist(), cov[i].tolist())
        np.testing.assert_allclose(one, batch[i], rtol=1e-10)
        np.testing.assert_allclose(band.variance(x[i : i + 1], dev[i : i + 1], cov[i : i + 1]),
                                   batch[i : i + 1], rtol=1e-10)  # fmt: skip
