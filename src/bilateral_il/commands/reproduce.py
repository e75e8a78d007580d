"""``bilateral-il reproduce``: rerun the paper's experiment end to end and write the report."""

from __future__ import annotations

import argparse
import time

from bilateral_il.commands._common import (
    add_executor_arguments,
    add_progress_argument,
    add_task_argument,
    check_executor_options,
    check_output_dir,
    positive_int,
    task_from_args,
)
from bilateral_il.errors import UserError


def register(subparsers: argparse._SubParsersAction) -> None:
    from bilateral_il.experiments.reproduce import PRESETS

    p = subparsers.add_parser(
        "reproduce",
        help="collect, train the seven models, run them at five heights, write the report",
        description="Reruns the paper's experiment (demonstrations, the seven trained "
        "configurations of Table I, autonomous runs at 70/55/45/31/19 mm with conv and fb) and "
        "writes OUT/report/report.md and report.html beside the paper's tables, with a video clip "
        "per Table II row at 45 mm and per sudden-change row when PyAV and OpenGL are there (--video "
        "requires them, --no-video skips them). Re-running "
        "with the same --out reuses finished stages (and jobs). --executor ray runs the jobs on Ray "
        "(docs/scaling.md).",
    )
    p.add_argument("--out", required=True)
    p.add_argument("--preset", choices=sorted(PRESETS), default="paper",
                   help="paper (the paper's settings; default), quick (minutes), tiny (tests)")  # fmt: skip
    p.add_argument("--workers", type=positive_int, default=None,
                   help="processes for training and run batches (default: min(2, CPU cores)); "
                   "results do not depend on it")  # fmt: skip
    p.add_argument("--robustness", action="store_true",
                   help="also run every model under model error (mismatch 0/1/2), link delay "
                   "(2, 5 ms), a softer and a stiffer paper, and add the robustness table")  # fmt: skip
    add_executor_arguments(p)
    p.add_argument("--lerobot-act", action="store_true",
                   help="add LeRobot 0.4.4's own ACT as a row, raced over the same training seeds as "
                   "our ACT's row (needs lerobot: run in .venv-lerobot-act, make lerobot-act; "
                   "docs/training.md)")  # fmt: skip
    video = p.add_mutually_exclusive_group()
    video.add_argument("--video", action="store_true",
                       help="require the report's clips: stop at the start (exit 2) if PyAV or OpenGL "
                       "is missing; by default they are skipped then, with one line")  # fmt: skip
    video.add_argument("--no-video", action="store_true",
                       help="skip the report's clips (they need PyAV and GL; docs/videos.md)")  # fmt: skip
    add_task_argument(p)
    add_progress_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from bilateral_il.experiments.reproduce import PRESETS, reproduce

    # Reusing a previous run's stages is the point, so an existing folder is fine, but only
    # one this tool made (its marker file): nothing else in it could be told from our own.
    check_executor_options(args)
    check_output_dir(args.out, overwrite=False, reuse=True, kind="reproduce")
    if args.executor == "ray" and args.workers is not None:
        raise UserError("--workers is for --executor local; Ray runs as many jobs as the cluster has CPUs")
    video = not args.no_video
    if video:
        missing = video_unavailable()
        if missing and args.video:
            raise UserError(f"{missing}; --video requires the clips (leave it out to skip them)")
        if missing:  # an optional part: the report is written without its clips
            print(f"note: the report's clips are skipped: {missing}; then rerun with the same --out "
                  "to add them (docs/videos.md)")  # fmt: skip
            video = False
    preset = PRESETS[args.preset].for_task(task_from_args(args).name)
    if args.lerobot_act:
        from dataclasses import replace

        from bilateral_il.experiments.presets import LEROBOT_ACT_CONFIGS
        from bilateral_il.policies.lerobot_act import import_lerobot_act

        import_lerobot_act()  # one line before any work when lerobot is missing
        preset = replace(preset, configs=preset.configs + LEROBOT_ACT_CONFIGS)
    from bilateral_il.scaling import make_executor

    executor = make_executor(args.executor, workers=args.workers or 1, address=args.ray_address,
                             shared_fs=args.ray_shared_fs)  # fmt: skip
    t0 = time.perf_counter()
    try:
        md, html, times = reproduce(args.out, preset, workers=args.workers, robustness=args.robustness,
                                    executor=None if args.executor == "local" else executor,
                                    video=video)  # fmt: skip
    finally:
        executor.close()
    for stage, sec in times.seconds.items():
        print(f"  {stage:8s} {sec:7.1f} s")
    for stage, reused in times.reused.items():
        if reused:
            print(f"  {stage:8s} reused from {args.out}")
    print(f"reproduce --preset {args.preset}: done in {time.perf_counter() - t0:.1f} s")
    print(f"report: {md}")
    print(f"        {html}")
    return 0


def video_unavailable() -> str | None:
    """Why the report's clips cannot be rendered here (PyAV or an OpenGL context missing), or None."""
    try:
        from bilateral_il.render.clip import ClipRenderer, require_av

        require_av()
        ClipRenderer(16, 16).close()
    except UserError as exc:
        return str(exc)
    return None
