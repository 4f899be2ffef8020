"""Reference paths of the simulated human: closed curves traversed periodically in time.

Every path is a :class:`PeriodicPath`: a closed planar curve (metres, workspace frame of the
AdmittanceHandle, origin at the workspace centre) traversed once per ``duration`` seconds and
repeated without pause. ``evaluate(t)`` returns the desired position, velocity, acceleration and
jerk at the times ``t`` (any shape, vectorised).

Construction: the curve is resampled uniformly in arc length ``s`` and, optionally, smoothed
by a circular Gaussian convolution along ``s`` (standard deviation ``smoothing`` in metres).
The smoothed curve and its derivatives are computed spectrally (FFT), tabulated on a uniform
phase grid and evaluated by cubic Hermite interpolation, so a step of the environment costs a
few vectorised numpy operations. The curve is traversed at constant arc-length rate
``length / duration`` (after smoothing the speed dips slightly at smoothed corners).

Paths:

- :func:`paper_path`: the simulated-arm path of Medina et al. Sec. V.A: a 0.04 m radius circle
  joined with four 270 degree arcs (radius 0.04 m) attached laterally and vertically, every arc
  traversed at 2.618 rad/s. The traversal order (central quarter, petal, ...) is documented in
  the function. The printed shape cannot be tangent-continuous (docs/notes.md#impedance-gp): it has
  eight 90 degree corners, which are smoothed along arc length (default 5 mm) so that the
  desired acceleration stays bounded.
- :func:`flower_path`: the human experiment's flower (Fig. 5 of the paper is not available; a
  five-petal rose ``r = r0 + a cos(5 phi)`` inside the workspace, peak speed < 0.12 m/s).
- :func:`circle_path`: a plain circle.
- :func:`waypoint_path`: a smooth periodic cubic spline through user waypoints.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline

from impenv._checks import check_nonnegative, check_positive

PAPER_RADIUS = 0.04  # m, radius of the central circle and of the four arcs
PAPER_RATE = 2.618  # rad/s, angular rate of the traversal along every arc


def _as_points(points: np.ndarray, name: str) -> np.ndarray:
    """``points`` as a finite float64 (N >= 3, 2) array (m), else ``ValueError`` naming it."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 3:
        raise ValueError(f"{name} must have shape (N >= 3, 2), got {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError(f"{name} must be finite")
    return pts


class PeriodicPath:
    """A closed planar curve traversed with period ``duration`` (s).

    Parameters
    ----------
    points:
        (N, 2) samples (m) along the closed curve, in traversal order, first point not repeated.
    duration:
        Time of one repetition (s).
    smoothing:
        Standard deviation (m) of the Gaussian smoothing along arc length; at least two table
        spacings (``2 length / n_table``) are always applied to remove resampling kinks.
    name:
        Label used in messages.
    n_table:
        Number of phase samples of the tables.
    """

    def __init__(
        self,
        points: np.ndarray,
        duration: float,
        smoothing: float = 0.0,
        name: str = "path",
        n_table: int = 4096,
    ) -> None:
        pts = _as_points(points, "path points")
        check_positive("path duration", duration, unit="s")
        check_nonnegative("path smoothing", smoothing, unit="m")
        self.name = name
        self.duration = float(duration)
        closed = np.vstack([pts, pts[:1]])
        seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        length = float(s[-1])
        if length <= 0:
            raise ValueError("path has zero length")
        # uniform resampling in arc length (periodic cubic spline: no aliasing of the sample
        # spacing), then spectral smoothing and differentiation
        su = np.linspace(0.0, length, n_table, endpoint=False)
        curve = CubicSpline(s, closed, bc_type="periodic", axis=0)(su)
        spec = np.fft.rfft(curve, axis=0)
        k = np.fft.rfftfreq(n_table, d=length / n_table)  # cycles per metre
        # at least two table spacings: removes the kinks of the linear resampling
        sigma = max(smoothing, 2.0 * length / n_table)
        spec *= np.exp(-0.5 * (2 * np.pi * k * sigma) ** 2)[:, None]
        w = 2j * np.pi * k[:, None] * (length / self.duration)  # d/dt = (L/T) d/ds
        self._tables = [np.fft.irfft(spec * w**n, n=n_table, axis=0) for n in range(5)]
        self.n_table = n_table
        self.length = float(np.sum(np.linalg.norm(np.diff(self._tables[0], axis=0), axis=1)))
        self._h = self.duration / n_table

    def evaluate(
        self, t: np.ndarray | float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Desired position (m), velocity (m/s), acceleration (m/s²), jerk (m/s³) at ``t`` (s).

        Each output has shape ``np.shape(t) + (2,)``.
        """
        t = np.asarray(t, dtype=np.float64)
        u = np.mod(t, self.duration) / self._h
        i0 = np.floor(u).astype(np.intp)
        f = (u - i0)[..., None]
        i0 %= self.n_table
        i1 = (i0 + 1) % self.n_table
        h = self._h
        f2 = f * f
        f3 = f2 * f
        h00 = 2 * f3 - 3 * f2 + 1
        h10 = f3 - 2 * f2 + f
        h01 = -2 * f3 + 3 * f2
        h11 = f3 - f2
        tab = self._tables
        out = []
        for n in range(4):
            y, dy = tab[n], tab[n + 1]
            out.append(h00 * y[i0] + h10 * h * dy[i0] + h01 * y[i1] + h11 * h * dy[i1])
        return out[0], out[1], out[2], out[3]

    def phase(self, t: float) -> float:
        """Repetition index as a float (1.37 = second repetition, 37 %)."""
        return float(t) / self.duration

    def outline(self, n: int = 400) -> np.ndarray:
        """(n, 2) points (m) along one repetition, for plotting."""
        return self.evaluate(np.linspace(0.0, self.duration, n, endpoint=False))[0]

    def max_abs(self) -> tuple[float, float, float]:
        """Maxima over the path of |x|_inf (m), speed (m/s) and |acceleration| (m/s²)."""
        x, xd, xdd = self._tables[0], self._tables[1], self._tables[2]
        return (
            float(np.max(np.abs(x))),
            float(np.max(np.linalg.norm(xd, axis=1))),
            float(np.max(np.linalg.norm(xdd, axis=1))),
        )

    def check_workspace(self, half_width: float, margin: float = 0.0) -> None:
        """Raise ``ValueError`` (naming ``path``) unless ``|x_i| < half_width - margin`` (m)."""
        reach = float(np.max(np.abs(self._tables[0])))
        if reach >= half_width - margin:
            raise ValueError(
                f"path {self.name!r} leaves the workspace: it reaches |x| = {reach:.4f} m, "
                f"allowed < {half_width - margin:.4f} m (workspace half-width {half_width} m "
                f"minus margin {margin} m)"
            )


def _arc(center: tuple[float, float], radius: float, start: float, sweep: float) -> np.ndarray:
    """Points on an arc from angle ``start`` over ``sweep`` rad (end point excluded)."""
    n = max(8, int(np.ceil(abs(sweep) * radius / 1e-4)))
    a = start + sweep * np.arange(n) / n
    return np.stack([center[0] + radius * np.cos(a), center[1] + radius * np.sin(a)], axis=1)


def paper_path(
    radius: float = PAPER_RADIUS, rate: float = PAPER_RATE, smoothing: float = 5e-3
) -> PeriodicPath:
    """Medina et al.'s simulated path: circle of ``radius`` with four 270 degree arcs.

    The central circle (centre at the origin) is cut at the angles ±45°, ±135°. Each 270° arc
    ("petal") of the same radius joins two neighbouring cut points on the outside and is centred
    at distance ``radius * sqrt(2)`` from the origin on the ±x / ±y axis. The traversal is, all
    counter-clockwise: central quarter right (-45°→45°), top petal, central quarter left,
    bottom petal, right petal, central quarter top, left petal, central quarter bottom — a
    closed curve of total turning 4 × 90° + 4 × 270° = 8π rad, i.e. one repetition lasts
    ``8π / rate`` (9.6 s at 2.618 rad/s). Every junction is a 90° corner, smoothed by a
    Gaussian of ``smoothing`` m along arc length (otherwise ẍ_d is unbounded;
    docs/notes.md#impedance-gp).
    """
    r = radius
    c = r * np.sqrt(2.0)
    q = np.pi / 4
    segs = [
        ((0.0, 0.0), -q, np.pi / 2),  # central quarter, right
        ((0.0, c), -q, 1.5 * np.pi),  # top petal
        ((0.0, 0.0), 3 * q, np.pi / 2),  # central quarter, left
        ((0.0, -c), 3 * q, 1.5 * np.pi),  # bottom petal
        ((c, 0.0), 5 * q, 1.5 * np.pi),  # right petal
        ((0.0, 0.0), q, np.pi / 2),  # central quarter, top
        ((-c, 0.0), q, 1.5 * np.pi),  # left petal
        ((0.0, 0.0), 5 * q, np.pi / 2),  # central quarter, bottom
    ]
    pts = np.vstack([_arc(center, r, a0, sw) for center, a0, sw in segs])
    total_angle = sum(sw for _, _, sw in segs)
    return PeriodicPath(pts, total_angle / rate, smoothing=smoothing, name="paper")


def flower_path(
    r0: float = 0.075,
    amplitude: float = 0.03,
    petals: int = 5,
    duration: float = 12.0,
    smoothing: float = 2e-3,
) -> PeriodicPath:
    """Five-petal rose ``r(phi) = r0 + amplitude cos(petals phi)`` (m), one loop per ``duration``.

    ``smoothing`` (m) removes the polyline resampling's high-frequency content (bounded jerk).
    """
    phi = np.linspace(0.0, 2 * np.pi, 4000, endpoint=False)
    rad = r0 + amplitude * np.cos(petals * phi)
    pts = np.stack([rad * np.cos(phi), rad * np.sin(phi)], axis=1)
    return PeriodicPath(pts, duration, smoothing=smoothing, name="flower")


def circle_path(radius: float = PAPER_RADIUS, rate: float = PAPER_RATE) -> PeriodicPath:
    """Counter-clockwise circle of ``radius`` (m) around the origin at ``rate`` (rad/s)."""
    pts = _arc((0.0, 0.0), radius, -np.pi / 2, 2 * np.pi)
    return PeriodicPath(pts, 2 * np.pi / rate, name="circle")


def waypoint_path(waypoints: np.ndarray, speed: float = 0.1) -> PeriodicPath:
    """Smooth closed path through ``waypoints`` (N >= 3, 2) m at mean ``speed`` (m/s).

    A periodic cubic spline (chord-length parametrisation) is passed through the waypoints, so
    position, velocity and acceleration are continuous; a 1 mm arc-length smoothing removes the
    resampling's high-frequency content.
    """
    wp = _as_points(waypoints, "path waypoints")
    check_positive("waypoint_speed", speed, unit="m/s")
    closed = np.vstack([wp, wp[:1]])
    chord = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    if np.any(chord <= 1e-9):
        raise ValueError("path waypoints must be distinct consecutive points")
    u = np.concatenate([[0.0], np.cumsum(chord)])
    spline = CubicSpline(u, closed, bc_type="periodic", axis=0)
    pts = spline(np.linspace(0.0, u[-1], 4000, endpoint=False))
    length = float(np.sum(np.linalg.norm(np.diff(np.vstack([pts, pts[:1]]), axis=0), axis=1)))
    return PeriodicPath(pts, length / speed, smoothing=1e-3, name="waypoints")


PATH_NAMES = ("paper", "flower", "circle")


def make_path(
    spec: str | np.ndarray, waypoint_speed: float = 0.1, smoothing: float = 5e-3
) -> PeriodicPath:
    """Build a path from a name in :data:`PATH_NAMES` or an (N, 2) waypoint array (m)."""
    if isinstance(spec, str):
        if spec == "paper":
            return paper_path(smoothing=smoothing)
        if spec == "flower":
            return flower_path()
        if spec == "circle":
            return circle_path()
        raise ValueError(
            f"path must be one of {PATH_NAMES} or an (N, 2) waypoint array, got {spec!r}"
        )
    return waypoint_path(np.asarray(spec, dtype=np.float64), speed=waypoint_speed)
