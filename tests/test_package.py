"""Package-level contracts: registration, layering (estimators never see gymnasium/pymunk, the
shared checks see neither side)."""

import ast
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest

import impenv


def _modules_after_import(module: str) -> set[str]:
    code = f"import sys, {module}; print('\\n'.join(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return set(out.stdout.split())


@pytest.mark.parametrize("env_id", impenv.ENV_IDS)
def test_envs_are_registered(env_id):
    assert env_id in gym.registry


def test_make_without_import_uses_module_prefix():
    code = (
        "import gymnasium as gym; env = gym.make('impenv:impenv/AdmittanceHandle-v0');"
        "env.reset(seed=0); print(env.spec.id)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "impenv/AdmittanceHandle-v0"


@pytest.mark.parametrize(
    "module",
    ["impenv.estimators.gp", "impenv.estimators.perception", "impenv.estimators.identification"],
)
def test_estimators_import_neither_gymnasium_nor_pymunk(module):
    # ``import impenv`` itself registers the envs with gymnasium; the estimators add nothing of
    # gymnasium's and never load pymunk, so they run on logged data without the simulators.
    added = _modules_after_import(module) - _modules_after_import("impenv")
    assert not any(m.split(".")[0] in ("gymnasium", "pymunk", "pygame") for m in added)
    assert "pymunk" not in _modules_after_import(module)


@pytest.mark.parametrize(
    "module",
    [
        "impenv.envs.admittance_handle",
        "impenv.envs.sliding_probe",
        "impenv.envs.surface_force",
        "impenv.envs.batched_handle",
    ],
)
def test_envs_do_not_import_estimators(module):
    loaded = _modules_after_import(module)
    assert not any(m.startswith("impenv.estimators") for m in loaded)
    assert "torch" not in loaded


def test_shared_checks_import_only_the_standard_library_and_numpy():
    """impenv._checks is the neutral layer under envs and estimators: it loads neither
    simulator nor either side (checked on the loaded modules and on its import statements)."""
    added = _modules_after_import("impenv._checks") - _modules_after_import("impenv")
    assert added == {"impenv._checks"}
    tree = ast.parse(Path(impenv.__file__).with_name("_checks.py").read_text())
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    roots = {name.split(".")[0] for name in imported}
    assert roots <= set(sys.stdlib_module_names) | {"__future__", "numpy"}, roots


@pytest.mark.parametrize("name", sorted(impenv._EXPORTS))
def test_public_api_resolves(name):
    assert getattr(impenv, name).__name__ == name


def test_unknown_attribute_raises():
    with pytest.raises(AttributeError, match="no_such_thing"):
        impenv.no_such_thing  # noqa: B018


@pytest.mark.parametrize("env_id", ["impenv/AdmittanceHandle-v0", "impenv/SurfaceForce-v0"])
def test_reward_threshold_is_out_of_reach_of_the_passive_policy(env_id):
    """The registered threshold (a scripted controller's return) is a real bar: a full episode
    with zero action scores below it."""
    import numpy as np

    env = gym.make(env_id)
    threshold = env.spec.reward_threshold
    assert threshold is not None and threshold < 0
    env.reset(seed=0)
    total, done = 0.0, False
    while not done:
        _, r, term, trunc, _ = env.step(np.zeros(2, dtype=np.float32))
        total += r
        done = term or trunc
    assert total < threshold
    assert gym.spec("impenv/SlidingProbe-v0").reward_threshold is None
