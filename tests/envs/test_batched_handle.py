"""Batched AdmittanceHandle: every sub-env reproduces the single env with the same seed."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import impenv  # noqa: F401
from impenv.contracts import HandleTruth, RecordBatch, SensorBatch
from impenv.envs.batched_handle import BatchedAdmittanceHandleEnv

ID = "impenv/AdmittanceHandle-v0"
# differences between the two come from numpy's SIMD transcendental functions on arrays of
# other lengths (two-link kinematics), amplified by the 1e5 N/m grasp: ~1e-8 N at most
RTOL, ATOL = 1e-7, 1e-6


def _vec(n, **kw):
    return gym.make_vec(ID, num_envs=n, vectorization_mode="vector_entry_point", **kw)


def _single_run(i, seed, actions, max_steps, **kw):
    """The single env driven as Gymnasium's NEXT_STEP autoreset drives sub-env ``i``."""
    env = gym.make(ID, max_episode_steps=max_steps, **kw)
    obs, info = env.reset(seed=seed + i)
    out = [(obs, 0.0, False, info)]
    pending = False
    for a in actions[:, i]:
        if pending:
            obs, info = env.reset()
            r, tr = 0.0, False
        else:
            obs, r, _, tr, info = env.step(a)
        pending = tr
        out.append((obs, r, tr, info))
    env.close()
    return out


def _assert_info_equal(single: dict, vec: dict, i: int, where: str) -> None:
    assert set(vec) - {k for k in vec if k.startswith("_")} == set(single), where
    for key, value in single.items():
        assert vec[f"_{key}"][i], (where, key)
        if key == "sensor":
            a, b = SensorBatch.of(single), RecordBatch.of(vec)[i]
            assert isinstance(b, SensorBatch)
            for f in ("t", "position", "velocity", "acceleration", "force", "excitation", "assist"):
                x, y = getattr(a, f), getattr(b, f)
                assert (x is None) == (y is None), (where, f)
                if x is not None:
                    np.testing.assert_allclose(y, x, rtol=RTOL, atol=ATOL, err_msg=f"{where} {f}")
        elif key == "truth":
            a, b = HandleTruth.of(single), RecordBatch.of(vec, "truth")[i]
            for f in ("x_d", "xdot_d", "force_true"):
                np.testing.assert_allclose(getattr(b, f), getattr(a, f), rtol=RTOL, atol=ATOL)
        elif isinstance(value, dict):
            for k2, v2 in value.items():
                np.testing.assert_allclose(vec[key][k2][i], v2, rtol=RTOL, atol=ATOL)
        else:
            np.testing.assert_allclose(
                vec[key][i], value, rtol=RTOL, atol=ATOL, err_msg=f"{where} {key}"
            )


@pytest.mark.parametrize("human", ["impedance", "two_link"])
def test_sub_envs_equal_single_envs_across_autoreset(human):
    """Sub-env i = single env reset(seed=s + i), step by step, through two NEXT_STEP resets."""
    n, steps, max_steps, seed = 3, 45, 20, 7
    actions = np.random.default_rng(0).uniform(-1.2, 1.2, (steps, n, 2)).astype(np.float32)
    venv = _vec(n, human=human, max_episode_steps=max_steps)
    assert isinstance(venv.unwrapped, BatchedAdmittanceHandleEnv)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    obs, info = venv.reset(seed=seed)
    vec = [(obs, np.zeros(n), np.zeros(n, bool), info)]
    for a in actions:
        obs, r, te, tr, info = venv.step(a)
        assert not te.any()
        vec.append((obs, r, tr, info))
    for i in range(n):
        single = _single_run(i, seed, actions, max_steps, human=human)
        for t, ((so, sr, st, si), (vo, vr, vt, vi)) in enumerate(zip(single, vec, strict=True)):
            where = f"sub-env {i} step {t}"
            assert vo.dtype == np.float32 and vo.shape == (n, 6)
            np.testing.assert_allclose(vo[i], so, rtol=1e-6, atol=1e-6, err_msg=where)
            np.testing.assert_allclose(vr[i], sr, rtol=1e-9, atol=1e-9, err_msg=where)
            assert vt[i] == st, where
            _assert_info_equal(si, vi, i, where)
    # the episode boundary was crossed: steps 21 and 42 are resets (one sample at t = 0)
    assert RecordBatch.of(vec[21][3]).count.tolist() == [1] * n
    assert vec[20][2].all() and vec[21][1].tolist() == [0.0] * n


def test_impedance_human_is_bit_identical():
    """The impedance human and the handle are numpy replays of pymunk's own update."""
    venv = _vec(2, max_episode_steps=30)
    obs, info = venv.reset(seed=3)
    env = gym.make(ID)
    o1, i1 = env.reset(seed=4)
    a = np.random.default_rng(1).uniform(-1, 1, (40, 2))
    for k in range(25):
        obs, r, *_, info = venv.step(np.stack([a[k], a[k]]))
        o1, r1, *_, i1 = env.step(a[k])
    assert np.array_equal(RecordBatch.of(info)[1].force, SensorBatch.of(i1).force)
    assert np.array_equal(obs[1], o1) and r[1] == r1


def test_excitation_and_no_human_match_single():
    cfg = {"excitation": {"kind": "multisine", "rms": 1.0, "band": (2.0, 15.0), "lines": 12}}
    noise = {"excitation": {"kind": "noise", "rms": 1.5, "band": (3.0, 20.0)}}
    for kw in ({"config": cfg}, {"config": noise, "human": "two_link"}, {"human": "none"}):
        actions = np.random.default_rng(2).uniform(-1, 1, (12, 2, 2))
        venv = _vec(2, max_episode_steps=8, **kw)
        obs, info = venv.reset(seed=11)
        vec = [(obs, 0, False, info)]
        for a in actions:
            obs, r, _, tr, info = venv.step(a)
            vec.append((obs, r, tr, info))
        for i in range(2):
            for t, (s, v) in enumerate(zip(_single_run(i, 11, actions, 8, **kw), vec, strict=True)):
                np.testing.assert_allclose(v[0][i], s[0], rtol=1e-6, atol=1e-6)
                _assert_info_equal(s[3], v[3], i, f"{kw} sub-env {i} step {t}")


def test_same_step_autoreset_reports_final_obs_and_resets_in_place():
    n, max_steps = 2, 5
    venv = _vec(n, max_episode_steps=max_steps, autoreset_mode="SameStep")
    assert venv.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    env = gym.make(ID, max_episode_steps=max_steps)
    obs, _ = venv.reset(seed=0)
    o1, _ = env.reset(seed=1)
    a = np.full((n, 2), 0.3, dtype=np.float32)
    for _k in range(max_steps):
        obs, r, _te, tr, info = venv.step(a)
        o1, r1, _, t1, i1 = env.step(a[1])
    assert tr.all() and t1
    assert info["_final_obs"].all()
    np.testing.assert_allclose(info["final_obs"][1], o1, atol=1e-6)
    np.testing.assert_allclose(r[1], r1, rtol=1e-9)
    final_sensor = RecordBatch.of(info["final_info"])[1]
    np.testing.assert_allclose(final_sensor.force, SensorBatch.of(i1).force, atol=1e-9)
    o_reset, i_reset = env.reset()
    np.testing.assert_allclose(obs[1], o_reset, atol=1e-6)
    assert RecordBatch.of(info).count.tolist() == [1, 1]
    np.testing.assert_allclose(RecordBatch.of(info)[1].force, SensorBatch.of(i_reset).force)


def test_disabled_autoreset_needs_masked_reset():
    venv = _vec(3, max_episode_steps=2, autoreset_mode=AutoresetMode.DISABLED)
    venv.reset(seed=0)
    a = np.zeros((3, 2), dtype=np.float32)
    venv.step(a)
    *_, tr, _ = venv.step(a)
    assert tr.all()
    with pytest.raises(RuntimeError, match="reset_mask"):
        venv.step(a)
    mask = np.array([True, False, True])
    _obs, info = venv.reset(options={"reset_mask": mask})
    assert info["_sensor"].tolist() == mask.tolist()
    with pytest.raises(RuntimeError, match=r"\[1\]"):
        venv.step(a)


def test_seeding_follows_gymnasium_vector_envs():
    venv = _vec(2)
    o_int, _ = venv.reset(seed=5)
    o_list, _ = venv.reset(seed=[5, 6])
    assert np.array_equal(o_int, o_list)
    o_other, _ = venv.reset(seed=[6, 5])
    assert np.array_equal(o_other[0], o_int[1])
    p1 = venv.reset(seed=None)[1]["human_params"]["stiffness"]
    p2 = venv.reset(seed=None)[1]["human_params"]["stiffness"]
    assert not np.array_equal(p1, p2)  # unseeded resets continue the generators
    with pytest.raises(ValueError, match="num_envs=2"):
        venv.reset(seed=[1, 2, 3])


def test_spaces_and_actions():
    venv = _vec(4)
    single = gym.make(ID).unwrapped
    assert venv.single_observation_space == single.observation_space
    assert venv.observation_space.shape == (4, 6) and venv.action_space.shape == (4, 2)
    obs, _ = venv.reset(seed=0)
    assert venv.observation_space.contains(obs)
    obs, r, te, tr, _ = venv.step(venv.action_space.sample())
    assert venv.observation_space.contains(obs) and r.shape == (4,) and r.dtype == np.float64
    assert te.dtype == np.bool_ and tr.dtype == np.bool_
    bad = np.zeros((4, 2))
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        venv.step(bad)
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((3, 2)))
    # clipping: |a| > 1 acts as |a| = 1
    v2 = _vec(1)
    v2.reset(seed=1)
    venv.reset(seed=1)
    o_big = venv.step(np.full((4, 2), 5.0))[0][0]
    o_one = v2.step(np.ones((1, 2)))[0][0]
    assert np.array_equal(o_big, o_one)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"num_envs": 0}, "num_envs"),
        ({"num_envs": 2, "config": {"robot_masss": 2.0}}, "unknown config"),
        ({"num_envs": 2, "human": "robot"}, "human"),
        ({"num_envs": 2, "max_episode_steps": 0}, "max_episode_steps"),
        ({"num_envs": 2, "autoreset_mode": "later"}, "autoreset_mode"),
    ],
)
def test_bad_arguments_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        BatchedAdmittanceHandleEnv(**kwargs)


def test_record_batch_contract():
    venv = _vec(2)
    _, info = venv.reset(seed=0)
    batch = RecordBatch.of(info)
    assert len(batch) == 2 and batch.position.shape == (2, 10, 2)
    assert batch.excitation is None
    with pytest.raises(AttributeError):
        _ = batch.no_such_field
    with pytest.raises(ValueError, match="RecordBatch"):
        RecordBatch.of({"sensor": batch[0]})
    with pytest.raises(RuntimeError, match="reset"):
        _vec(1).step(np.zeros((1, 2)))


@pytest.mark.parametrize("human", ["impedance", "two_link"])
def test_render_draws_sub_env_zero_like_the_single_env(human):
    venv = _vec(2, human=human, render_mode="rgb_array")
    env = gym.make(ID, human=human, render_mode="rgb_array")
    venv.reset(seed=2)
    env.reset(seed=2)
    a = np.array([[0.5, -0.2], [0.0, 0.0]], dtype=np.float32)
    for _ in range(5):
        venv.step(a)
        env.step(a[0])
    frame, ref = venv.render(), env.render()
    assert frame.shape == ref.shape == (500, 500, 3)
    assert np.array_equal(frame, ref)
    venv.close()
    env.close()


def test_unseeded_reset_mid_episode_continues_like_the_single_env():
    """Step noise is drawn ahead in chunks; a reset rewinds each generator to the draws used
    (resets at 7 and 19 steps, then an autoreset after a chunk's 64 steps)."""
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
        elif k == 84:  # 64 steps after the reset at 19: the NEXT_STEP autoreset
            obs, *_, info = venv.step(a[k])
            singles = [e.reset() for e in envs]
        else:
            obs, *_, info = venv.step(a[k])
            singles = [e.step(a[k, i]) for i, e in enumerate(envs)]
        for i, out in enumerate(singles):
            np.testing.assert_allclose(obs[i], out[0], rtol=1e-6, atol=1e-7)
            np.testing.assert_allclose(
                RecordBatch.of(info)[i].force, SensorBatch.of(out[-1]).force, rtol=1e-9
            )


def test_two_link_autoreset_does_not_depend_on_object_hashes(monkeypatch):
    """Reset arms leave the shared space in creation order: the constraint solver's results
    must not follow a set's iteration order (object addresses, different in every process).
    Both hash orders of the shoulder and elbow joints give the same trajectory."""
    import pymunk

    def run(shoulder_first: bool) -> np.ndarray:
        monkeypatch.setattr(
            pymunk.Constraint,
            "__hash__",
            lambda c: 1 + ((c.a.body_type == pymunk.Body.STATIC) != shoulder_first),
        )
        env = BatchedAdmittanceHandleEnv(num_envs=3, human="two_link", max_episode_steps=4)
        env.reset(seed=3)
        actions = np.random.default_rng(0).uniform(-1, 1, (30, 3, 2))
        return np.array([RecordBatch.of(env.step(a)[-1]).force for a in actions])

    assert np.array_equal(run(True), run(False), equal_nan=True)


def test_render_view_maps_sub_env_zero_to_where_its_handle_is_drawn():
    """render_view() is the single env's world-to-pixel map (two-link: the view includes the
    arm); the handle of sub-env 0, not of sub-env 1, sits at its pixel."""
    from impenv.envs.rendering import HANDLE_COLORS, HANDLE_RADIUS

    venv = BatchedAdmittanceHandleEnv(num_envs=2, human="none", path="circle")
    single = gym.make(ID, human="none", path="circle").unwrapped
    assert venv.render_view() == single.render_view()
    arm = BatchedAdmittanceHandleEnv(num_envs=1, human="two_link")
    sx, sy = arm.config["shoulder"]
    x0, x1, y0, y1 = arm.render_view().bounds
    assert x0 < sx < x1 and y0 < sy < y1

    venv = BatchedAdmittanceHandleEnv(
        num_envs=2, human="none", path="circle", render_mode="rgb_array"
    )
    venv.reset(seed=0)
    for _ in range(40):  # no human: the handles go where their (opposite) actions push them
        obs, *_ = venv.step(np.array([[0.5, 0.5], [-0.5, -0.5]]))
    view, frame = venv.render_view(), venv.render()
    assert frame.shape == (view.size[1], view.size[0], 3)
    pos0, pos1 = obs[0, 0:2].astype(float), obs[1, 0:2].astype(float)
    assert np.linalg.norm(pos0 - pos1) > 0.05
    off = 0.6 * HANDLE_RADIUS * np.array([1.0, -1.0]) / np.sqrt(2.0)  # beside the assist arrow
    for p in (pos0 + off, pos0 - off):
        col, row = view.pixel(p)
        assert tuple(frame[row, col]) == HANDLE_COLORS["handle"]
    col, row = view.pixel(pos1 + off)
    assert tuple(frame[row, col]) != HANDLE_COLORS["handle"]
    from agents.video import render_view

    assert render_view(venv) == {"bounds": tuple(view.bounds), "size": tuple(view.size)}
    venv.close()


def test_every_human_has_a_batched_counterpart():
    """A human added to the registry without a batched class fails here (and the vector env
    names the missing one instead of failing later)."""
    from impenv.envs.batched_handle.humans import BATCHED_HUMANS
    from impenv.envs.humans import HUMANS

    assert set(BATCHED_HUMANS) == set(HUMANS)
    for name, cls in BATCHED_HUMANS.items():
        assert cls.kind == name
