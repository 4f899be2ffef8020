"""Figures and videos of evaluation episodes: titles, labelled axes, legends that cover no data,
the deviation panels in mm, the split of long episodes, annotated video frames (GIF and MP4)."""

import re
import subprocess
import sys

import gymnasium as gym
import matplotlib.pyplot as plt
import numpy as np
import pytest

import impenv  # noqa: F401
from agents import plotting, video
from agents.evaluate import describe_variant, evaluate, run_episode
from agents.metrics import handle_samples
from agents.policies import build_policy
from impenv.contracts import HandleTruth, SensorBatch

HANDLE = "impenv/AdmittanceHandle-v0"
UNIT = re.compile(r"\(([^()]+)\)\s*$")


def _episode(env_id, policy, steps, env_kwargs=None, render_every=0, seed=0):
    kwargs = dict(env_kwargs or {})
    if render_every:
        kwargs["render_mode"] = "rgb_array"
    env = gym.make(env_id, **kwargs)
    pol, env = build_policy(policy, env)
    ep = run_episode(env, pol, seed, steps, render_every, {"env_id": env_id, "policy": policy})
    ep.meta["variant"] = describe_variant(env, ep.infos[0])
    config = dict(env.unwrapped.config)
    env.close()
    return ep, config


def figure_problems(fig, ep):
    """What a reader would miss in ``fig``: title words, axis labels with units, legends (all
    labelled artists listed, none over any axes)."""
    problems = []
    title = fig._suptitle.get_text() if fig._suptitle is not None else ""
    words = [ep.meta["env_id"], f"policy {ep.meta['policy']}", f"seed {ep.seed}"]
    words += [w.strip() for w in ep.meta["variant"].split(",")]
    problems += [f"title lacks {w!r}" for w in words if w not in title]
    axes = fig.get_axes()
    columns = {}
    for ax in axes:
        if not UNIT.search(ax.get_ylabel()):
            problems.append(f"ylabel without unit: {ax.get_ylabel()!r}")
        pos = ax.get_position()
        columns.setdefault(round(pos.x0, 2), []).append(ax)
    for col in columns.values():
        lowest = min(col, key=lambda a: a.get_position().y0)
        if not UNIT.search(lowest.get_xlabel()):
            problems.append(f"bottom xlabel without unit: {lowest.get_xlabel()!r}")
    legends = [ax.get_legend() for ax in axes if ax.get_legend() is not None]
    if not legends:
        problems.append("no legend")
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    listed = {t.get_text() for lg in legends for t in lg.get_texts()}
    for ax in axes:
        for artist in [*ax.lines, *ax.collections]:
            label = artist.get_label()
            if label and not label.startswith("_") and label not in listed:
                problems.append(f"artist {label!r} not in any legend")
        box = ax.get_window_extent(renderer)
        for lg in legends:
            if lg.get_window_extent(renderer).overlaps(box):
                problems.append(f"legend over the axes {ax.get_ylabel()!r}")
    return problems


def test_windows_split_long_episodes_by_repetition():
    assert plotting.windows(5.0, 9.6) == [(0.0, 5.0)]
    assert plotting.windows(11.0, 9.6) == [(0.0, 11.0)]  # up to 1.2 periods: one window
    assert plotting.windows(12.0, 9.6) == [(0.0, 9.6), (9.6, 12.0)]
    assert len(plotting.windows(3 * 9.6 + 1e-6, 9.6)) == 3  # float end of a 3-repetition run
    w = plotting.windows(10 * 1.0, 1.0, max_rows=4)
    assert w == [(0.0, 1.0), (1.0, 2.0), (2.0, 3.0), (9.0, 10.0)]  # first ones and the last
    assert plotting.windows(5.0, None) == [(0.0, 5.0)]


@pytest.fixture(scope="module")
def intention_episode():
    return _episode(HANDLE, "intention", 60, {"human": "two_link", "preset": "high"})


def test_handle_figures_are_readable(intention_episode):
    ep, config = intention_episode
    figs = plotting.episode_figures(ep, config)
    assert set(figs) == {"trajectory.png", "forces.png", "estimates.png"}
    for name, fig in figs.items():
        assert figure_problems(fig, ep) == [], name
    assert "two_link" in figs["forces.png"]._suptitle.get_text()
    plotting.close_all(figs)


def test_trajectory_shows_the_deviation_in_mm(intention_episode):
    ep, config = intention_episode
    figs = plotting.episode_figures(ep, config)
    axes = figs["trajectory.png"].get_axes()
    dev = [a for a in axes if a.get_ylabel().endswith("x − x_d (mm)")]
    est = [a for a in axes if a.get_ylabel().endswith("x̂_d − x_d (mm)")]
    assert len(dev) == 1 and len(est) == 1
    s = handle_samples(ep)
    for k, line in enumerate(dev[0].lines[:2]):  # x and y components, per sensor sample
        np.testing.assert_allclose(line.get_ydata(), 1e3 * (s["position"][:, k] - s["x_d"][:, k]))
    # the intention error: position + (x̂_d − x) block − true x_d, by layout name, in mm
    xd = np.array([i["x_d"] for i in ep.infos])
    expected = 1e3 * (ep.block("position") + ep.block("intention_error") - xd)
    np.testing.assert_allclose(est[0].lines[0].get_ydata(), expected[:, 0])
    plotting.close_all(figs)


def test_long_passive_episode_is_split_per_repetition():
    ep, config = _episode(HANDLE, "passive", 1100, {"path": "circle"})
    period = ep.infos[0]["path_duration"]
    n_rep = int(np.ceil(SensorBatch.of(ep.infos[-1]).t[-1] / period - 0.05))
    assert n_rep >= 2, "the test needs an episode over more than one repetition"
    figs = plotting.episode_figures(ep, config)
    assert set(figs) == {"trajectory.png", "forces.png"}  # no estimator, no estimates figure
    for name, fig in figs.items():
        assert figure_problems(fig, ep) == [], name
    shown = list(range(n_rep)) if n_rep <= plotting.MAX_ROWS else [0, 1, 2, n_rep - 1]
    forces = figs["forces.png"].get_axes()
    assert len(forces) == 2 * len(shown)
    assert [a.get_ylabel().split("\n")[0] for a in forces[::2]] == [
        f"repetition {r + 1}" for r in shown
    ]
    for a, r in zip(forces[::2], shown, strict=True):  # each row spans its repetition
        assert a.get_xlim() == pytest.approx((r * period, min((r + 1) * period, a.get_xlim()[1])))
    plotting.close_all(figs)


def test_surface_figures_are_readable():
    ep, config = _episode(
        "impenv/SurfaceForce-v0", "surface_force", 150, {"surface": "acrylic", "angle": 20.0}
    )
    figs = plotting.episode_figures(ep, config)
    assert set(figs) == {"trajectory.png", "forces.png", "estimates.png"}
    for name, fig in figs.items():
        assert figure_problems(fig, ep) == [], name
    est = figs["estimates.png"].get_axes()
    assert est[0].get_ylabel() == "normal error (deg)"
    labels = {t.get_text() for a in est if a.get_legend() for t in a.get_legend().get_texts()}
    assert {"truth", "estimate", "true contact"} <= labels
    assert "angle 20°" in figs["trajectory.png"]._suptitle.get_text()
    plotting.close_all(figs)


def test_checker_catches_a_bad_figure(intention_episode):
    ep, _ = intention_episode
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1], label="data")
    ax.legend(loc="center")  # inside, over the data
    ax.set_ylabel("force")
    problems = figure_problems(fig, ep)
    assert any("title" in p for p in problems)
    assert any("ylabel without unit" in p for p in problems)
    assert any("legend over" in p for p in problems)
    plt.close(fig)


def test_arrow_scale_makes_typical_forces_visible():
    rng = np.random.default_rng(0)
    for typical in (0.03, 0.4, 7.0, 120.0):
        f = rng.normal(size=(500, 2)) * typical
        scale = video.arrow_scale(f)
        p99 = np.percentile(np.linalg.norm(f, axis=1), 99)
        assert video.ARROW_TARGET <= p99 * scale <= 2.0 * video.ARROW_TARGET + 1e-12
        n_per_cm = 0.01 / scale  # a round number of newtons per centimetre
        mant = n_per_cm / 10 ** np.floor(np.log10(n_per_cm))
        assert any(np.isclose(mant, m) for m in (1, 2, 2.5, 5))


def test_video_frames_show_panel_and_x_d_above_the_handle(tmp_path):
    ep, config = _episode(HANDLE, "intention", 12, render_every=4)
    frames = video.annotate_frames(ep, config)
    h, w = ep.frames[0].shape[:2]
    assert len(frames) == 4 and frames[0].shape == (h, w + video.PANEL_WIDTH, 3)
    assert np.array_equal(frames[-1][:, :w][:5, :5], ep.frames[-1][:5, :5])  # scene kept
    panel = frames[-1][:, w:]
    assert (panel < 100).all(axis=2).sum() > 500  # text, legend and scale bar drawn
    assert not np.array_equal(frames[1][:, w:], frames[2][:, w:])  # the time changes
    # the x_d ring is drawn over the handle: its right edge pixel has the ring colour
    view = ep.meta["view"]
    x0, x1, y0, y1 = view["bounds"]
    scale = min(view["size"][0] / (x1 - x0), view["size"][1] / (y1 - y0))
    xd = HandleTruth.of(ep.infos[8]).x_d[-1]
    px, py = round((xd[0] - x0) * scale + 6), round((y1 - xd[1]) * scale)
    assert tuple(frames[2][py, px]) == video.COLORS["x_d"]
    paths = video.write_videos(ep, tmp_path, fps=25.0, config=config)
    assert [p.name for p in paths] == ["episode.gif", "episode.mp4"]
    import imageio.v3 as iio

    mp4 = iio.imread(tmp_path / "episode.mp4", plugin="FFMPEG")
    assert mp4.shape[0] == 4 and mp4.shape[1:3] == (h, w + video.PANEL_WIDTH)


def test_surface_video_frames(tmp_path):
    ep, config = _episode(
        "impenv/SurfaceForce-v0", "surface_force", 40, {"surface": "sponge"}, render_every=20
    )
    frames = video.annotate_frames(ep, config)
    assert len(frames) == 3 and frames[0].shape[1] == ep.frames[0].shape[1] + video.PANEL_WIDTH


def test_evaluation_modules_do_not_import_each_other():
    code = (
        "import sys, agents.plotting, agents.video, agents.dataset;"
        "print('agents.evaluate' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_evaluate_keeps_the_first_episode_with_layout_and_meta():
    ev = evaluate(HANDLE, "intention", 1, {"preset": "high"}, seed=4, max_steps=5)
    ep = ev.first
    assert ep.meta == {
        "env_id": HANDLE,
        "policy": "intention",
        "variant": "human impedance, preset high",
    }
    assert "intention_error" in ep.layout and ep.block("intention_error").shape == (6, 2)
    assert ep.truncations == [False] * 4 + [False] and len(ep.terminations) == 5
