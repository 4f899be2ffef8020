"""SMSE and MSLL (Rasmussen & Williams 2006, section 2.5) against hand-computed values."""

import numpy as np
import pytest

from impenv.estimators.gp.metrics import msll, smse


def test_smse_hand_computed():
    y = np.array([1.0, 2.0, 3.0, 6.0])  # mean 3, population variance (4 + 1 + 0 + 9) / 4 = 3.5
    mu = np.array([1.5, 2.0, 2.0, 5.0])  # squared errors 0.25, 0, 1, 1 -> mean 0.5625
    assert smse(y, mu) == pytest.approx(0.5625 / 3.5)
    assert smse(y, np.full(4, 3.0)) == pytest.approx(1.0)  # trivial predictor


def test_msll_hand_computed():
    y = np.array([0.0, 1.0])
    mu = np.array([0.5, 1.0])
    var = np.array([0.25, 1.0])
    y_train = np.array([-1.0, 1.0, 3.0])  # mean 1, population variance 8/3
    nlp = 0.5 * np.log(2 * np.pi * var) + (y - mu) ** 2 / (2 * var)
    # point 1: 0.5 log(2 pi 0.25) + 0.25/0.5 ; point 2: 0.5 log(2 pi) + 0
    assert nlp[0] == pytest.approx(0.5 * np.log(np.pi / 2) + 0.5)
    v0 = 8.0 / 3.0
    triv = 0.5 * np.log(2 * np.pi * v0) + (y - 1.0) ** 2 / (2 * v0)
    expected = np.mean(nlp - triv)
    assert msll(y, mu, var, y_train) == pytest.approx(expected, rel=1e-12)
    assert msll(y, mu, var, y_train) == pytest.approx(-0.680738, abs=1e-6)
    # predicting the training mean and variance scores exactly 0
    assert msll(y, np.full(2, 1.0), np.full(2, v0), y_train) == pytest.approx(0.0, abs=1e-15)


def test_columnwise_and_validation():
    rng = np.random.default_rng(0)
    y = rng.normal(size=(50, 2))
    mu = y + rng.normal(scale=0.1, size=(50, 2))
    s = smse(y, mu)
    assert s.shape == (2,)
    assert s[1] == pytest.approx(smse(y[:, 1], mu[:, 1]))
    m = msll(y, mu, np.full((50, 2), 0.01), y)
    assert m.shape == (2,) and np.all(m < 0)
    with pytest.raises(ValueError):
        smse(y, mu[:10])
    with pytest.raises(ValueError, match="positive"):
        msll(y, mu, np.zeros((50, 2)), y)


def test_zero_target_variance_raises_instead_of_dividing_by_zero():
    import warnings

    const = np.full(5, 2.0)
    y = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning on the way to the ValueError
        with pytest.raises(ValueError, match="y_true have zero variance"):
            smse(const, y)
        with pytest.raises(ValueError, match="y_true have zero variance"):
            smse(np.column_stack([y, const]), np.column_stack([y, y]))  # one constant column
        with pytest.raises(ValueError, match="y_train have zero variance"):
            msll(y, y, np.ones(5), y_train=const)
        with pytest.raises(ValueError, match="y_train have zero variance"):
            msll(y, y, np.ones(5), y_train=np.array([3.0]))  # a single training target
        # constant test targets are fine for msll (its trivial model uses the training data)
        assert np.isfinite(msll(const, const, np.ones(5), y_train=y))
