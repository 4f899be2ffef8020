"""Annotated videos of an evaluation episode: GIF always, MP4 when an ffmpeg encoder exists.

The env renders the scene (``render_mode="rgb_array"``); this module draws on top of each
frame, in the env's world-to-pixel map (:func:`render_view`), what a reader needs: the desired
position x_d above the handle (and the estimate of it when the policy has one), force arrows
at a stated scale chosen so that they are seen, and beside the scene a panel with the title,
the time, a legend and a scale bar. Drawing uses Pillow; encoding uses imageio (GIF) and
imageio-ffmpeg (MP4, H.264).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from agents.metrics import Episode
from impenv.contracts import HandleTruth, ProbeTruth, SensorBatch
from impenv.envs.rendering import HANDLE_COLORS, PROBE_COLORS

__all__ = [
    "annotate_frames",
    "arrow_scale",
    "render_view",
    "write_gif",
    "write_mp4",
    "write_videos",
]

PANEL_WIDTH = 260  # px, the legend panel right of the scene
ARROW_TARGET = 0.04  # m, drawn length of a large (99th percentile) force arrow
_NICE = (1.0, 2.0, 2.5, 5.0)
#: overlay colours: the env renderer's own (so the legend matches the scene), plus the estimate
COLORS = {
    **{k: HANDLE_COLORS[k] for k in ("handle", "x_d", "u_int", "u_assist")},
    "estimate": (250, 150, 0),
    "probe": PROBE_COLORS["probe_outline"],
    "target": PROBE_COLORS["target"],
    "force": PROBE_COLORS["force"],
}


def render_view(env: Any) -> dict[str, tuple] | None:
    """The world-to-pixel map of ``env``'s last render: ``{"bounds": (x0, x1, y0, y1) m,
    "size": (width, height) px}``, or ``None`` if the env has rendered nothing.

    Reads the base env's public ``render_view`` if it has one, else the bounds and size of its
    render canvas.
    """
    base = getattr(env, "unwrapped", env)
    view = getattr(base, "render_view", None)
    if callable(view):
        view = view()
    if isinstance(view, dict) and "bounds" in view and "size" in view:
        return {"bounds": tuple(view["bounds"]), "size": tuple(view["size"])}
    canvas = getattr(base, "_canvas", None)
    if canvas is None:
        return None
    return {"bounds": tuple(canvas.bounds), "size": tuple(canvas.size)}


def _nice(value: float) -> float:
    """The largest 1, 2, 2.5 or 5 × 10^k not above ``value`` (> 0)."""
    exp = np.floor(np.log10(value))
    base = value / 10**exp
    return float(max(n for n in _NICE if n <= base + 1e-12) * 10**exp)


def arrow_scale(forces: np.ndarray, target: float = ARROW_TARGET) -> float:
    """Arrow scale (m per N): the 99th percentile force magnitude in ``forces`` (n, d) N is
    drawn about ``target`` m long, rounded so that 1 cm stands for a round number of N."""
    mags = np.linalg.norm(np.asarray(forces, dtype=float).reshape(-1, 2), axis=1)
    mags = mags[np.isfinite(mags)]
    typical = float(np.percentile(mags, 99)) if mags.size else 0.0
    if typical <= 1e-9:
        return target  # no force: 1 N per target length
    return 0.01 / _nice(typical * 0.01 / target)  # 1 cm stands for a round force


class _Painter:
    """World-coordinate drawing on one PIL image (the scene occupies the left part)."""

    def __init__(self, image: Any, view: dict[str, tuple]) -> None:
        from PIL import ImageDraw, ImageFont

        self.image = image
        self.draw = ImageDraw.Draw(image)
        self.font = ImageFont.load_default(size=13)
        self.small = ImageFont.load_default(size=11)
        x0, x1, y0, y1 = view["bounds"]
        w, h = view["size"]
        self.x0, self.y1 = x0, y1
        self.scale = min(w / (x1 - x0), h / (y1 - y0))  # px per m

    def px(self, p: Sequence[float]) -> tuple[float, float]:
        return ((p[0] - self.x0) * self.scale, (self.y1 - p[1]) * self.scale)

    def ring(self, p: Sequence[float], r: float, color: tuple, width: int = 3) -> None:
        x, y = self.px(p)
        self.draw.ellipse((x - r, y - r, x + r, y + r), outline=color, width=width)

    def dot(self, p: Sequence[float], r: float, color: tuple) -> None:
        x, y = self.px(p)
        self.draw.ellipse((x - r, y - r, x + r, y + r), fill=color)

    def cross(self, p: Sequence[float], r: float, color: tuple) -> None:
        x, y = self.px(p)
        self.draw.line((x - r, y - r, x + r, y + r), fill=color, width=3)
        self.draw.line((x - r, y + r, x + r, y - r), fill=color, width=3)

    def arrow(self, origin: Sequence[float], vec: Sequence[float], color: tuple) -> None:
        a = np.array(self.px(origin))
        b = np.array(self.px(np.asarray(origin) + np.asarray(vec)))
        d = b - a
        n = float(np.hypot(*d))
        if n < 1.0:
            return
        self.draw.line((*a, *b), fill=color, width=4)
        u = d / n
        head = min(12.0, 0.4 * n)
        perp = np.array([-u[1], u[0]])
        left, right = b - head * u + 0.5 * head * perp, b - head * u - 0.5 * head * perp
        self.draw.polygon([tuple(b), tuple(left), tuple(right)], fill=color)


def _panel(
    image: Any,
    x: int,
    lines: Sequence[str],
    legend: Sequence[tuple[str, str, tuple]],
    bar: tuple[float, str],
) -> None:
    """Title/time lines, a legend (marker kind, label, colour) and a scale bar at column x."""
    from PIL import ImageDraw, ImageFont

    draw = ImageDraw.Draw(image)
    font = ImageFont.load_default(size=13)
    y = 8
    for i, text in enumerate(lines):
        draw.text((x + 8, y), text, fill=(0, 0, 0) if i else (20, 20, 120), font=font)
        y += 18
    y += 8
    draw.text((x + 8, y), "legend", fill=(80, 80, 80), font=font)
    y += 18
    for kind, label, color in legend:
        cx, cy = x + 18, y + 7
        if kind == "ring":
            draw.ellipse((cx - 6, cy - 6, cx + 6, cy + 6), outline=color, width=3)
        elif kind == "dot":
            draw.ellipse((cx - 6, cy - 6, cx + 6, cy + 6), fill=color)
        elif kind == "cross":
            draw.line((cx - 5, cy - 5, cx + 5, cy + 5), fill=color, width=3)
            draw.line((cx - 5, cy + 5, cx + 5, cy - 5), fill=color, width=3)
        elif kind == "line":
            draw.line((cx - 8, cy, cx + 8, cy), fill=color, width=3)
        else:  # arrow
            draw.line((cx - 9, cy, cx + 5, cy), fill=color, width=4)
            draw.polygon([(cx + 9, cy), (cx + 3, cy - 5), (cx + 3, cy + 5)], fill=color)
        draw.text((x + 34, y), label, fill=(0, 0, 0), font=font)
        y += 20
    length_px, label = bar
    y += 14
    draw.text((x + 8, y), "scale", fill=(80, 80, 80), font=font)
    y += 20
    draw.line((x + 10, y + 6, x + 10 + length_px, y + 6), fill=(0, 0, 0), width=4)
    for end in (x + 10, x + 10 + length_px):
        draw.line((end, y, end, y + 12), fill=(0, 0, 0), width=2)
    draw.text((x + 16 + length_px, y), label, fill=(0, 0, 0), font=font)


def _scale_bar(scale_px_per_m: float, width_px: float) -> tuple[float, str]:
    """A round length (m) about a third of ``width_px``; returns (pixels, label)."""
    length = _nice(width_px / 3.0 / scale_px_per_m)
    label = f"{length * 100:g} cm" if length >= 0.01 else f"{length * 1000:g} mm"
    return length * scale_px_per_m, label


def _per_cm(scale: float) -> str:
    """'0.05 N' for an arrow scale in m/N."""
    return f"{0.01 / scale:g} N"


def _handle_overlay(ep: Episode, steps: Sequence[int]) -> tuple[list[dict], list, float]:
    est = ep.block("intention_error")
    items = []
    for k in steps:
        info = ep.infos[k]
        sensor, truth = SensorBatch.of(info), HandleTruth.of(info)
        pos = sensor.position[-1]
        assist = sensor.assist[-1] if sensor.assist is not None else info.get("u_assist")
        items.append(
            {
                "pos": pos,
                "x_d": truth.x_d[-1],
                "estimate": None if est is None else pos + est[k],
                "u_int": truth.force_true[-1],
                "u_assist": np.zeros(2) if assist is None else np.asarray(assist, float),
            }
        )
    scales = {k: arrow_scale(np.array([it[k] for it in items])) for k in ("u_int", "u_assist")}
    legend = [
        ("dot", "handle x", COLORS["handle"]),
        ("ring", "desired x_d (truth)", COLORS["x_d"]),
    ]
    if est is not None:
        legend.append(("cross", "estimated x_d", COLORS["estimate"]))
    legend += [
        ("arrow", f"u_int human, 1 cm = {_per_cm(scales['u_int'])}", COLORS["u_int"]),
        ("arrow", f"u_assist robot, 1 cm = {_per_cm(scales['u_assist'])}", COLORS["u_assist"]),
    ]
    return items, legend, scales


def _surface_overlay(ep: Episode, steps: Sequence[int], radius: float) -> tuple[list, list, float]:
    items = []
    for k in steps:
        info = ep.infos[k]
        truth = ProbeTruth.of(info)
        n = np.asarray(info["surface_normal"], float)
        items.append(
            {
                "pos": truth.position[-1],
                "target": truth.target[-1],
                "contact": truth.position[-1] - radius * n,
                "force": SensorBatch.of(info).force[-1],
            }
        )
    scale = arrow_scale(np.array([it["force"] for it in items]))
    legend = [
        ("ring", "probe", COLORS["probe"]),
        ("dot", "PD target", COLORS["target"]),
        ("arrow", f"force on surface, 1 cm = {_per_cm(scale)}", COLORS["force"]),
    ]
    return items, legend, {"force": scale}


def annotate_frames(ep: Episode, config: dict | None = None) -> list[np.ndarray]:
    """The episode's frames with the overlays and the side panel (uint8 H × (W + panel) × 3).

    Needs ``ep.frames``, ``ep.frame_steps`` and the render view in ``ep.meta["view"]`` (stored
    by the evaluation loop when it renders).
    """
    from PIL import Image

    if not ep.frames or ep.frames[0] is None:
        raise ValueError("no frames to write: the env returned none from render()")
    view = ep.meta.get("view")
    if view is None:
        raise ValueError("the episode has no render view (ep.meta['view']); record it with frames")
    cfg = config or {}
    steps = ep.frame_steps or list(range(len(ep.frames)))
    if ep.kind == "handle":
        items, legend, scales = _handle_overlay(ep, steps)
    elif ep.kind == "surface":
        radius = float(cfg.get("probe_radius", 0.019))
        items, legend, scales = _surface_overlay(ep, steps, radius)
    else:
        items, legend, scales = [{} for _ in steps], [], {}
    m = ep.meta
    title = [m.get("env_id", ""), m.get("variant", ""), f"policy {m.get('policy', '?')}"]
    title.append(f"seed {ep.seed}")
    out = []
    for frame, k, it in zip(ep.frames, steps, items, strict=True):
        h, w = np.asarray(frame).shape[:2]
        image = Image.new("RGB", (w + PANEL_WIDTH, h), (245, 245, 245))
        image.paste(Image.fromarray(np.asarray(frame, dtype=np.uint8)), (0, 0))
        p = _Painter(image, view)
        if ep.kind == "handle":
            p.arrow(it["pos"], scales["u_int"] * it["u_int"], COLORS["u_int"])
            p.arrow(it["pos"], scales["u_assist"] * it["u_assist"], COLORS["u_assist"])
            if it["estimate"] is not None:
                p.cross(it["estimate"], 6, COLORS["estimate"])
            p.ring(it["x_d"], 7, COLORS["x_d"])  # drawn last: above the handle
        elif ep.kind == "surface":
            p.arrow(it["contact"], scales["force"] * it["force"], COLORS["force"])
            p.dot(it["target"], 4, COLORS["target"])
        t = float(SensorBatch.of(ep.infos[k]).t[-1])
        lines = [*(s for s in title if s), f"t = {t:6.2f} s   (step {k})"]
        _panel(image, w, lines, legend, _scale_bar(p.scale, w))
        out.append(np.asarray(image, dtype=np.uint8))
    return out


def write_gif(frames: Sequence[np.ndarray], path: Path, fps: float) -> Path:
    """Write ``frames`` (uint8 H×W×3) as a looping GIF played at ``fps`` (Hz)."""
    import imageio.v3 as iio

    if not frames:
        raise ValueError("no frames to write")
    stack = np.stack([np.asarray(f, dtype=np.uint8) for f in frames])
    iio.imwrite(path, stack, duration=round(1000.0 / fps), loop=0)  # duration: ms per frame
    return path


def mp4_available() -> bool:
    """Whether an ffmpeg encoder (imageio-ffmpeg) is installed."""
    try:
        import imageio_ffmpeg

        imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        return False
    return True


def write_mp4(frames: Sequence[np.ndarray], path: Path, fps: float) -> Path:
    """Write ``frames`` as an H.264 MP4 at ``fps`` (Hz) through imageio-ffmpeg."""
    import imageio.v3 as iio

    if not frames:
        raise ValueError("no frames to write")
    stack = np.stack([np.asarray(f, dtype=np.uint8) for f in frames])
    h, w = stack.shape[1:3]
    stack = stack[:, : h - h % 2, : w - w % 2]  # yuv420p needs even sizes
    iio.imwrite(
        path, stack, fps=fps, codec="libx264", macro_block_size=2, plugin="FFMPEG", quality=7
    )
    return path


def write_videos(ep: Episode, out: Path, fps: float, config: dict | None = None) -> list[Path]:
    """``out/episode.gif`` and, when an encoder exists, ``out/episode.mp4`` of ``ep``."""
    out.mkdir(parents=True, exist_ok=True)
    frames = annotate_frames(ep, config)
    paths = [write_gif(frames, out / "episode.gif", fps)]
    if mp4_available():
        paths.append(write_mp4(frames, out / "episode.mp4", fps))
    return paths
