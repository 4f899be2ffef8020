"""impenv-eval end to end on tiny settings, and its handling of bad input."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from agents.evaluate import main

HANDLE = "impenv/AdmittanceHandle-v0"


def test_passive_eval_writes_metrics_json_and_csv(tmp_path, capsys):
    rc = main(
        [
            "--env",
            HANDLE,
            "--policy",
            "passive",
            "--episodes",
            "2",
            "--max-steps",
            "30",
            "--env-kwargs",
            '{"human": "impedance"}',
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    out = capsys.readouterr().out
    assert "human effort" in out and "±" in out
    data = json.loads((tmp_path / "metrics.json").read_text())
    assert len(data["episodes"]) == 2 and [e["seed"] for e in data["episodes"]] == [0, 1]
    efforts = [e["human_effort"] for e in data["episodes"]]
    assert data["summary"]["human_effort"] == pytest.approx(np.mean(efforts))
    assert data["summary"]["deviation"] > 0.0
    assert data["summary"]["assistive_work"]["mean"] == 0.0  # passive: no assistive force
    rows = (tmp_path / "metrics.csv").read_text().strip().splitlines()
    assert len(rows) == 3 and rows[0].startswith("episode,seed,human_effort")


def test_oracle_plot_and_video(tmp_path, capsys):
    rc = main(
        [
            "--env",
            HANDLE,
            "--policy",
            "oracle",
            "--max-steps",
            "24",
            "--plot",
            "--video",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    for name in ("trajectory.png", "forces.png", "episode.gif", "episode.mp4"):
        assert (tmp_path / name).stat().st_size > 1000, name
    import imageio.v2 as imageio

    frames = imageio.mimread(tmp_path / "episode.gif")
    assert len(frames) == 7  # reset frame + every 4th of 24 steps
    assert not np.array_equal(frames[0], frames[-1])
    from PIL import Image

    with Image.open(tmp_path / "episode.gif") as gif:
        gif.seek(1)
        assert gif.info["duration"] == 40  # ms: every 4th 10 ms step, played in real time


def test_intention_eval_plots_estimates(tmp_path):
    rc = main(
        [
            "--env",
            HANDLE,
            "--policy",
            "intention",
            "--max-steps",
            "30",
            "--plot",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    assert (tmp_path / "estimates.png").stat().st_size > 1000


def test_surface_force_eval(tmp_path, capsys):
    rc = main(
        [
            "--env",
            "impenv/SurfaceForce-v0",
            "--policy",
            "surface_force",
            "--max-steps",
            "150",
            "--env-kwargs",
            '{"surface": "acrylic", "angle": 0.0}',
            "--plot",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    assert "normal-force RMS error" in capsys.readouterr().out
    summary = json.loads((tmp_path / "metrics.json").read_text())["summary"]
    assert summary["normal_force_rms_error"] < 0.1  # 1.5 s episode, scored after settling
    assert (tmp_path / "estimates.png").is_file()


def test_sliding_probe_has_no_set_point_errors(tmp_path):
    assert main(["--env", "impenv/SlidingProbe-v0", "--out", str(tmp_path)]) == 0
    rec = json.loads((tmp_path / "metrics.json").read_text())["episodes"][0]
    assert np.isnan(rec["normal_force_rms_error"]) and rec["contact_fraction"] > 0.0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--env", "impenv/NoSuchEnv-v0"], "NoSuchEnv"),
        (["--policy", "teleport"], "unknown policy 'teleport'"),
        (["--policy", "sb3:/nonexistent/model.zip"], "model file not found"),
        (["--env-kwargs", "{not json"], "--env-kwargs is not valid JSON"),
        (["--env-kwargs", "[1, 2]"], "must be a JSON object"),
        (["--env-kwargs", '{"human": "robot"}'], "human"),
        (["--policy", "intention", "--policy-kwargs", '{"stifness": 1}'], "stifness"),
        (["--max-steps", "0"], "--max-steps"),
        (["--env", "impenv/SurfaceForce-v0", "--policy", "intention"], "AdmittanceHandle"),
        (["--policy", "surface_force"], "SurfaceForce-v0"),
        (["--env", "impenv/AdmitanceHandle-v0"], "did you mean impenv/AdmittanceHandle-v0?"),
        (["--env", "CartPole-v1"], "is not an impenv environment"),
        (["--episodes", "0"], "--episodes must be >= 1"),
        (["--seed", "-1"], "--seed must be >= 0"),
        (["--video", "--frame-every", "0"], "--frame-every must be >= 1"),
        (["--policy", "zoo:/nonexistent/ppo"], "model file not found"),
        (["--policy", "intension"], "did you mean intention?"),
        (["--env-kwargs", '{"render_mode": "human"}'], "use --video"),
        (["--dataset", "no version"], "not a Minari dataset id"),
        (["--dataset", "impenv/handle"], "name-vN"),
    ],
)
def test_bad_input_exits_nonzero_with_one_line(args, message, capsys):
    assert main([*args, "--max-steps", "2"] if "--max-steps" not in args else args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("impenv-eval: error:") and message in err
    assert len(err.splitlines()) == 1


def test_cli_subprocess_has_no_traceback():
    env = {**os.environ, "SDL_VIDEODRIVER": "dummy"}
    proc = subprocess.run(
        [sys.executable, "-m", "agents.evaluate", "--policy", "sb3:missing.zip"],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        "impenv-eval: error: model file not found: missing.zip"
    )


def test_single_episode_prints_no_spread(capsys):
    assert main(["--max-steps", "5"]) == 0
    out = capsys.readouterr().out
    assert "value (1 episode)" in out and "±" not in out


def _forbid_work(monkeypatch):
    def fail(*args, **kwargs):
        raise AssertionError("evaluation ran before the arguments were checked")

    monkeypatch.setattr("agents.evaluate.evaluate", fail)


def test_out_under_a_file_is_refused_before_any_work(tmp_path, monkeypatch, capsys):
    _forbid_work(monkeypatch)
    blocker = tmp_path / "file.txt"
    blocker.write_text("x")
    for out in (blocker, blocker / "sub" / "dir"):
        assert main(["--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--out" in err[0] and "give" in err[0]
    assert main(["--plot", "--out", str(blocker / "x")]) == 2
    assert not (tmp_path / "impenv-eval-out").exists()


def test_out_dir_that_fails_to_write_exits_2_without_traceback(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr("agents.evaluate.check_out_dir", lambda out: None)  # a check that misses

    def denied(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr("agents.evaluate.write_outputs", denied)
    assert main(["--max-steps", "2", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"impenv-eval: error: cannot write to --out {tmp_path / 'o'}: Permission denied"]


def test_every_option_has_help_and_default_and_the_epilog_lists_the_outputs():
    from agents.evaluate import build_parser

    parser = build_parser()
    for action in parser._actions:
        if action.dest == "help":
            continue
        assert action.help and len(action.help) > 15, action.dest
    text = parser.format_help()
    assert text.count("(default:") == len(parser._actions) - 1
    for name in ("metrics.json", "metrics.csv", "trajectory.png", "forces.png", "estimates.png"):
        assert name in text
    for name in ("episode.gif", "episode.mp4", "MINARI_DATASETS_PATH", "minari.load_dataset"):
        assert name in text


@pytest.mark.parametrize("flag", [True, False])
def test_trust_pickle_reaches_the_policy_loader(flag, monkeypatch):
    import agents.evaluate as ev

    seen = {}
    real = ev.build_policy

    def spy(spec, env, policy_kwargs=None, wrapper_kwargs=None, **kwargs):
        seen.update(kwargs)
        return real(spec, env, policy_kwargs, wrapper_kwargs)

    monkeypatch.setattr(ev, "build_policy", spy)
    args = ["--max-steps", "2", *(["--trust-pickle"] if flag else [])]
    assert main(args) == 0
    assert seen == ({"trust_pickle": True} if flag else {})
