"""Fuzz suite: hostile configs, reset options and action sequences give a clean ValueError or
TypeError, or finite outputs inside the spaces — nothing else (no NaN, no other exception)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from impenv.contracts import SensorBatch
from impenv.envs.admittance_handle import AdmittanceHandleEnv
from impenv.envs.sliding_probe import SlidingProbeEnv
from impenv.envs.surface_force import SurfaceForceEnv

HOSTILE = (0.0, -1.0, 1e300, -1e300, math.nan, math.inf, "x", None, True, (1.0, 2.0, 3.0))


def _values(default: Any) -> st.SearchStrategy:
    """Values around a default: scaled by powers of ten, hostile ones, the default itself."""
    if isinstance(default, bool):
        return st.sampled_from([True, False, 1, "yes"])
    if isinstance(default, int):
        return st.sampled_from([default, 0, 1, 2, 7, 8, 9, -1, 10**6, 2.5, "4"])
    if isinstance(default, float) or (
        isinstance(default, tuple) and all(isinstance(v, float) for v in default)
    ):
        arr = np.asarray(default, dtype=float)
        scaled = st.sampled_from([1e-6, 1e-3, 0.1, 0.5, 0.9, 1.0, 1.1, 2.0, 10.0, 1e3, 1e6]).map(
            lambda f: (arr * f).tolist() if arr.ndim else float(arr * f)
        )
        return st.one_of(scaled, scaled, scaled, st.sampled_from(HOSTILE))
    return st.sampled_from([default, *HOSTILE])


def _config(defaults: dict[str, Any], extra: dict[str, st.SearchStrategy]) -> st.SearchStrategy:
    keys = sorted(set(defaults) | set(extra))
    entries = {k: extra[k] if k in extra else _values(defaults[k]) for k in keys}
    return st.lists(st.sampled_from(keys), max_size=3, unique=True).flatmap(
        lambda chosen: st.fixed_dictionaries({k: entries[k] for k in chosen})
    )


EXCITATION = st.one_of(
    st.none(),
    st.fixed_dictionaries(
        {},
        optional={
            "kind": st.sampled_from(["multisine", "noise", "chirp"]),
            "rms": st.sampled_from([0.0, 1.0, 5.0, 20.0, 1e3, -1.0, math.nan]),
            "band": st.sampled_from([(2.0, 15.0), (0.05, 400.0), (0.0, 1.0), (5.0, 2.0)]),
            "lines": st.sampled_from([1, 12, 500, 0, 2.5]),
            "start": st.sampled_from([0.0, 0.05, -1.0]),
            "stop": st.sampled_from([None, 0.1, 0.0, math.inf]),
        },
    ),
    st.sampled_from(["multisine", 1.0]),
)

ACTIONS = st.lists(
    st.one_of(
        st.tuples(st.floats(-3.0, 3.0, allow_nan=False), st.floats(-3.0, 3.0, allow_nan=False)),
        st.sampled_from([(1.0, 1.0), (-1.0, 1.0), (1e300, -1e300), (math.nan, 0.0)]),
    ),
    min_size=1,
    max_size=12,
)


@st.composite
def handle_case(draw) -> dict[str, Any]:
    human = draw(st.sampled_from(["impedance", "two_link", "none"]))
    cfg = draw(_config(AdmittanceHandleEnv.default_config(human), {"excitation": EXCITATION}))
    params: dict[str, st.SearchStrategy] = {
        "impedance": {
            "mass": _values(1.5),
            "damping": _values((10.0, 12.0)),
            "stiffness": _values((120.0, 150.0)),
            "ff_error": _values(0.05),
            "noise": _values(0.02),
        },
        "two_link": {"u_cns": _values(50.0), "ff_error": _values(0.05), "noise": _values(0.02)},
        "none": {},
    }[human]
    hp = draw(st.fixed_dictionaries({}, optional=params))
    options = draw(st.sampled_from([None, {"human_params": hp}, {"bogus": 1}]))
    return {
        "make": lambda: AdmittanceHandleEnv(
            human=human,
            preset=draw(st.sampled_from(["low", "high"])),
            path=draw(st.sampled_from(["paper", "circle", "flower"])),
            config=cfg,
        ),
        "options": options,
        "actions": draw(ACTIONS),
    }


@st.composite
def probe_case(draw) -> dict[str, Any]:
    cls = draw(st.sampled_from([SlidingProbeEnv, SurfaceForceEnv]))
    cfg = draw(_config(cls.default_config(), {}))
    surface = draw(st.sampled_from([None, "acrylic", "file", "sponge", "glass"]))
    angle = draw(st.sampled_from([None, 0.0, 30.0, -60.0, 89.0, 90.0, math.nan]))
    if cls is SlidingProbeEnv:
        surface = surface or "acrylic"
        angle = 0.0 if angle is None else angle
    return {
        "make": lambda: cls(surface=surface, angle=angle, config=cfg),
        "options": draw(st.sampled_from([None, {"bogus": 1}])),
        "actions": draw(ACTIONS),
    }


CLEAN = (ValueError, TypeError)
SETTINGS = settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


def _finite_info(info: dict) -> None:
    for name, arr in SensorBatch.of(info).as_dict().items():
        assert np.all(np.isfinite(arr)), name
    for key in ("force_true", "x_d", "human_stiffness_matrix", "target", "surface_normal"):
        if key in info:
            assert np.all(np.isfinite(info[key])), key


def run_case(case: dict) -> str:
    """'rejected' (clean error), or 'ran' after checking every output; raises otherwise."""
    try:
        env = case["make"]()
        obs, info = env.reset(seed=0, options=case["options"])
    except CLEAN:
        return "rejected"
    assert env.observation_space.contains(obs)
    _finite_info(info)
    for action in case["actions"]:
        try:
            obs, reward, _, _, info = env.step(np.asarray(action))
        except CLEAN:
            assert not np.all(np.isfinite(action)), action  # only bad actions are refused
            continue
        assert env.observation_space.contains(obs), obs
        assert np.isfinite(reward), reward
        _finite_info(info)
    env.close()
    return "ran"


@SETTINGS
@given(handle_case())
def test_fuzz_admittance_handle(case):
    run_case(case)


@SETTINGS
@given(probe_case())
def test_fuzz_probe_envs(case):
    run_case(case)
