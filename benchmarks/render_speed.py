"""Rendering speed of a 13 s episode at 640 x 480, 30 fps, against the bare replay (prints numbers).

One 13 s demonstration is simulated first (``run_teleop``, 45 mm, seed 0); then, in the same
process and on the same machine, each is timed over its 390 frames:

- *bare replay*: what every frame costs without OpenGL: the nearest 1 kHz sample's angles
  written into the visual model (``mj_kinematics``) and the ink since the last frame drawn
  into the paper's texture (:meth:`ClipRenderer.frames` with ``gl=False``);
- *render*: the same plus the texture upload, the offscreen render and the overlay (no file);
- *clip*: :func:`render_clip`, everything including H.264 encoding into an MP4: the slave
  alone as an autonomous run shows it (the goal: <= 1x real time, i.e. <= 13 s), and the
  teleop view (master and slave side by side, two renders a frame, 1280 x 480).

Wall time is what a user waits; CPU time (all threads of this process: Mesa's llvmpipe
renders on several) shows the work when other processes share the machine. The load
average is printed before and after. Run: ``.venv/bin/python benchmarks/render_speed.py``.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

import bilateral_il  # noqa: F401  (MUJOCO_GL default before mujoco is imported)
from bilateral_il.render.clip import ClipRenderer, ClipSettings, render_clip
from bilateral_il.render.source import replay_from_record
from bilateral_il.task import HeightSchedule
from bilateral_il.teleop.loop import TeleopSettings, run_teleop


def timed(fn) -> tuple[float, float]:
    """(wall s, CPU s) of ``fn()``."""
    w0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w0, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration-s", type=float, default=13.0)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--shadows", action="store_true")
    ap.add_argument("--antialias", action="store_true")
    args = ap.parse_args()
    print(f"load average before: {os.getloadavg()[0]:.2f} ({os.cpu_count()} CPU cores)")
    records, metas = run_teleop(
        [HeightSchedule.constant(45.0)], [0], TeleopSettings(duration_s=args.duration_s)
    )
    rec = records[0]
    slave = {k: v for k, v in rec.items() if k not in ("action", "truth.theta_m")}
    run = replay_from_record(slave, {"command": "fb"}, "13 s run (slave)")
    teleop = replay_from_record(rec, metas[0], "13 s teleop")
    s = ClipSettings(width=args.width, height=args.height, shadows=args.shadows, antialias=args.antialias)
    video_s = args.duration_s
    rows = []
    with ClipRenderer(s.width, s.height, s.shadows, s.antialias) as r:
        for _ in r.frames(run, s):  # warm-up (first upload, fonts)
            break
        rows.append(
            ("bare replay (pose + ink, no GL)", *timed(lambda: sum(1 for _ in r.frames(run, s, gl=False))))
        )
        rows.append(("render (upload + render + overlay)", *timed(lambda: sum(1 for _ in r.frames(run, s)))))
        with tempfile.TemporaryDirectory() as tmp:
            rows.append(
                ("clip, slave (+ H.264 to MP4)", *timed(lambda: render_clip(run, Path(tmp) / "a.mp4", s, r)))
            )
            size = (Path(tmp) / "a.mp4").stat().st_size
            rows.append(
                (
                    "clip, teleop master | slave",
                    *timed(lambda: render_clip(teleop, Path(tmp) / "b.mp4", s, r)),
                )
            )
    frames = int(round(video_s * s.fps))
    base = rows[0][1]
    print(f"{video_s:g} s episode, {frames} frames at {s.fps} fps, {s.width}x{s.height} per view, "
          f"shadows {'on' if s.shadows else 'off'}, antialias {'on' if s.antialias else 'off'}, "
          f"MUJOCO_GL={os.environ.get('MUJOCO_GL')}")  # fmt: skip
    print(f"{'':38s} {'wall s':>7s} {'CPU s':>7s} {'ms/frame':>9s} {'x real time':>12s} {'/ bare':>7s}")
    for name, wall, cpu in rows:
        print(f"{name:38s} {wall:7.2f} {cpu:7.2f} {1e3 * wall / frames:9.1f} {wall / video_s:12.2f} "
              f"{wall / base:7.1f}")  # fmt: skip
    clip_wall = rows[2][1]
    print(f"slave clip: {clip_wall:.1f} s for {video_s:g} s of video = {clip_wall / video_s:.2f}x real time "
          f"(goal <= 1.00x), {size / 1024:.0f} KiB")  # fmt: skip
    print(f"load average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    from bilateral_il.experiments.provenance import print_provenance_at_exit

    print_provenance_at_exit()
    np.set_printoptions(precision=3)
    main()
