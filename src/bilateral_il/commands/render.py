"""``bilateral-il render``: a video of a teleop record, an autonomous run or a dataset episode."""

from __future__ import annotations

import argparse
from pathlib import Path

from bilateral_il.commands._common import Number, nonneg_int
from bilateral_il.errors import UserError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "render",
        help="render a video (H.264 MP4, 30 fps) of a teleop record, a run or a dataset episode",
        description="Replays the recorded joint angles into the MuJoCo world at the video's frame "
        "rate, from a fixed camera on the pen, the paper and the marks A and B; the pen inks the "
        "paper while it touches it; an overlay gives time, paper height and the command (conv/fb). "
        "Teleop records show master and slave side by side. Needs the 'video' extra (PyAV) and an "
        "OpenGL backend (MUJOCO_GL=egl by default, osmesa where only OSMesa is installed).",
    )
    p.add_argument("source", nargs="?", metavar="RUN",
                   help="output folder of teleop or run (holding record.npz), or the record.npz")  # fmt: skip
    p.add_argument("--dataset", metavar="DIR", help="a dataset (collect's --out) instead of RUN")
    p.add_argument("--episode", type=nonneg_int, metavar="K", help="episode index of --dataset")
    p.add_argument("--out", required=True, metavar="CLIP.mp4", help="the video file to write")
    p.add_argument("--width", type=Number(int, low=16, high=1280), default=640,
                   help="width of one view [px], even (default 640)")  # fmt: skip
    p.add_argument("--height", type=Number(int, low=16, high=960), default=480,
                   help="height [px], even (default 480)")  # fmt: skip
    p.add_argument("--fps", type=Number(int, low=1, high=240), default=30,
                   help="frames per second (default 30)")  # fmt: skip
    p.add_argument("--start-s", type=Number(float, low=0.0), default=0.0,
                   help="start of the clip in the record [s]")  # fmt: skip
    p.add_argument("--end-s", type=Number(float, low=0.0, low_open=True), default=None,
                   help="end of the clip [s] (default: the end)")  # fmt: skip
    p.add_argument("--shadows", action="store_true", help="cast shadows (slower on a CPU renderer)")
    p.add_argument("--antialias", action="store_true", help="4x multisampling (about 2x slower on a CPU)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    p.add_argument("--task", metavar="NAME", default=None,
                   help="judge the ink (contact) by this task's geometry (docs/tasks.md; default: the "
                        "geometry the record holds)")  # fmt: skip
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from bilateral_il.render.clip import ClipSettings, render_clip, require_av
    from bilateral_il.render.source import load_dataset_episode, load_run_folder
    from bilateral_il.tasks import get_task

    if (args.source is None) == (args.dataset is None):
        raise UserError("give either RUN (a teleop or run folder) or --dataset DIR --episode K")
    if args.dataset is not None and args.episode is None:
        raise UserError("--dataset needs --episode K (the episode index)")
    if args.episode is not None and args.dataset is None:
        raise UserError("--episode needs --dataset DIR")
    out = Path(args.out)
    if out.suffix.lower() != ".mp4":
        raise UserError(f"--out {out}: clips are H.264 in MP4; name the file *.mp4")
    if out.is_dir():
        raise UserError(f"--out {out} is a folder; name the video file, e.g. {out / 'clip.mp4'}")
    if out.exists() and not args.overwrite:
        raise UserError(f"--out {out} already exists; pass --overwrite to replace it")
    settings = ClipSettings(width=args.width, height=args.height, fps=args.fps, start_s=args.start_s,
                            end_s=args.end_s, shadows=args.shadows, antialias=args.antialias)  # fmt: skip
    geometry = None if args.task is None else get_task(args.task).geometry()  # one line if unknown
    require_av()
    if args.dataset is not None:
        replay = load_dataset_episode(args.dataset, args.episode, geometry)
    else:
        replay = load_run_folder(args.source, geometry)
    stats = render_clip(replay, out, settings)
    print(
        f"wrote {out}: {stats.frames} frames, {stats.width}x{stats.height} at {stats.fps} fps "
        f"({stats.video_s:.1f} s of video, {replay.command}, {replay.angles} angles) in {stats.wall_s:.1f} s "
        f"({stats.real_time_factor:.2f}x real time), {stats.size_bytes / 1024:.0f} KiB"
    )
    return 0
