"""Faithful copies: pickle and deepcopy mid-episode continue bit-identically."""

import copy
import pickle

import numpy as np
import pytest

from impenv.contracts import SensorBatch
from impenv.envs.admittance_handle import AdmittanceHandleEnv
from impenv.envs.sliding_probe import SlidingProbeEnv
from impenv.envs.surface_force import SurfaceForceEnv

FACTORIES = {
    "impedance": lambda: AdmittanceHandleEnv(human="impedance", preset="high"),
    "two_link": lambda: AdmittanceHandleEnv(human="two_link"),
    "two_link+noise_excitation": lambda: AdmittanceHandleEnv(
        human="two_link", config={"excitation": {"kind": "noise", "rms": 2.0}}
    ),
    "none": lambda: AdmittanceHandleEnv(human="none", path="circle"),
    "sliding_probe": lambda: SlidingProbeEnv(surface="sponge", angle=30.0),
    "surface_force": lambda: SurfaceForceEnv(),
}
CLONES = {"pickle": lambda env: pickle.loads(pickle.dumps(env)), "deepcopy": copy.deepcopy}


def _continue(env, actions):
    out = []
    for a in actions:
        obs, r, _, _, info = env.step(a)
        s = SensorBatch.of(info)
        out += [obs, np.float64(r), s.position, s.force, info["force_true"]]
    return out


@pytest.mark.parametrize("clone", list(CLONES))
@pytest.mark.parametrize("name", list(FACTORIES))
def test_mid_episode_copy_continues_bit_identically(name, clone):
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1.2, 1.2, (120, 2))
    env = FACTORIES[name]()
    env.reset(seed=11)
    _continue(env, actions[:70])
    twin = CLONES[clone](env)
    assert twin is not env and twin._space is not env._space
    expected = _continue(env, actions[70:])
    got = _continue(twin, actions[70:])
    for a, b in zip(expected, got, strict=True):
        np.testing.assert_array_equal(a, b)
    # the generators continue identically too (the next episode's draws agree)
    assert env.np_random.random() == twin.np_random.random()


@pytest.mark.parametrize("name", ["impedance", "sliding_probe"])
def test_copies_before_reset_and_right_after_reset(name):
    env = FACTORIES[name]()
    fresh = pickle.loads(pickle.dumps(env))
    with pytest.raises(RuntimeError, match="reset"):
        fresh.step(np.zeros(2))
    env.reset(seed=3)
    twin = copy.deepcopy(env)
    np.testing.assert_array_equal(env.step(np.ones(2))[0], twin.step(np.ones(2))[0])
    # a copy is independent: stepping the original does not move the copy
    for _ in range(5):
        env.step(np.ones(2))
    assert not np.array_equal(env.step(np.zeros(2))[0], twin.step(np.zeros(2))[0])


def test_copy_of_an_episode_with_reset_options():
    env = AdmittanceHandleEnv(human="impedance")
    env.reset(seed=1, options={"human_params": {"stiffness": (300.0, 250.0)}})
    env.step(np.array([0.5, -0.5]))
    twin = pickle.loads(pickle.dumps(env))
    np.testing.assert_array_equal(twin.human_params["stiffness"], [300.0, 250.0])
    np.testing.assert_array_equal(env.step(np.zeros(2))[0], twin.step(np.zeros(2))[0])


def test_pickle_holds_no_simulator_objects():
    env = AdmittanceHandleEnv(human="two_link")
    env.reset(seed=0)
    for _ in range(10):
        env.step(np.zeros(2))
    blob = pickle.dumps(env)
    assert b"pymunk" not in blob and len(blob) < 20_000
