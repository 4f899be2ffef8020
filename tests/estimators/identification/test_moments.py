"""MomentSums against its definition: decayed block sums and outer products, lagged pairs."""

from __future__ import annotations

import numpy as np
import pytest

from impenv.estimators.identification.moments import MomentSums


@pytest.mark.parametrize(("decay", "lag"), [(1.0, 0), (0.9, 0), (0.8, 3)])
def test_totals_equal_the_decayed_block_sums_of_their_definition(decay, lag):
    rng = np.random.default_rng(0)
    ny, nz, block, n = 3, 2, 7, 7 * 41 + 3  # 41 closed blocks (buffer flushes) + an open one
    y, z = rng.normal(size=(n, ny)), rng.normal(size=(n, nz))
    used = rng.random(n) > 0.1
    sums = MomentSums(ny, nz, block, lag, decay)
    for s, e in zip([0, 50, 51, 200], [50, 51, 200, n], strict=True):  # uneven chunks
        sums.add(y[s:e], z[s:e], used[s:e])
    Y, Z, Q, n_blocks = sums.totals()
    w = used.astype(float)
    ys, zs, fr = [], [], []
    for b in range(0, n, block):
        sl = slice(b, b + block)
        ys.append(y[sl].T @ (z[sl] * w[sl, None]))
        zs.append(z[sl].T @ (z[sl] * w[sl, None]))
        fr.append(used[sl].sum() / block)
    closed = len(ys) - 1
    age = np.r_[np.arange(closed - 1, -1, -1), 0]  # closed blocks decay; the open one not yet
    lam = decay ** np.maximum(age, 0)
    np.testing.assert_allclose(Y, sum(a * b for a, b in zip(lam, ys, strict=True)))
    np.testing.assert_allclose(Z, sum(a * b for a, b in zip(lam, zs, strict=True)))
    vecs = [v.ravel(order="F") for v in ys]
    q = sum(a * a * np.outer(v, v) for a, v in zip(lam, vecs, strict=True))
    for b in range(lag, len(vecs)) if lag else []:
        pair = lam[b] * lam[b] * np.outer(vecs[b], vecs[b - lag])
        q = q + pair + pair.T
    np.testing.assert_allclose(Q, q, rtol=1e-10, atol=1e-10)
    f = np.array(fr)
    w1, w2 = np.sum(lam * f), np.sum(lam * lam * f * f)
    assert n_blocks == pytest.approx(w1 * w1 / w2)
