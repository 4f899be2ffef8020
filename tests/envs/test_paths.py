"""Reference paths: geometry, timing, derivatives (finite differences) and validation."""

import numpy as np
import pytest

from impenv.envs.paths import (
    PAPER_RADIUS,
    PAPER_RATE,
    PeriodicPath,
    circle_path,
    flower_path,
    make_path,
    paper_path,
    waypoint_path,
)


def _fd_errors(path: PeriodicPath, n: int = 200001) -> list[float]:
    t = np.linspace(0.0, path.duration, n)
    x, xd, xdd, xddd = path.evaluate(t)
    dt = t[1] - t[0]
    errs = []
    for f, df in ((x, xd), (xd, xdd), (xdd, xddd)):
        fd = np.gradient(f, dt, axis=0)[1:-1]
        errs.append(float(np.max(np.abs(fd - df[1:-1])) / np.max(np.abs(df))))
    return errs


@pytest.mark.parametrize("make", [paper_path, flower_path, circle_path])
def test_derivatives_match_finite_differences(make):
    assert max(_fd_errors(make())) < 1e-3


def test_paper_path_timing_matches_registration():
    p = paper_path()
    # 4 quarter arcs + 4 arcs of 270 degrees = 8 pi rad at 2.618 rad/s
    assert p.duration == pytest.approx(8 * np.pi / PAPER_RATE, rel=1e-12)
    assert round(3 * p.duration / 0.01) == 2880


def test_paper_path_geometry():
    p = paper_path()
    t = np.linspace(0.0, p.duration, 20000, endpoint=False)
    x, xd, xdd, _ = p.evaluate(t)
    r, c = PAPER_RADIUS, PAPER_RADIUS * np.sqrt(2)
    # the petal tips (outermost points of the 270 degree arcs) are visited
    for tip in ([c + r, 0], [0, c + r], [-c - r, 0], [0, -c - r]):
        assert np.min(np.linalg.norm(x - np.array(tip), axis=1)) < 5e-4
    # the central circle's quarter midpoints (e.g. (r, 0)) are visited
    for mid in ([r, 0], [0, r], [-r, 0], [0, -r]):
        assert np.min(np.linalg.norm(x - np.array(mid), axis=1)) < 5e-4
    speed = np.linalg.norm(xd, axis=1)
    assert np.median(speed) == pytest.approx(PAPER_RADIUS * PAPER_RATE, rel=0.01)
    assert np.max(speed) < 0.12  # the experiment's velocity range
    # smoothed corners: bounded acceleration, larger when smoothing less
    amax = np.max(np.linalg.norm(xdd, axis=1))
    assert amax < 3.0
    assert paper_path(smoothing=2e-3).max_abs()[2] > 1.5 * amax
    # closed and periodic
    x0 = p.evaluate(0.0)[0]
    np.testing.assert_allclose(p.evaluate(p.duration)[0], x0, atol=1e-9)
    np.testing.assert_allclose(p.evaluate(2 * p.duration + 0.3)[0], p.evaluate(0.3)[0], atol=1e-9)


def test_circle_is_exact():
    p = circle_path(radius=0.05, rate=2.0)
    t = np.linspace(0, 7.0, 1001)
    x, xd, xdd, _ = p.evaluate(t)
    np.testing.assert_allclose(np.linalg.norm(x, axis=1), 0.05, rtol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(xd, axis=1), 0.1, rtol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(xdd, axis=1), 0.05 * 4.0, rtol=1e-3)
    assert p.duration == pytest.approx(np.pi)


def test_waypoint_path_passes_through_waypoints():
    wp = np.array([[0.0, 0.0], [0.06, 0.01], [0.05, 0.07], [-0.02, 0.05]])
    p = waypoint_path(wp, speed=0.08)
    curve = p.evaluate(np.linspace(0, p.duration, 40000, endpoint=False))
    for w in wp:
        assert np.min(np.linalg.norm(curve[0] - w, axis=1)) < 1e-4
    assert np.mean(np.linalg.norm(curve[1], axis=1)) == pytest.approx(0.08, rel=0.01)
    assert max(_fd_errors(p)) < 1e-3


def test_vectorised_shapes():
    p = make_path("paper")
    out = p.evaluate(np.zeros((3, 4)))
    assert all(o.shape == (3, 4, 2) for o in out)
    assert p.evaluate(1.0)[0].shape == (2,)


def test_workspace_validation():
    paper_path().check_workspace(0.15, 0.005)
    with pytest.raises(ValueError, match="path"):
        circle_path(radius=0.2).check_workspace(0.15)
    with pytest.raises(ValueError, match="path"):
        waypoint_path(np.array([[0, 0], [0.16, 0], [0, 0.1]])).check_workspace(0.15)


@pytest.mark.parametrize(
    "bad",
    [np.zeros((2, 2)), np.array([[0, 0], [0, 0], [0, 0]]), np.array([[0, 0], [1, np.nan], [0, 1]])],
)
def test_invalid_waypoints_raise(bad):
    with pytest.raises(ValueError, match="waypoints"):
        waypoint_path(bad)


def test_unknown_path_name_raises():
    with pytest.raises(ValueError, match="path"):
        make_path("spiral")
