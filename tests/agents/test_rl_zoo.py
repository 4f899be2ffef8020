"""The rl-zoo3 hyperparameter file drives rl_zoo3's own training script on impenv."""

import subprocess
import sys
from pathlib import Path

import pytest

HYPERPARAMS = Path(__file__).resolve().parents[2] / "agents" / "hyperparams" / "ppo.yml"


@pytest.mark.slow
def test_rl_zoo3_trains_and_saves_a_ppo_model(tmp_path):
    cmd = [
        sys.executable, "-m", "rl_zoo3.train", "--algo", "ppo",
        "--env", "impenv/AdmittanceHandle-v0", "--gym-packages", "impenv",
        "--conf-file", str(HYPERPARAMS), "-n", "2048", "--eval-freq", "-1",
        "-f", str(tmp_path), "--seed", "0",
    ]  # fmt: skip
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    run_dir = tmp_path / "ppo" / "impenv-AdmittanceHandle-v0_1"
    assert (run_dir / "impenv-AdmittanceHandle-v0.zip").is_file()
    assert (run_dir / "impenv-AdmittanceHandle-v0" / "config.yml").is_file()
