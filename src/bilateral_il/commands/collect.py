"""``bilateral-il collect``: the paper's demonstrations (Sec. IV-A) as a LeRobot v3 dataset.

With ``--device touch --master NAME --slave NAME`` a person demonstrates on two Touch
devices instead: one prompted trial per paper height and trial (docs/hardware.md). With
``--device sim-realtime`` the virtual operator demonstrates in real time, one trial after
another, the 1 kHz tick in C paced by the wall clock: the same episodes as ``--device sim``.

Defaults follow the paper: the arcs (``--task``, docs/tasks.md), paper heights 70, 45 and
19 mm (the task's training heights), 5 trials each, 13 s per trial at 1 kHz. Episode
``i`` (in height-major order) uses seed ``seed * 10000 + i``, so a
trial's demonstration depends only on ``--seed`` and its index. Trials run as simulated
batches of ``--batch-size`` (default: 2 per CPU on the compiled loop, else 8); while the next
batch simulates, each finished batch's episodes are committed to the dataset one by one
(atomically), so an interruption keeps every committed episode.
"""

from __future__ import annotations

import argparse
import os
import time

from bilateral_il.commands._common import (
    add_device_arguments,
    add_progress_argument,
    add_realism_arguments,
    add_task_argument,
    batch_count,
    check_output_dir,
    check_record_memory,
    duration_s,
    height_mm,
    nonneg_int,
    realism_settings,
    servo_tick,
    task_from_args,
    trial_count,
)
from bilateral_il.errors import UserError
from bilateral_il.task import TRAIN_HEIGHTS_MM
from bilateral_il.teleop.collect import TASK_TEXT, build_config, collect, collect_touch, episode_seed

__all__ = ["TASK_TEXT", "collect", "episode_seed", "register", "run"]


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "collect",
        help="collect teleoperated demonstrations into a dataset",
        description=__doc__.splitlines()[0].split(": ", 1)[1],
    )
    p.add_argument("--out", required=True, help="dataset folder (LeRobot v3 layout)")
    p.add_argument("--heights-mm", type=height_mm, nargs="+", default=None,
                   help=f"paper heights (default: the task's training heights; the arcs' "
                        f"{' '.join(f'{h:g}' for h in TRAIN_HEIGHTS_MM)})")  # fmt: skip
    p.add_argument("--trials-per-height", type=trial_count, default=5)
    p.add_argument("--duration-s", type=duration_s, default=13.0)
    p.add_argument("--seed", type=nonneg_int, default=0)
    add_task_argument(p)
    p.add_argument("--surfaces", nargs="+", default=None, metavar="NAME",
                   help="surfaces under the pen, each at every height (board, foam, sponge; default: the "
                        "task's training surfaces, the paper on the desk for the arcs)")  # fmt: skip
    p.add_argument("--batch-size", type=batch_count, default=None,
                   help="trials simulated together (default: 2 per CPU on the compiled loop, "
                        "else 8)")  # fmt: skip
    p.add_argument(
        "--operator-option",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set an OperatorConfig field, e.g. modulation_frac=0.05 (JSON value; repeatable)",
    )
    p.add_argument(
        "--sim-option",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set a SimConfig field, e.g. contact_solref=[0.1,1] (JSON value; repeatable)",
    )
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--overwrite", action="store_true", help="replace an existing dataset")
    mode.add_argument("--append", action="store_true", help="add episodes to an existing dataset")
    add_device_arguments(p, master=True)
    add_realism_arguments(p)
    add_progress_argument(p)
    p.set_defaults(func=run)


def _surfaces(args: argparse.Namespace) -> list[str | None] | None:
    from bilateral_il.task import SURFACES

    for sf in args.surfaces or []:
        if sf not in SURFACES:
            raise UserError(f"--surfaces {sf}: unknown surface; choose among {', '.join(SURFACES)}")
    return args.surfaces


def run(args: argparse.Namespace) -> int:
    from bilateral_il.sim.world import SimConfig
    from bilateral_il.teleop.collect import parse_options
    from bilateral_il.teleop.loop import TeleopSettings

    t0 = time.perf_counter()
    task = task_from_args(args)
    if args.heights_mm is None:
        args.heights_mm = list(task.heights_mm("train"))
    # a folder name, not a link, file, user's folder or other output; the writer takes the lock
    check_output_dir(args.out, args.overwrite, "dataset", kind="dataset", reuse=True, lock=False)
    n_trials = len(args.heights_mm) * args.trials_per_height * len(args.surfaces or [None])
    in_flight = 2 * min(n_trials, args.batch_size or 2 * max(1, len(os.sched_getaffinity(0))))
    check_record_memory(
        in_flight, args.duration_s, f"collect --duration-s {args.duration_s:g} ({in_flight} trials at once)"
    )
    sim, link = realism_settings(args, build_config(SimConfig, args.sim_option))
    if args.device == "touch":
        summaries = collect_touch(
            args.out, args.master, args.slave, args.heights_mm, args.trials_per_height, args.duration_s,
            args.libhd, args.overwrite, args.append, tick=servo_tick(args), task=task,
        )  # fmt: skip
        print(f"collected {len(summaries)} episodes on Touch devices into {args.out} "
              f"in {time.perf_counter() - t0:.1f} s")  # fmt: skip
        return 0
    if servo_tick(args) == "python" and args.device == "sim-realtime":
        raise UserError("collect --device sim-realtime runs the C tick only; "
                        "--servo python is for teleop and run")  # fmt: skip
    operator_type = type(task.operator_config())  # the task's demonstrator: its own fields too
    build_config(operator_type, args.operator_option)  # the options' own checks, one line each
    settings = TeleopSettings.for_task(
        task,
        parse_options(args.operator_option, operator_type),
        duration_s=args.duration_s,
        sim=sim,
        link=link,
    )
    summaries = collect(
        args.out, args.heights_mm, args.trials_per_height, args.duration_s, args.seed,
        args.batch_size, args.overwrite, args.append, settings=settings,
        realtime=args.device == "sim-realtime", task=task, surfaces=_surfaces(args),
    )  # fmt: skip
    ok = sum(s["all_goals_met"] for s in summaries)
    print(
        f"collected {len(summaries)} episodes into {args.out} in {time.perf_counter() - t0:.1f} s; "
        f"{ok}/{len(summaries)} meet every 4ch goal and {task.success_text}"
    )
    return 0
