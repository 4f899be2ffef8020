"""AdmittanceHandleEnv.set_excitation: the probing force switched on/off from the next reset."""

import copy
import pickle

import numpy as np
import pytest

from impenv.contracts import SensorBatch
from impenv.envs.admittance_handle import AdmittanceHandleEnv

SPEC = {"kind": "multisine", "rms": 0.5, "band": (2.0, 15.0), "lines": 6, "stop": 0.3}
ACTIONS = np.random.default_rng(1).uniform(-0.3, 0.3, size=(40, 2))


def _run(env, seed=4, steps=40):
    """Observations and sensor batches of a reset(seed) + ``steps`` fixed actions."""
    obs, info = env.reset(seed=seed)
    out = [(obs, SensorBatch.of(info))]
    for a in ACTIONS[:steps]:
        obs, _, _, _, info = env.step(a)
        out.append((obs, SensorBatch.of(info)))
    return out


def _assert_same(a, b):
    assert len(a) == len(b)
    for (oa, sa), (ob, sb) in zip(a, b, strict=True):
        np.testing.assert_array_equal(oa, ob)
        assert sa == sb


def test_switching_on_equals_constructing_with_the_excitation():
    switched = AdmittanceHandleEnv()
    switched.set_excitation(SPEC)
    built = AdmittanceHandleEnv(config={"excitation": SPEC})
    run = _run(switched)
    _assert_same(run, _run(built))
    excitation = np.concatenate([s.excitation for _, s in run])
    assert np.abs(excitation).max() > 0.1  # it is on: a real probing force ...
    t = np.concatenate([s.t for _, s in run])
    assert np.all(excitation[t >= SPEC["stop"] - 1e-9] == 0.0)  # ... inside its window only
    assert switched.config["excitation"] == SPEC


def test_switching_off_equals_an_env_without_excitation():
    env = AdmittanceHandleEnv(human="two_link", config={"excitation": SPEC})
    env.set_excitation(None)
    run = _run(env)
    _assert_same(run, _run(AdmittanceHandleEnv(human="two_link")))
    assert all(s.excitation is None for _, s in run)


def test_the_running_episode_keeps_its_excitation_until_the_next_reset():
    env, ref = AdmittanceHandleEnv(), AdmittanceHandleEnv()
    env.reset(seed=2)
    ref.reset(seed=2)
    for a in ACTIONS[:5]:
        env.step(a)
        ref.step(a)
    env.set_excitation(SPEC)
    for a in ACTIONS[5:15]:  # unchanged: no excitation in this episode
        o1, r1, *_, i1 = env.step(a)
        o2, r2, *_, i2 = ref.step(a)
        np.testing.assert_array_equal(o1, o2)
        assert r1 == r2 and SensorBatch.of(i1) == SensorBatch.of(i2)
        assert SensorBatch.of(i1).excitation is None
    _assert_same(_run(env), _run(AdmittanceHandleEnv(config={"excitation": SPEC})))


@pytest.mark.parametrize("clone", [copy.deepcopy, lambda e: pickle.loads(pickle.dumps(e))])
def test_copies_continue_the_episode_and_keep_the_new_setting(clone):
    env = AdmittanceHandleEnv()
    env.reset(seed=5)
    for a in ACTIONS[:8]:
        env.step(a)
    env.set_excitation(SPEC)
    twin = clone(env)
    for a in ACTIONS[8:20]:  # the copy continues the running episode bit-identically
        o1, r1, *_, i1 = env.step(a)
        o2, r2, *_, i2 = twin.step(a)
        np.testing.assert_array_equal(o1, o2)
        assert r1 == r2 and SensorBatch.of(i1) == SensorBatch.of(i2)
    assert twin.config["excitation"] == SPEC
    _assert_same(_run(twin), _run(env))  # and both probe from the next reset on
    assert _run(twin)[1][1].excitation is not None


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ({"rms": 25.0}, r"excitation\['rms'\].*max_assist_force"),
        ({"band": (0.01, 5.0)}, r"excitation\['band'\]"),
        ({"band": (2.0, 600.0)}, "Nyquist"),
        ({"lines": 0}, r"excitation\['lines'\]"),
        ({"start": 1.0, "stop": 0.5}, r"excitation\['stop'\]"),
        ({"kind": "chirp"}, r"excitation\['kind'\]"),
        ({"amplitude": 1.0}, "unknown excitation key"),
        ("multisine", "must be None or a dict"),
    ],
)
def test_bad_specs_raise_and_leave_the_setting_unchanged(spec, match):
    env = AdmittanceHandleEnv(config={"excitation": SPEC})
    with pytest.raises(ValueError, match=match):
        env.set_excitation(spec)
    assert env.config["excitation"] == SPEC
    _assert_same(
        _run(env, steps=5), _run(AdmittanceHandleEnv(config={"excitation": SPEC}), steps=5)
    )
