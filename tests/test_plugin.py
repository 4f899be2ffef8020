"""The env ids resolve in a fresh interpreter that never imports impenv (the .pth hook)."""

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import impenv

ROOT = Path(__file__).resolve().parents[1]


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd="/"
    )


def test_every_id_makes_without_importing_impenv():
    ids = list(impenv.ENV_IDS)
    code = (
        "import sys, gymnasium as gym\n"
        f"for i in {ids!r}:\n"
        "    env = gym.make(i); env.reset(seed=0)\n"
        "    env.step(env.action_space.sample()); env.close()\n"
        "print('ok', sorted(m for m in sys.modules if m == 'impenv'))\n"
    )
    res = _run(code)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "ok ['impenv']"
    assert "warn" not in res.stderr.lower(), res.stderr


def test_interpreter_start_imports_neither_gymnasium_nor_impenv():
    res = _run("import sys; print(sorted(m for m in ('gymnasium', 'impenv') if m in sys.modules))")
    assert res.returncode == 0 and res.stdout.strip() == "[]", res.stdout + res.stderr


def test_import_order_registers_once():
    res = _run(
        "import warnings; warnings.simplefilter('error')\n"
        "import impenv, gymnasium as gym\n"
        "assert sum(k.startswith('impenv/') for k in gym.registry) == len(impenv.ENV_IDS)\n"
    )
    assert res.returncode == 0, res.stderr


@pytest.mark.slow
def test_wheel_ships_the_hook(tmp_path):
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp_path),
            str(ROOT),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    (wheel,) = tmp_path.glob("impenv-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert "impenv-gym.pth" in names and "_impenv_gym.py" in names
