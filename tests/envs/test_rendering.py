"""The rendering layer: world-to-pixel map, canvas, and the envs' frames in that map."""

import copy
import pickle

import numpy as np
import pytest

from impenv.contracts import ProbeTruth, SensorBatch
from impenv.envs.admittance_handle import AdmittanceHandleEnv
from impenv.envs.rendering import (
    HANDLE_COLORS,
    HANDLE_RADIUS,
    MATERIAL_COLORS,
    PROBE_COLORS,
    Canvas,
    RenderView,
)
from impenv.envs.sliding_probe import SlidingProbeEnv
from impenv.envs.surface_force import SurfaceForceEnv


def test_world_to_pixel_mapping_has_y_up():
    c = Canvas("rgb_array", bounds=(-1.0, 1.0, -1.0, 1.0), size=(200, 200))
    assert c.px((-1.0, 1.0)) == (0, 0)
    assert c.px((1.0, -1.0)) == (200, 200)
    assert c.px((0.0, 0.5)) == (100, 50)
    c.close()


def test_rgb_frame_shows_what_was_drawn():
    c = Canvas("rgb_array", bounds=(0.0, 1.0, 0.0, 1.0), size=(100, 80))
    c.clear((255, 255, 255))
    blank = c.present()
    assert blank.dtype == np.uint8 and blank.shape == (80, 100, 3)
    c.circle((0.2, 0.2), 0.05, (255, 0, 0))
    c.arrow((0.5, 0.5), (0.3, 0.0), (0, 0, 255))
    frame = c.present()
    row, col = 80 - int(0.2 * 80), int(0.2 * 80)
    assert tuple(frame[row, col]) == (255, 0, 0)
    assert np.any(frame[:, :, 2] > frame[:, :, 0])  # the blue arrow is there
    assert not np.array_equal(frame, blank)
    c.close()


# ----------------------------------------------------------------------------- RenderView
def test_render_view_maps_bounds_corners_and_keeps_the_aspect():
    view = RenderView((-0.5, 1.5, 0.0, 1.0), (400, 300))
    assert view.scale == 200.0  # min(400 / 2, 300 / 1): the x extent fills the width
    assert view.pixel((-0.5, 1.0)) == (0, 0)  # top-left
    assert view.pixel((1.5, 1.0)) == (400, 0)
    assert view.pixel((0.5, 0.25)) == (200, 150)
    c = Canvas("rgb_array", bounds=view.bounds, size=view.size)
    assert c.view == view and c.px((0.123, 0.456)) == view.pixel((0.123, 0.456))
    c.close()


def test_render_view_is_a_read_only_bounds_size_dict():
    view = RenderView((0, 1, 0, 2), (10, 20))
    assert isinstance(view, dict) and dict(view) == {
        "bounds": (0.0, 1.0, 0.0, 2.0),
        "size": (10, 20),
    }
    assert view.bounds == view["bounds"] and view.size == view["size"]
    for mutate in (
        lambda: view.__setitem__("size", (1, 1)),
        lambda: view.update(size=(1, 1)),
        lambda: view.pop("size"),
        view.clear,
    ):
        with pytest.raises(TypeError, match="read-only"):
            mutate()
    for clone in (pickle.loads(pickle.dumps(view)), copy.deepcopy(view)):
        assert type(clone) is RenderView and clone == view


@pytest.mark.parametrize(
    ("bounds", "size", "match"),
    [
        ((0, 0, 0, 1), (10, 10), "bounds"),
        ((0, 1, 0, float("nan")), (10, 10), "bounds"),
        ((0, 1, 0), (10, 10), "bounds"),
        ((0, 1, 0, 1), (0, 10), "size"),
    ],
)
def test_render_view_rejects_bad_input(bounds, size, match):
    with pytest.raises(ValueError, match=match):
        RenderView(bounds, size)


# ----------------------------------------------------------------------------- env frames
def _frame_at(frame: np.ndarray, view: RenderView, p) -> tuple[int, ...]:
    col, row = view.pixel(p)
    return tuple(int(v) for v in frame[row, col])


def test_handle_render_view_maps_world_points_to_where_the_env_draws_them():
    env = AdmittanceHandleEnv(render_mode="rgb_array", human="none", path="circle")
    env.reset(seed=0)
    for _ in range(100):  # no human, no action: the handle coasts to rest while x_d moves on
        *_, info = env.step(np.zeros(2))
    view = env.render_view()
    frame = env.render()
    assert frame.shape == (view.size[1], view.size[0], 3)
    pos = SensorBatch.of(info).position[-1]
    x_d = info["x_d"]
    assert np.linalg.norm(pos - x_d) > 0.03
    off = np.array([0.6 * HANDLE_RADIUS, 0.0])
    assert _frame_at(frame, view, pos + off) == HANDLE_COLORS["handle"]
    assert _frame_at(frame, view, pos - off) == HANDLE_COLORS["handle"]
    assert _frame_at(frame, view, x_d) == HANDLE_COLORS["x_d"]
    w = env.config["workspace_half_width"]
    assert _frame_at(frame, view, (0.0, -w)) == HANDLE_COLORS["workspace"]  # bottom edge
    env.close()


def test_x_d_is_drawn_above_the_handle():
    """The impedance human keeps x_d inside the handle's drawn disc; x_d stays visible."""
    env = AdmittanceHandleEnv(render_mode="rgb_array", human="impedance")
    env.reset(seed=0)
    for _ in range(30):
        *_, info = env.step(np.zeros(2))
    pos, x_d = SensorBatch.of(info).position[-1], info["x_d"]
    assert np.linalg.norm(pos - x_d) < 0.5 * HANDLE_RADIUS  # x_d lies on the handle
    assert _frame_at(env.render(), env.render_view(), x_d) == HANDLE_COLORS["x_d"]
    env.close()


def test_two_link_render_view_shows_the_shoulder_where_it_is_drawn():
    env = AdmittanceHandleEnv(render_mode="rgb_array", human="two_link")
    env.reset(seed=0)
    view = env.render_view()
    x0, x1, y0, y1 = view.bounds
    sx, sy = env.config["shoulder"]
    assert x0 < sx < x1 and y0 < sy < y1  # the view includes the arm, not only the workspace
    assert _frame_at(env.render(), view, (sx, sy)) == HANDLE_COLORS["joint"]
    env.close()


@pytest.mark.parametrize("angle", [0.0, 30.0])
def test_probe_render_view_maps_world_points_to_where_the_env_draws_them(angle):
    env = SlidingProbeEnv(render_mode="rgb_array", surface="sponge", angle=angle)
    _, info = env.reset(seed=0)
    for _ in range(5):
        *_, info = env.step(np.zeros(2))
    view = env.render_view()
    frame = env.render()
    assert frame.shape == (view.size[1], view.size[0], 3)
    pos = ProbeTruth.of(info).position[-1]
    r = env.config["probe_radius"]
    t, n, q = info["surface_tangent"], info["surface_normal"], info["surface_point"]
    assert _frame_at(frame, view, pos + 0.5 * r * t) == PROBE_COLORS["probe"]
    assert _frame_at(frame, view, q + 0.06 * t - 0.01 * n) == MATERIAL_COLORS["sponge"]
    assert _frame_at(frame, view, q + 0.06 * t + 0.01 * n) == (255, 255, 255)  # above: empty
    env.close()


def test_render_view_needs_no_frame_and_is_what_the_video_overlay_reads():
    from agents.video import render_view

    for env in (AdmittanceHandleEnv(human="two_link"), SurfaceForceEnv()):
        assert render_view(env) == env.render_view()  # before any render, without a canvas
    assert SurfaceForceEnv().render_view().bounds == (-0.1, 0.1, -0.1, 0.1)


@pytest.mark.parametrize("make", [AdmittanceHandleEnv, SlidingProbeEnv])
def test_human_window_survives_another_env_closing_the_shared_display(make):
    a, b = make(render_mode="human"), make(render_mode="human")
    a.reset(seed=0)
    b.reset(seed=0)
    a.render()
    b.render()
    b.close()  # quits pygame's one display, a's window with it
    a.step(np.zeros(2))  # renders in human mode
    assert a.render() is None
    a.close()


def test_env_modules_draw_only_through_the_rendering_layer():
    """No canvas primitive is called in the env modules: drawing lives in impenv.envs.rendering."""
    import ast
    import inspect

    import impenv.envs.admittance_handle as handle_module
    import impenv.envs.sliding_probe as probe_module

    primitives = {"circle", "line", "polyline", "polygon", "arrow", "clear"}
    for module in (handle_module, probe_module):
        for node in ast.walk(ast.parse(inspect.getsource(module))):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
                assert node.func.attr not in primitives, (module.__name__, ast.unparse(node))
