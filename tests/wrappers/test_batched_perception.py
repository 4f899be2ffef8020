"""BatchedSurfacePerception equals SurfacePerception per sub-env (SyncVectorEnv, same seeds)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import impenv  # noqa: F401  (registers the envs)
from impenv.contracts import FeatureLayout, RecordBatch, SensorBatch, observation_layout
from impenv.envs.sliding_probe import SlidingProbeEnv
from impenv.wrappers.batched_perception import BatchedSurfacePerception
from impenv.wrappers.surface_perception import FEATURES, SurfacePerception

# (material, angle °, episode length in agent steps): lengths differ, so the sub-envs autoreset
# at different steps and the estimators restart mid-batch
CASES = [("acrylic", 0.0, 200), ("file", 30.0, 260), ("sponge", 30.0, 230), ("sponge", 0.0, 250)]
# a short stroke (the paper's shape, 2 s), so that every episode has its contact phase
STROKE = {"stroke_duration": 2.0, "hold_duration": 0.2}
# continuous features: float32 observations, the batched search converges to within rounding
# of the single one (relative 1e-6 of max(1, |value|)); flags and events exactly equal
RTOL = 1e-6


def _fns(wrap: bool, cases=CASES, **kwargs):
    def make(surface, angle, steps):
        def fn():
            env = gym.make(
                "impenv/SlidingProbe-v0",
                surface=surface,
                angle=angle,
                config=STROKE,
                max_episode_steps=steps,
            )
            return SurfacePerception(env, **kwargs) if wrap else env

        return fn

    return [make(*c) for c in cases]


def _actions(rng: np.random.Generator, n: int) -> np.ndarray:
    """Mostly zero (the stroke dips into the surface), sometimes a random push."""
    a = np.zeros((n, 2))
    push = rng.random(n) < 0.1
    a[push] = rng.uniform(-0.5, 0.5, (int(push.sum()), 2))
    return a


def _assert_features_equal(single: np.ndarray, batched: np.ndarray, layout: FeatureLayout):
    assert single.dtype == batched.dtype == np.float32
    env = slice(0, layout.slice(FEATURES[0][0]).start)
    np.testing.assert_array_equal(single[:, env], batched[:, env])
    for name in ("in_contact", "estimate_valid"):
        np.testing.assert_array_equal(
            single[:, layout.slice(name)], batched[:, layout.slice(name)], err_msg=name
        )
    for name, _ in FEATURES[:5]:
        a, b = single[:, layout.slice(name)], batched[:, layout.slice(name)]
        np.testing.assert_array_less(
            np.abs(a - b), RTOL * np.maximum(1.0, np.abs(a)) + 1e-30, err_msg=name
        )


def _run(mode: AutoresetMode, steps: int, seed: int) -> dict[str, int]:
    ref = SyncVectorEnv(_fns(True), autoreset_mode=mode)
    venv = BatchedSurfacePerception(SyncVectorEnv(_fns(False), autoreset_mode=mode))
    layout = observation_layout(venv)
    assert layout == ref.envs[0].observation_layout
    assert venv.single_observation_space == ref.single_observation_space
    o1, i1 = ref.reset(seed=seed)
    o2, i2 = venv.reset(seed=seed)
    _assert_features_equal(o1, o2, layout)
    rng = np.random.default_rng(seed)
    seen = {"valid": 0, "events": 0, "resets": 0}
    for _ in range(steps):
        a = _actions(rng, len(CASES))
        o1, r1, te1, tr1, i1 = ref.step(a)
        o2, r2, te2, tr2, i2 = venv.step(a)
        np.testing.assert_array_equal(te1, te2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(tr1, tr2)
        _assert_features_equal(o1, o2, layout)
        e1, e2 = i1["surface_estimate"], i2["surface_estimate"]
        for key in ("in_contact", "valid"):
            np.testing.assert_array_equal(e1[key], e2[key])
        np.testing.assert_allclose(e2["stiffness"], e1["stiffness"], rtol=RTOL, atol=1e-9)
        assert list(i1["detected_events"]) == list(i2["detected_events"])
        if mode == AutoresetMode.SAME_STEP and "final_info" in i1:
            np.testing.assert_array_equal(i1["_final_info"], i2["_final_info"])
            for k in np.flatnonzero(i1["_final_info"]):
                _assert_features_equal(i1["final_obs"][k][None], i2["final_obs"][k][None], layout)
                f1, f2 = i1["final_info"], i2["final_info"]
                assert f1["detected_events"][k] == f2["detected_events"][k]
                assert f1["surface_estimate"]["valid"][k] == f2["surface_estimate"]["valid"][k]
        seen["valid"] += int(e1["valid"].sum())
        seen["events"] += sum(len(e) for e in i1["detected_events"])
        seen["resets"] += int(np.sum(tr1))
    ref.close()
    venv.close()
    return seen


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_equals_single_wrapper_through_autoreset(mode: AutoresetMode) -> None:
    seen = _run(mode, 460, seed=3)
    # the comparison covered valid estimates, contact events and every sub-env's restart
    assert seen["valid"] > 250 and seen["events"] >= 12 and seen["resets"] >= 5


def test_reads_a_record_batch() -> None:
    """The batched-env sensor format (RecordBatch) gives the same features as the object array."""
    venv = SyncVectorEnv(_fns(False))
    a = BatchedSurfacePerception(venv)
    b = BatchedSurfacePerception(SyncVectorEnv(_fns(False)))

    def as_record(info: dict) -> dict:
        batches = list(info["sensor"])
        n = max(len(s.t) for s in batches)
        pad = np.full((len(batches), n, 2), np.nan)
        pos, frc = pad.copy(), pad.copy()
        for i, s in enumerate(batches):
            pos[i, : len(s.t)], frc[i, : len(s.t)] = s.position, s.force
        t = np.full((len(batches), n), np.nan)
        count = np.array([len(s.t) for s in batches])
        return {"sensor": RecordBatch(SensorBatch, count, t=t, position=pos, force=frc)}

    o, info = venv.reset(seed=0)
    b.reset(seed=0)
    a.estimator.reset()
    a._consume(as_record(info), np.arange(4))
    for _ in range(150):
        act = np.zeros((4, 2))
        o, _, _, _, info = venv.step(act)
        a._consume(as_record(info), np.arange(4))
        ob, *_ = b.step(act)
        np.testing.assert_array_equal(a._observe(o), ob)


def test_bad_input_is_rejected() -> None:
    with pytest.raises(ValueError, match="dim"):
        BatchedSurfacePerception(SyncVectorEnv(_fns(False)[:1]), dim=4)
    venv = BatchedSurfacePerception(SyncVectorEnv(_fns(False)[:1]), dim=3)
    with pytest.raises(ValueError, match="axes"):
        venv.reset(seed=0)
    env = BatchedSurfacePerception(SyncVectorEnv([lambda: SlidingProbeEnv()]))
    with pytest.raises(ValueError, match="RecordBatch"):
        env._consume({"sensor": {"position": np.zeros((1, 2))}}, np.arange(1))


@pytest.mark.parametrize("mode", list(AutoresetMode))
def test_on_the_batched_surface_force_env(mode: AutoresetMode) -> None:
    """On the SurfaceForce vector entry point (RecordBatch sensors, drawn materials and angles)
    the features equal SyncVectorEnv of single SurfaceForce envs under SurfacePerception."""
    n, steps = 4, 150
    venv = BatchedSurfacePerception(
        gym.make_vec(
            "impenv/SurfaceForce-v0",
            num_envs=n,
            vectorization_mode="vector_entry_point",
            max_episode_steps=steps,
            autoreset_mode=mode,
        )
    )
    ref = SyncVectorEnv(
        [
            lambda: SurfacePerception(gym.make("impenv/SurfaceForce-v0", max_episode_steps=steps))
            for _ in range(n)
        ],
        autoreset_mode=mode,
    )
    layout = observation_layout(venv)
    assert layout == ref.envs[0].observation_layout
    o1, _ = ref.reset(seed=11)
    o2, i2 = venv.reset(seed=11)
    assert isinstance(i2["sensor"], RecordBatch)
    _assert_features_equal(o1, o2, layout)
    rng = np.random.default_rng(0)
    valid = 0
    for _ in range(2 * steps + 20):  # through two autoresets
        a = np.array([0.2, -0.1]) + rng.uniform(-0.1, 0.1, (n, 2))
        o1, r1, _, tr1, i1 = ref.step(a)
        o2, r2, _, tr2, i2 = venv.step(a)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(tr1, tr2)
        _assert_features_equal(o1, o2, layout)
        if mode == AutoresetMode.DISABLED and tr1.any():  # the caller resets the ended ones
            o1, _ = ref.reset(options={"reset_mask": tr1})
            o2, _ = venv.reset(options={"reset_mask": tr2})
            _assert_features_equal(o1, o2, layout)
        assert list(i1["detected_events"]) == list(i2["detected_events"])
        if "final_obs" in i1:
            for k in np.flatnonzero(i1["_final_obs"]):
                _assert_features_equal(i1["final_obs"][k][None], i2["final_obs"][k][None], layout)
        assert venv.observation_space.contains(o2)
        valid += int(o1[:, layout.slice("estimate_valid")].sum())
    assert valid > n * steps  # most steps of the pressing slide compare valid estimates


def test_sensor_period_comes_from_the_sub_envs_config() -> None:
    cfg = {"sensor_dt": 1e-3}
    venv = SyncVectorEnv([lambda: SlidingProbeEnv(config=cfg)] * 2)
    batched = BatchedSurfacePerception(venv)
    single = SurfacePerception(SlidingProbeEnv(config=cfg))
    assert single.estimator.dt == batched.estimator.dt == 1e-3
    assert BatchedSurfacePerception(venv, dt=4e-3).estimator.dt == 4e-3
