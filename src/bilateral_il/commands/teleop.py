"""``bilateral-il teleop``: one 4ch bilateral episode with its record, summary and plots.

``--device sim`` (default) runs the batch simulator as fast as it can; ``--device
sim-realtime`` runs the same world paced by the wall clock through the real-time runtime;
``--device touch --master NAME --slave NAME`` drives two Touch devices (docs/hardware.md).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from bilateral_il import progress
from bilateral_il.commands._common import (
    add_episode_output_arguments,
    add_task_argument,
    check_output_dir,
    check_record_memory,
    duration_s,
    exit_code,
    height_schedule,
    nonneg_int,
    open_viewer,
    realism_settings,
    servo_tick,
    task_from_args,
)
from bilateral_il.io import atomic_dir, write_json_atomic
from bilateral_il.task import HeightSchedule
from bilateral_il.teleop.episode import write_plots
from bilateral_il.teleop.loop import TeleopSettings, run_teleop


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "teleop",
        help="run one teleoperated (4ch bilateral) episode in the simulator",
        description="The virtual operator draws arcs through A and B with the master; the "
        "slave follows under 4ch bilateral control at 1 kHz. Writes record.npz (every "
        "signal at 1 kHz), summary.json (4ch figures, success) and PNG plots.",
    )
    p.add_argument("--height-mm", type=height_schedule, default="45", metavar="H",
                   help="paper height in mm (10-80), or a schedule such as 45,31@6")  # fmt: skip
    p.add_argument("--duration-s", type=duration_s, default=13.0)
    p.add_argument("--seed", type=nonneg_int, default=0)
    add_task_argument(p)
    add_episode_output_arguments(p, master=True)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    schedule = args.height_mm
    servo_tick(args)
    task = args.task = task_from_args(args)
    check_record_memory(1, args.duration_s, f"teleop --duration-s {args.duration_s:g}")
    out = check_output_dir(args.out, args.overwrite, kind="teleop")
    from bilateral_il.sim.world import SimConfig

    sim, link = realism_settings(args, SimConfig())
    settings = TeleopSettings.for_task(task, duration_s=args.duration_s, sim=sim, link=link)
    viewer = open_viewer(args)
    if args.device != "sim":
        return _run_realtime(args, schedule, out, settings)
    steps = int(round(args.duration_s * 1000))
    t0 = time.perf_counter()
    try:
        with progress.bar(total=steps, unit="ms", desc=f"teleop {schedule.label()} mm", leave=False) as bar:
            records, metas = run_teleop([schedule], [args.seed], settings, bar.update, on_step=viewer)
    finally:
        if viewer is not None:
            viewer.close()
    wall_s = time.perf_counter() - t0
    record, meta = records[0], metas[0]
    summary = args.task.summarize(record)
    summary.update(
        height_schedule_mm=schedule.label(), duration_s=args.duration_s, seed=args.seed,
        wall_time_s=wall_s, real_time_factor=args.duration_s / wall_s,
    )  # fmt: skip
    with atomic_dir(out, marker="teleop") as tmp:
        np.savez_compressed(tmp / "record.npz", **record)
        write_json_atomic(tmp / "meta.json", meta)
        write_json_atomic(tmp / "summary.json", summary)
        write_plots(record, tmp, f"teleop {schedule.label()} mm, seed {args.seed}", settings.task)
    m = summary["metrics"]

    def f(key: str, fmt: str) -> str:
        return "n/a" if m.get(key) is None else format(m[key], fmt)

    print(
        f"teleop {schedule.label()} mm, {args.duration_s:g} s, seed {args.seed}: "
        f"sync {f('sync_position_rms_rad', '.4f')} rad, force-sum ratio "
        f"{f('force_sum_ratio', '.3f')}, RFOB error {f('rfob_rel_error', '.3f')}, contact "
        f"{f('contact_fraction', '.2f')}; {summary['reason']}"
    )
    print(f"wrote {out}/ (record.npz, summary.json, PNGs) in {wall_s:.1f} s")
    return 0


def _run_realtime(args: argparse.Namespace, schedule: HeightSchedule, out, settings: TeleopSettings) -> int:
    from bilateral_il.runtime.api import hardware_teleop_summary, realtime_teleop, write_timing
    from bilateral_il.teleop.episode import write_plots

    result, meta = realtime_teleop(args.device, settings, schedule, args.seed, args.master, args.slave,
                                   args.libhd, tick=args.servo)  # fmt: skip
    record = result.record
    hardware = args.device == "touch"
    summary = hardware_teleop_summary(record) if hardware else args.task.summarize(record)
    label = f"teleop {args.device}" + ("" if hardware else f" {schedule.label()} mm, seed {args.seed}")
    summary.update(device=args.device, duration_s=args.duration_s, ended_by=result.ended_by,
                   stop_reason=result.stop_reason, realtime=result.realtime)  # fmt: skip
    if not hardware:
        summary.update(height_schedule_mm=schedule.label(), seed=args.seed)
    with atomic_dir(out, marker="teleop") as tmp:
        np.savez_compressed(tmp / "record.npz", **record)
        write_json_atomic(tmp / "meta.json", meta)
        write_json_atomic(tmp / "summary.json", summary)
        if len(record["action"]):
            if hardware:
                from bilateral_il.plots import plot_joints, plot_theta1_tau1

                plot_theta1_tau1([record], [label], tmp / "theta1_tau1.png", title=label)
                plot_joints([record], [label], tmp / "joints.png", title=label)
            else:
                write_plots(record, tmp, label, settings.task)
        write_timing(result, tmp, label)
    rt = result.realtime
    sync = summary["metrics"].get("sync_position_rms_rad")
    print(f"{label}: {result.ended_by}{' (' + result.stop_reason + ')' if result.stop_reason else ''}; "
          f"sync {'n/a' if sync is None else format(sync, '.4f')} rad; {rt['ticks']} ticks, period p99 "
          f"{rt['period_p99_us'] or 0:.0f} µs, {rt['deadline_misses']} deadline misses")  # fmt: skip
    print(f"wrote {out}/ (record.npz, summary.json, PNGs)")
    return exit_code(result.ended_by)
