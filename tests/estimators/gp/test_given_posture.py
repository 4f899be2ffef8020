"""A given posture-dependent impedance (``IntentionEstimator(posture_impedance=...)``).

A user who knows an arm's impedance as a function of the handle position (its joint impedance
and geometry, or a posture map from the literature) up to a scale passes it as a
:class:`~impenv.estimators.identification.PostureImpedance` (``PostureImpedance.fit`` of known
matrices with a declared relative uncertainty). Data: the numpy closed loop with a hand whose K
and D change with the position; the given model is the truth × (1.2, 0.8, 1.2) (M, D, K), each
within the declared 20 %.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from impenv.estimators.gp import IntentionEstimator
from impenv.estimators.identification import PostureImpedance

sys.path.insert(0, str(Path(__file__).parents[1] / "identification"))
from closed_loop import HAND_D, HAND_K, HAND_M, POSTURE_SLOPE, simulate_posture_hand

SLOPE = POSTURE_SLOPE  # 1/m: X(x) = X (1 + SLOPE (x_0 + x_1)) for K and D
FACTORS = (1.2, 0.8, 1.2)  # given M, D, K relative to the truth


@pytest.fixture(scope="module")
def posture_hand():
    return simulate_posture_hand()


def _given(x: np.ndarray, rel_std: float = 0.2) -> PostureImpedance:
    """The truth's matrices at the visited positions × FACTORS, fitted with ``rel_std``."""
    s = SLOPE * x.sum(axis=1)[:, None, None]
    mats = (np.broadcast_to(HAND_M, s.shape[:1] + HAND_M.shape), HAND_D * (1 + s), HAND_K * (1 + s))
    scaled = [c * m for c, m in zip(FACTORS, mats, strict=True)]
    return PostureImpedance.fit(x, *scaled, rel_std=rel_std)


def _run(rec, i: int, **kwargs) -> tuple[float, float, np.ndarray]:
    """(2σ coverage, RMSE / trivial, x̂_d) from 5 s on, x_d read every 10 ms at the slow state."""
    x, v, a, u, e = rec.seed(i)
    post = _given(x)
    mu = dict(zip(("mu_m", "mu_d", "mu_k"), (m.mean(axis=0) for m in post.at(x)), strict=True))
    est = IntentionEstimator(
        split_excitation=True, gp_every=10, robot_mass=2.0, robot_damping=6.0, **mu, **kwargs
    )
    hits, err, triv, means = [], [], [], []
    for s in range(0, x.shape[0], 10):
        sl = slice(s, s + 10)
        est.update_batch(x[sl], v[sl], a[sl], u[sl], excitation=e[sl])
        if s < 5000:
            continue
        xs, vs, _, _ = est.last_state
        m, var = est.predict_desired(xs, vs)
        d = m[0] - rec.x_d[i, s + 9]
        hits.append(np.abs(d) <= 2.0 * np.sqrt(var[0]))
        err.append(d)
        triv.append(xs - rec.x_d[i, s + 9])
        means.append(m[0])
    ratio = float(np.sqrt(np.mean(np.square(err)) / np.mean(np.square(triv))))
    return float(np.mean(hits)), ratio, np.array(means)


def test_given_posture_model_covers_where_one_constant_matrix_does_not(posture_hand):
    """The same ±20 % knowledge as one constant matrix (the posture model's average with the
    scale mixture, ``impedance_rel_std=0.2``) covers less on this hand; passed as the posture
    model it covers in [0.85, 0.99] on both runs, with the same mean."""
    for i in range(2):
        post = _given(posture_hand.x[i])
        constant, _, m0 = _run(posture_hand, i, impedance_rel_std=0.2)
        given, _, m1 = _run(posture_hand, i, impedance_rel_std=0.2, posture_impedance=post)
        np.testing.assert_array_equal(m0, m1)
        assert given >= constant + 0.05
        assert 0.85 <= given <= 0.99


def test_posture_impedance_is_checked():
    x = np.random.default_rng(0).uniform(-0.05, 0.05, size=(40, 2))
    post = _given(x)
    with pytest.raises(ValueError, match="posture_impedance"):
        IntentionEstimator(impedance="identify", posture_impedance=post)
    with pytest.raises(ValueError, match="posture_impedance"):
        IntentionEstimator(posture_impedance=post.theta)
    with pytest.raises(ValueError, match="posture_impedance"):
        IntentionEstimator(dim=1, mu_k=300.0, posture_impedance=post)
    bad = PostureImpedance(post.center, post.scale, post.theta * np.nan, post.covariance, True)
    with pytest.raises(ValueError, match="posture_impedance"):
        IntentionEstimator(posture_impedance=bad)
