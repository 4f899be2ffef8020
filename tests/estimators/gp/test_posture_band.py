"""The x_d band under the identified posture-local stiffness (impenv.estimators.gp.posture)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from impenv.estimators.gp import IntentionEstimator

sys.path.insert(0, str(Path(__file__).parents[1] / "identification"))
from closed_loop import simulate_posture_hand


@pytest.fixture(scope="module")
def posture_hand():
    """Closed-loop runs of a hand whose K and D change ±25 % over the path (posture)."""
    return simulate_posture_hand()


def _coverage(rec, i: int, local: bool) -> tuple[float, np.ndarray]:
    """2σ coverage of x_d from 2 s after the first valid identification, and the x̂_d trace."""
    est = IntentionEstimator(
        impedance="identify", gp_every=10, robot_mass=2.0, robot_damping=6.0,
        identifier_kwargs={"posture": True, "band": (2.0, 8.0)}, local_stiffness=local,
    )  # fmt: skip
    x, v, a, u, e = rec.seed(i)
    hits, means, t_valid = [], [], None
    for s in range(0, x.shape[0], 10):
        sl = slice(s, s + 10)
        est.update_batch(x[sl], v[sl], a[sl], u[sl], excitation=e[sl])
        h = est.impedance_estimate
        if t_valid is None and h is not None and h.valid:
            t_valid = s
        if t_valid is None or s - t_valid < 2000:
            continue
        xs, vs, _, _ = est.last_state
        m, var = est.predict_desired(xs, vs)
        hits.append(np.abs(m[0] - rec.x_d[i, s + 9]) <= 2.0 * np.sqrt(var[0]))
        means.append(m[0])
    assert len(hits) > 500
    return float(np.mean(hits)), np.array(means)


def test_posture_band_widens_where_the_average_stiffness_is_wrong(posture_hand):
    """The GP runs with the identifier's average K̄ while the hand's K(x) varies with the
    position: the local-stiffness band keeps the mean and widens the band, bringing the
    coverage to the nominal range on both runs."""
    for i in range(2):
        without, m0 = _coverage(posture_hand, i, False)
        with_band, m1 = _coverage(posture_hand, i, True)
        np.testing.assert_array_equal(m0, m1)
        assert with_band >= without + 0.02
        assert 0.85 <= with_band <= 0.99
