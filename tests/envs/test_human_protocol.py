"""The Human protocol: a third human is one class plus one registry line; config tables."""

import warnings
from typing import ClassVar

import numpy as np
import pymunk
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

from impenv.contracts import HandleTruth, SensorBatch, concatenate
from impenv.envs import humans
from impenv.envs.admittance_handle import CONFIG_TABLE, AdmittanceHandleEnv
from impenv.envs.config import Param, Real


class SpringHuman(humans.Human):
    """Toy human: a massless hand point pinned to x_d (the grasp spring pulls the handle)."""

    kind = "spring"
    param_keys = ("offset",)
    config_table: ClassVar[dict[str, Param]] = {
        "spring_offset": Param(0.0, Real(-0.01, 0.01), "m, constant hand offset")
    }

    def sample_params(self, rng, overrides):
        humans.check_param_keys(overrides, self.param_keys)
        return {"offset": float(overrides.get("offset", self.cfg["spring_offset"]))}

    def hand_bounds(self, params):
        return 1.0, 0.0, 0.0  # a 1 kg hand anchored by nothing (stability check input)

    def build(self, space, params, x0, v0, dt, handle=None):
        self.params = params
        self.body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        self.body.position = tuple(np.asarray(x0) + params["offset"])
        space.add(self.body)

    def prepare(self, xd, vd, ad, w):
        self._xd, self._vd = xd.tolist(), vd.tolist()

    def hand_state(self):
        x, y = self.body.position
        vx, vy = self.body.velocity
        return x, y, vx, vy

    def actuate(self, k, hand, fcx, fcy):
        off = self.params["offset"]
        self.body.position = (self._xd[k][0] + off, self._xd[k][1] + off)
        self.body.velocity = tuple(self._vd[k])

    def impedance_matrices(self):
        return np.zeros((2, 2)), np.zeros((2, 2)), np.diag([1e5, 1e5])


@pytest.fixture
def spring_registered(monkeypatch):
    monkeypatch.setitem(humans.HUMANS, "spring", SpringHuman)  # the one registry line


def test_a_third_human_is_one_class_plus_one_registry_line(spring_registered):
    env = AdmittanceHandleEnv(human="spring", config={"spring_offset": 0.002})
    assert env.config["spring_offset"] == 0.002
    assert set(AdmittanceHandleEnv.default_config("spring")) == set(CONFIG_TABLE) | {
        "spring_offset"
    }
    _, info = env.reset(seed=0)
    batches, truths = [], []
    for _ in range(300):
        *_, info = env.step(np.zeros(2))
        batches.append(SensorBatch.of(info))
        truths.append(HandleTruth.of(info))
    s, tr = concatenate(batches), concatenate(truths)
    # the handle follows the pinned hand: x ≈ x_d + offset after the transient
    np.testing.assert_allclose(s.position[-1000:], tr.x_d[-1000:] + 0.002, atol=5e-4)
    np.testing.assert_array_equal(info["human_stiffness_matrix"], np.diag([1e5, 1e5]))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(AdmittanceHandleEnv(human="spring"), skip_render_check=True)
    with pytest.raises(ValueError, match="spring_offset"):
        AdmittanceHandleEnv(human="spring", config={"spring_offset": 1.0})


def test_env_never_branches_on_the_human_name():
    """No comparison in the env's code against a registered human's name."""
    import ast
    import inspect

    import impenv.envs.admittance_handle as module

    names = set(humans.HUMANS)
    for node in ast.walk(ast.parse(inspect.getsource(module))):
        if isinstance(node, ast.Compare):
            sides = (node.left, *node.comparators)
            consts = [c.value for c in sides if isinstance(c, ast.Constant)]
            assert not names & set(consts), ast.unparse(node)


def test_human_keys_live_in_the_human_tables():
    assert "u_cns" not in CONFIG_TABLE and "neural_noise" not in CONFIG_TABLE
    two_link = AdmittanceHandleEnv.default_config("two_link")
    assert {"u_cns", "handle_model", "shoulder", "neural_noise"} <= set(two_link)
    assert "u_cns" not in AdmittanceHandleEnv.default_config("impedance")
    # the env's config still accepts the human's keys, merged
    env = AdmittanceHandleEnv(human="two_link", config={"u_cns": 30.0, "robot_damping": 8.0})
    assert env.config["u_cns"] == 30.0 and env.human.cfg["u_cns"] == 30.0
    with pytest.raises(ValueError, match=r"'u_cns' belongs to human \['two_link'\]"):
        AdmittanceHandleEnv(human="impedance", config={"u_cns": 30.0})


def test_actuate_uses_the_hand_state_passed_in():
    """The arm's torques depend on the hand state argument, not on a cached value."""
    env = AdmittanceHandleEnv(human="two_link", config={"neural_noise": 0.0})
    env.reset(seed=0)
    env.step(np.zeros(2))
    arm = env.human
    hand = arm.hand_state()
    arm.actuate(0, hand, 0.0, 0.0)
    t_true = arm.muscle
    moved = (*hand[:4], hand[4] + 0.1, *hand[5:])
    arm.actuate(0, moved, 0.0, 0.0)
    assert arm.muscle != t_true
