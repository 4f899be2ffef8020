"""Batched SurfaceForce: every sub-env is the single env with the same seed, bit for bit, and
the vector info is the one gymnasium's SyncVectorEnv builds from the single env's infos."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import impenv  # noqa: F401
from impenv.contracts import ProbeTruth, RecordBatch, SensorBatch, observation_layout
from impenv.envs.batched_surface import BatchedSurfaceForceEnv
from impenv.envs.config import NonFiniteStateError
from impenv.envs.surfaces import Surface

ID = "impenv/SurfaceForce-v0"


def _vec(n, **kw):
    return gym.make_vec(ID, num_envs=n, vectorization_mode="vector_entry_point", **kw)


def _sync(n, max_steps, mode=AutoresetMode.NEXT_STEP, **kw):
    return SyncVectorEnv(
        [lambda: gym.make(ID, max_episode_steps=max_steps, **kw) for _ in range(n)],
        autoreset_mode=mode,
    )


def _press_actions(info, rng, n, t):
    """Push into the surface and along it for 40 steps, then lift off for 20 (contact,
    sliding, lift-off events, the target's leash around the probe)."""
    normal, tangent = info["surface_normal"], info["surface_tangent"]
    push = -0.8 if t % 60 < 40 else 1.0
    a = push * normal + 0.3 * tangent + rng.uniform(-0.5, 0.5, (n, 2))
    return np.clip(a * 1.3, -1.5, 1.5).astype(np.float32)  # some outside [-1, 1]: clipped


def _assert_masked_equal(b, s, where):
    """``b`` (batched env) equals ``s`` (SyncVectorEnv) key for key, mask for mask, and value
    for value in every row the mask marks (SyncVectorEnv leaves the others zero)."""
    assert set(b) == set(s), (where, set(b) ^ set(s))
    for key, value in s.items():
        if key.startswith("_"):
            assert np.array_equal(b[key], value), (where, key)
            continue
        if isinstance(value, dict):
            _assert_masked_equal(b[key], value, f"{where} {key}")
            continue
        rows = np.flatnonzero(s[f"_{key}"])
        if key in ("sensor", "truth"):
            batch = RecordBatch.of(b, key)
            assert batch.kind is (SensorBatch if key == "sensor" else ProbeTruth)
            for i in rows:
                assert batch[i] == value[i], (where, key, i)
        elif value.dtype == object:
            for i in rows:
                if isinstance(value[i], np.ndarray):
                    assert np.array_equal(b[key][i], value[i]), (where, key, i)
                else:
                    assert b[key][i] == value[i], (where, key, i)
        else:
            assert b[key].dtype == value.dtype, (where, key)
            assert np.array_equal(b[key][rows], value[rows]), (where, key)


def _run_both(n, steps, max_steps, mode=AutoresetMode.NEXT_STEP, seed=5, **kw):
    """Drive the batched env and SyncVectorEnv of single envs with the same actions; assert
    every step equal; return the batched env's infos."""
    venv = _vec(n, max_episode_steps=max_steps, autoreset_mode=mode, **kw)
    sync = _sync(n, max_steps, mode, **kw)
    assert isinstance(venv.unwrapped, BatchedSurfaceForceEnv)
    assert venv.metadata["autoreset_mode"] == sync.metadata["autoreset_mode"] == mode
    ob, ib = venv.reset(seed=seed)
    os_, is_ = sync.reset(seed=seed)
    assert np.array_equal(ob, os_)
    _assert_masked_equal(ib, is_, "reset")
    rng = np.random.default_rng(seed)
    infos = [ib]
    for t in range(steps):
        a = _press_actions(ib, rng, n, t)
        ob, rb, teb, trb, ib = venv.step(a)
        os_, rs, tes, trs, is_ = sync.step(a)
        where = f"step {t}"
        assert ob.dtype == np.float32 and np.array_equal(ob, os_), where
        assert rb.dtype == np.float64 and np.array_equal(rb, rs), where
        assert np.array_equal(teb, tes) and np.array_equal(trb, trs), where
        _assert_masked_equal(ib, is_, where)
        infos.append(ib)
        if mode == AutoresetMode.DISABLED and trb.any():
            ob, ib_reset = venv.reset(options={"reset_mask": trb})
            os_, is_ = sync.reset(options={"reset_mask": trs})
            assert np.array_equal(ob[trb], os_[trb])
            _assert_masked_equal(ib_reset, is_, f"{where} masked reset")
    venv.close()
    sync.close()
    return infos


@pytest.mark.parametrize(
    "kw",
    [
        {},  # material and angle drawn per episode and sub-env
        {"surface": "acrylic", "angle": 25.0},
        {"surface": "sponge", "angle": -30.0},
        {"surface": "file", "angle": 0.0},
    ],
)
def test_sub_envs_equal_single_envs_bit_for_bit_across_autoreset(kw):
    """NEXT_STEP: 3 sub-envs, 60-step episodes, 130 steps (two autoresets per sub-env); a
    short leash (12 mm), so that the pushes reach it."""
    infos = _run_both(3, 130, 60, config={"max_target_offset": 0.012}, **kw)
    # the run covers touchdown, lift-off and the leash (the comparison is not vacuous)
    assert any(i["contact_event"].any() for i in infos)
    assert any(i["separation_event"].any() for i in infos)
    offsets = [
        np.linalg.norm(i["target"] - RecordBatch.of(i, "truth").position[:, -1], axis=1)
        for i in infos[1:]
    ]
    assert max(o.max() for o in offsets) > 0.0115  # at the leash
    resets = [RecordBatch.of(i).count.tolist() for i in (infos[61], infos[122])]
    assert resets == [[1, 1, 1], [1, 1, 1]]


@pytest.mark.parametrize("mode", [AutoresetMode.SAME_STEP, AutoresetMode.DISABLED])
def test_other_autoreset_modes_match_sync_vector_env(mode):
    infos = _run_both(2, 30, 12, mode=mode, seed=9)
    if mode == AutoresetMode.SAME_STEP:
        ended = infos[12]
        assert ended["_final_obs"].all() and ended["_final_info"].all()
        assert RecordBatch.of(ended).count.tolist() == [1, 1]  # reset in the same step


@pytest.mark.parametrize(
    "kw",
    [
        {"config": {"ripple_std": 0.0, "force_noise_std": 0.0, "encoder_resolution": 0.0}},
        {"config": {"gravity_compensation": False, "probe_mass": 0.3}},  # the weight acts
        {"config": {"sensor_dt": 1e-2, "filter_cutoff": 20.0}},  # one sample per agent step
        {"config": {"physics_dt": 5e-4, "filter_order": 2, "materials": ("sponge",)}},
        {"config": {"angle_range": (-80.0, 80.0)}},  # steep surfaces, drawn per episode
        {"surface": Surface(friction=0.8, stiffness=1500.0, damping=2.0), "angle": 40.0},
    ],
)
def test_variants_match_sync_vector_env(kw):
    _run_both(4, 25, 10, seed=2, **kw)


def test_unseeded_resets_continue_the_generators_like_the_single_env():
    """Step noise is drawn ahead in chunks of 64 steps; a reset rewinds each generator to the
    draws used (resets at 7 and 19, then an autoreset 64 steps after the last)."""
    venv = _vec(2, max_episode_steps=64)
    envs = [gym.make(ID) for _ in range(2)]
    venv.reset(seed=21)
    for i, e in enumerate(envs):
        e.reset(seed=21 + i)
    a = np.random.default_rng(0).uniform(-1, 1, (100, 2, 2))
    for k in range(100):
        if k in (7, 19):
            obs, info = venv.reset()
            singles = [e.reset() for e in envs]
        elif k == 84:
            obs, *_, info = venv.step(a[k])
            singles = [e.reset() for e in envs]
        else:
            obs, *_, info = venv.step(a[k])
            singles = [e.step(a[k, i]) for i, e in enumerate(envs)]
        for i, out in enumerate(singles):
            assert np.array_equal(obs[i], out[0]), (k, i)
            assert RecordBatch.of(info)[i] == SensorBatch.of(out[-1]), (k, i)


def test_seeding_follows_gymnasium_vector_envs():
    venv = _vec(2)
    o_int, i_int = venv.reset(seed=5)
    o_list, _ = venv.reset(seed=[5, 6])
    assert np.array_equal(o_int, o_list)
    o_other, _ = venv.reset(seed=[6, 5])
    assert np.array_equal(o_other[0], o_int[1])
    single = gym.make(ID)
    o1, i1 = single.reset(seed=6)
    assert np.array_equal(o_int[1], o1) and i_int["material"][1] == i1["material"]
    a1 = venv.reset(seed=None)[1]["angle"]
    a2 = venv.reset(seed=None)[1]["angle"]
    assert not np.array_equal(a1, a2)  # unseeded resets continue the generators
    with pytest.raises(ValueError, match="num_envs=2"):
        venv.reset(seed=[1, 2, 3])


def test_vector_api_spaces_and_actions():
    venv = _vec(4)
    single = gym.make(ID).unwrapped
    assert isinstance(venv.unwrapped, gym.vector.VectorEnv)
    assert venv.single_observation_space == single.observation_space
    assert venv.single_action_space == single.action_space
    assert venv.observation_space.shape == (4, 8) and venv.action_space.shape == (4, 2)
    assert observation_layout(venv.unwrapped) == single.observation_layout
    obs, info = venv.reset(seed=0)
    assert venv.observation_space.contains(obs)
    assert info["_sensor"].all() and info["reward_terms"] == {}  # a reset has no terms
    obs, r, te, tr, info = venv.step(venv.action_space.sample())
    assert venv.observation_space.contains(obs) and r.shape == (4,) and r.dtype == np.float64
    assert te.dtype == np.bool_ and tr.dtype == np.bool_ and not te.any()
    assert set(info["reward_terms"]) == {"force", "_force", "speed", "_speed", "action", "_action"}
    terms = info["reward_terms"]
    np.testing.assert_allclose(terms["force"] + terms["speed"] + terms["action"], r)
    bad = np.zeros((4, 2))
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        venv.step(bad)
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="unknown reset option"):
        venv.reset(options={"human_params": {}})
    with pytest.raises(RuntimeError, match="reset"):
        _vec(1).step(np.zeros((1, 2)))
    # gymnasium's vector wrappers run on it: episode statistics after a truncation
    stats = gym.wrappers.vector.RecordEpisodeStatistics(_vec(2, max_episode_steps=3))
    stats.reset(seed=0)
    total = np.zeros(2)
    for _ in range(3):
        *_, r, _, tr, info = stats.step(np.zeros((2, 2), dtype=np.float32))
        total += r
    assert tr.all() and np.allclose(info["episode"]["r"], total)


BAD = [
    ({"config": {"p_gain": -1.0}}, "p_gain"),
    ({"config": {"p_gainn": 1.0}}, "unknown config"),
    ({"config": {"materials": ("wood",)}}, "materials"),
    ({"config": {"angle_range": (10.0, -10.0)}}, "angle_range"),
    ({"config": {"filter_cutoff": 300.0}}, "filter_cutoff"),
    ({"config": {"p_gain": 1e6}}, "unstable physics"),
    ({"surface": "wood"}, "surface"),
    ({"angle": 95.0}, "angle"),
]


@pytest.mark.parametrize(("kwargs", "match"), BAD)
def test_bad_config_raises_the_single_envs_error(kwargs, match):
    with pytest.raises(ValueError, match=match) as single:
        gym.make(ID, **kwargs)
    with pytest.raises(ValueError, match=match) as batched:
        _vec(2, **kwargs)
    assert str(batched.value) == str(single.value)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"num_envs": 0}, "num_envs"),
        ({"num_envs": 2, "max_episode_steps": 0}, "max_episode_steps"),
        ({"num_envs": 2, "autoreset_mode": "later"}, "autoreset_mode"),
        ({"num_envs": 2, "render_mode": "human"}, "render_mode"),
    ],
)
def test_bad_vector_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        BatchedSurfaceForceEnv(**kwargs)


@pytest.mark.filterwarnings("ignore:invalid value:RuntimeWarning")
def test_non_finite_state_names_the_sub_env():
    env = BatchedSurfaceForceEnv(num_envs=3)
    env.reset(seed=0)
    env._probes.V[:, 1] = np.inf  # a diverged probe
    with pytest.raises(NonFiniteStateError, match=r"sub-env\(s\) \[1\]"):
        env.step(np.zeros((3, 2)))


def test_render_draws_sub_env_zero_like_the_single_env():
    venv = _vec(2, render_mode="rgb_array", surface="sponge", angle=15.0)
    env = gym.make(ID, render_mode="rgb_array", surface="sponge", angle=15.0)
    venv.reset(seed=2)
    env.reset(seed=2)
    a = np.array([[0.2, -0.8], [0.0, 0.0]], dtype=np.float32)
    for _ in range(20):
        venv.step(a)
        env.step(a[0])
    frame, ref = venv.render(), env.render()
    assert frame.shape == ref.shape and np.array_equal(frame, ref)
    assert venv.unwrapped.render_view() == env.unwrapped.render_view()
    venv.close()
    env.close()


def test_row_dot_products_go_through_the_single_envs_blas_call():
    """The batched leash and reward take the stacked ``matmul`` of (1, 2) @ (2, 1), which is
    the single env's ``a @ b`` row for row on any BLAS. A row-wise ``(a * b).sum(1)`` is not
    guaranteed to be: where the BLAS dot fuses multiply and add it differs in the last bit
    (the machine this test runs on may or may not show it, so it is not asserted)."""
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(2000, 2)) * 0.03, rng.normal(size=(2000, 2))
    single = np.array([x @ y for x, y in zip(a, b, strict=True)])
    assert np.array_equal(np.matmul(a[:, None, :], b[:, :, None])[:, 0, 0], single)
