"""Render a :class:`~bilateral_il.render.source.Replay` to an H.264 MP4 at 30 fps.

Each video frame ``i`` shows the record's sample nearest to ``start_s + i / fps``: the
angles are written into the visual model (:mod:`bilateral_il.render.scene`), the samples
since the previous frame where the pen touched the paper are inked, and the frame is
rendered offscreen, overlaid with time, paper height and command, and encoded with PyAV
(libx264, yuv420p, ``+faststart`` so browsers play it while it loads). Teleop records show
the master (left) and the slave (right) side by side: frames are ``2 width x height``.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

from bilateral_il.errors import UserError
from bilateral_il.render.source import Replay
from bilateral_il.signals import CONTROL_PERIOD_S

FPS = 30
#: Largest view the offscreen buffer of touch_pair.xml holds (``<visual><global offwidth>``).
MAX_VIEW = (1280, 960)


@dataclass(frozen=True)
class ClipSettings:
    """Size, time window and encoding of a clip."""

    width: int = 640
    """Width of one view [px] (teleop: two views side by side)."""
    height: int = 480
    fps: int = FPS
    start_s: float = 0.0
    end_s: float | None = None
    """End of the window (None: the record's end)."""
    crf: int = 23
    """x264 constant rate factor (lower: better and larger)."""
    preset: str = "veryfast"
    """x264 speed preset."""
    shadows: bool = False
    """Shadows cost about 6 ms a frame on a CPU renderer (llvmpipe) and show little under the
    overhead light; off by default."""
    antialias: bool = False
    """4x multisampling: smoother edges, about twice the cost a frame on llvmpipe; off by default
    so that a 640 x 480 clip renders faster than real time on two CPU cores."""
    overlay: bool = True

    def __post_init__(self) -> None:
        for name, v, hi in (("width", self.width, MAX_VIEW[0]), ("height", self.height, MAX_VIEW[1])):
            if not (16 <= v <= hi and v % 2 == 0):
                raise UserError(f"video {name} must be an even number of pixels in 16-{hi}, got {v}")
        if not 1 <= self.fps <= 240:
            raise UserError(f"video frame rate must be 1-240 fps, got {self.fps}")
        if self.start_s < 0 or (self.end_s is not None and self.end_s <= self.start_s):
            raise UserError(f"clip window {self.start_s:g}-{self.end_s} s is empty or negative")

    def to_dict(self) -> dict:
        from dataclasses import asdict

        return asdict(self)


def frame_samples(n_samples: int, fps: int, start_s: float = 0.0, end_s: float | None = None) -> np.ndarray:
    """Indices of the 1 kHz samples shown by each video frame (nearest sample to ``i / fps``)."""
    rate = 1.0 / CONTROL_PERIOD_S
    first = int(round(start_s * rate))
    last = n_samples - 1 if end_s is None else min(n_samples - 1, int(round(end_s * rate)) - 1)
    if first > last:
        return np.zeros(0, dtype=int)
    count = int(np.floor((last - first) * fps / rate + 1e-9)) + 1
    return np.minimum(first + np.round(np.arange(count) * rate / fps).astype(int), last)


@dataclass
class ClipStats:
    """What :func:`render_clip` wrote."""

    path: Path
    frames: int
    width: int
    height: int
    fps: int
    video_s: float
    wall_s: float
    size_bytes: int

    @property
    def real_time_factor(self) -> float:
        """Seconds of video per second of rendering."""
        return self.video_s / self.wall_s if self.wall_s > 0 else float("inf")


def require_av():
    """PyAV, or a one-line error naming the extra to install."""
    try:
        import av
    except ImportError:
        raise UserError(
            "rendering video needs PyAV: pip install 'bilateral-il[video]' (av==18.1.1)"
        ) from None
    return av


class ClipRenderer:
    """One offscreen GL context and visual world, reused for every clip of a size."""

    def __init__(self, width: int, height: int, shadows: bool = False, antialias: bool = False) -> None:
        from bilateral_il.gl import open_renderer
        from bilateral_il.render.scene import (
            MASTER_VIEW,
            SLAVE_VIEW,
            InkSheet,
            build_render_world,
            ink_m_per_px,
        )

        self.world = build_render_world(ink_m_per_px(width))
        self.world.model.vis.quality.offsamples = 4 if antialias else 0  # read when the context opens
        self.ink = InkSheet(self.world)
        self.width, self.height, self.shadows, self.antialias = width, height, shadows, antialias
        self._renderer = open_renderer(self.world.model, height, width)
        self._cams = {"slave": SLAVE_VIEW.camera(), "master": MASTER_VIEW.camera()}

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> ClipRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _upload_ink(self) -> None:
        import mujoco

        if not self.ink.dirty:
            return
        r = self._renderer
        if r._gl_context is not None:  # the Renderer keeps its context private; it is current here
            r._gl_context.make_current()
        mujoco.mjr_uploadTexture(self.world.model, r._mjr_context, self.world.ink_texture)
        self.ink.dirty = False

    def view(self, role: str) -> np.ndarray:
        """Render the present pose from the ``role`` camera: ``(height, width, 3)`` uint8."""
        import mujoco

        r = self._renderer
        r.update_scene(self.world.data, camera=self._cams[role])
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = self.shadows
        r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        return r.render()

    def frames(self, replay: Replay, settings: ClipSettings, gl: bool = True) -> Iterator[np.ndarray]:
        """The clip's frames; ``gl=False`` replays pose and ink only (the benchmark's baseline)."""
        samples = frame_samples(replay.frames, settings.fps, settings.start_s, settings.end_s)
        self.ink.clear()
        prev = -1
        for i, k in enumerate(samples):
            touched = np.flatnonzero(replay.contact[prev + 1 : k + 1]) + prev + 1
            self.ink.draw(replay.pen_xy_m[touched])  # everything since the last frame
            prev = k
            theta_m = None if replay.theta_m is None else replay.theta_m[k]
            self.world.set_pose(replay.theta_s[k], theta_m, float(replay.paper_height_m[k]))
            if not gl:
                yield np.zeros(0, np.uint8)
                continue
            self._upload_ink()
            if replay.theta_m is None:
                frame = self.view("slave")
            else:
                frame = np.hstack([self.view("master"), self.view("slave")])
            if settings.overlay:
                frame = overlay(frame, replay, k, i / settings.fps + settings.start_s, self.height)
            yield frame


def overlay(frame: np.ndarray, replay: Replay, k: int, t_s: float, view_height: int) -> np.ndarray:
    """Time, paper height and command in the top-left corner (and the views' names for teleop).

    Draws into ``frame`` (and returns it); only the text boxes pass through PIL.
    """
    size = max(9, view_height // 26)
    command = "teleop (4ch bilateral)" if replay.command == "teleop" else f"command {replay.command}"
    lines = [replay.title, f"t {t_s:5.2f} s   paper {1e3 * replay.paper_height_m[k]:.1f} mm   {command}"]
    pad = max(2, size // 4)
    _text_box(frame, 0, 0, lines, size, pad, shade=True)
    if replay.theta_m is not None:
        half = frame.shape[1] // 2
        bottom = frame.shape[0] - size - 2 * pad
        for x, name in ((0, "master"), (half, "slave")):
            _text_box(frame, bottom, x, [name], size, pad, shade=False)
    return frame


def _text_box(frame: np.ndarray, top: int, left: int, lines: list[str], size: int, pad: int,
              shade: bool) -> None:  # fmt: skip
    """White text on the frame region at (top, left), on a darkened box when ``shade``."""
    from PIL import Image, ImageDraw

    h = min(frame.shape[0] - top, len(lines) * (size + pad) + pad)
    w = min(frame.shape[1] - left, int(0.62 * size * max(len(s) for s in lines)) + 2 * pad)
    region = frame[top : top + h, left : left + w]
    if shade:
        region[...] = (region * 0.35).astype(np.uint8)
    img = Image.fromarray(np.ascontiguousarray(region))
    draw = ImageDraw.Draw(img)
    for j, text in enumerate(lines):
        draw.text((pad, pad + j * (size + pad)), text, fill=(255, 255, 255), font=_font(size))
    region[...] = np.asarray(img)


_FONTS: dict[int, object] = {}


def _font(size: int):
    from PIL import ImageFont

    if size not in _FONTS:
        _FONTS[size] = ImageFont.load_default(size=size)
    return _FONTS[size]


def render_clip(
    replay: Replay, out_path: str | Path, settings: ClipSettings | None = None,
    renderer: ClipRenderer | None = None,
) -> ClipStats:  # fmt: skip
    """Render ``replay`` to ``out_path`` (an .mp4, written atomically); returns what was written.

    ``renderer`` reuses an open :class:`ClipRenderer` of the same size (the report's clips).
    """
    from bilateral_il.io import atomic_path

    s = settings or ClipSettings()
    av = require_av()
    out_path = Path(out_path)
    if out_path.suffix.lower() != ".mp4":
        raise UserError(f"{out_path}: clips are H.264 in MP4; name the file *.mp4")
    samples = frame_samples(replay.frames, s.fps, s.start_s, s.end_s)
    if not len(samples):
        raise UserError(
            f"clip window {s.start_s:g}-{s.end_s} s holds no frame of a {replay.duration_s:g} s record"
        )
    own = renderer is None
    if own:
        renderer = ClipRenderer(s.width, s.height, s.shadows, s.antialias)
    elif (renderer.width, renderer.height, renderer.antialias) != (s.width, s.height, s.antialias):
        raise ValueError("renderer size or antialiasing differs from the clip settings")
    renderer.shadows = s.shadows
    width = s.width * (1 if replay.theta_m is None else 2)
    t0 = time.perf_counter()
    n = 0
    try:
        with atomic_path(out_path) as tmp:
            with av.open(str(tmp), mode="w", format="mp4", options={"movflags": "+faststart"}) as container:
                stream = container.add_stream("libx264", rate=s.fps)
                stream.width, stream.height, stream.pix_fmt = width, s.height, "yuv420p"
                stream.time_base = Fraction(1, s.fps)
                stream.options = {"crf": str(s.crf), "preset": s.preset}
                for frame in renderer.frames(replay, s):
                    vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="rgb24")
                    vf.pts = n
                    container.mux(stream.encode(vf))
                    n += 1
                container.mux(stream.encode(None))
    finally:
        if own:
            renderer.close()
    wall = time.perf_counter() - t0
    return ClipStats(out_path, n, width, s.height, s.fps, n / s.fps, wall, out_path.stat().st_size)
