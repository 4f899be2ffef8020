"""The typed contracts between the layers: shape checks, equality, concatenation, layouts."""

import numpy as np
import pytest

from impenv.contracts import (
    FeatureLayout,
    HandleTruth,
    SensorBatch,
    concatenate,
    observation_layout,
)


def _batch(n, d=2, t0=0.0):
    return SensorBatch(t=t0 + np.arange(n) * 1e-3, position=np.ones((n, d)), force=np.zeros((n, d)))


def test_sensor_batch_checks_shapes_once():
    with pytest.raises(ValueError, match="force must have 3 rows"):
        SensorBatch(t=np.zeros(3), position=np.zeros((3, 2)), force=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="velocity must have 2 columns"):
        SensorBatch(
            t=np.zeros(3),
            position=np.zeros((3, 2)),
            force=np.zeros((3, 2)),
            velocity=np.zeros((3, 3)),
        )
    with pytest.raises(ValueError, match="position must be a 2-D"):
        SensorBatch(t=np.zeros(3), position=np.zeros(3), force=np.zeros((3, 2)))
    b = _batch(4)
    assert b.dim == 2 and len(b) == 4 and b.position.dtype == np.float64
    np.testing.assert_array_equal(b.velocity_or_zeros(), np.zeros((4, 2)))


def test_equality_concatenation_and_dict_round_trip():
    a, b = _batch(3), _batch(2, t0=0.003)
    assert a == _batch(3) and a != b
    c = concatenate([a, b])
    np.testing.assert_allclose(c.t, np.arange(5) * 1e-3)
    assert c.velocity is None
    assert SensorBatch.from_dict(c.as_dict()) == c
    with pytest.raises(ValueError, match="unknown SensorBatch field"):
        SensorBatch.from_dict({**c.as_dict(), "torque": c.t})
    with pytest.raises(ValueError, match="same type"):
        concatenate([a, HandleTruth(a.position, a.position, a.force)])


def test_of_rejects_untyped_info():
    with pytest.raises(ValueError, match="SensorBatch"):
        SensorBatch.of({"sensor": {"t": np.zeros(1)}})
    with pytest.raises(ValueError, match="HandleTruth"):
        HandleTruth.of({})


def test_feature_layout_slices_follow_the_blocks():
    lay = FeatureLayout((("position", 2), ("velocity", 2))).extend([("valid", 1)])
    assert lay.size == 5 and lay.names == ("position", "velocity", "valid")
    assert lay.slice("velocity") == slice(2, 4) and lay.index("valid") == 4
    with pytest.raises(KeyError, match="no block 'force'"):
        lay.slice("force")
    with pytest.raises(ValueError, match="unique"):
        FeatureLayout((("a", 1), ("a", 2)))


def test_env_and_wrapper_layouts_match_their_spaces():
    import gymnasium as gym

    import impenv  # noqa: F401
    from impenv.wrappers.human_intention import HumanIntention
    from impenv.wrappers.surface_perception import SurfacePerception

    for env in (
        gym.make("impenv/AdmittanceHandle-v0"),
        HumanIntention(gym.make("impenv/AdmittanceHandle-v0")),
        SurfacePerception(gym.make("impenv/SlidingProbe-v0")),
    ):
        lay = observation_layout(env)
        assert lay.size == env.observation_space.shape[0]
        obs, _ = env.reset(seed=0)
        assert obs[lay.slice("position")].shape == (2,)
        env.close()
    assert observation_layout(object(), fallback_size=3).names == ("env",)
    with pytest.raises(ValueError, match="no observation_layout"):
        observation_layout(object())
