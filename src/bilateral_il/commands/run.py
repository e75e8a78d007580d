"""``bilateral-il run``: a trained policy drives the slave alone (paper Sec. III-C).

``--device sim`` (default): the batch simulator, fast, ``--trials`` seeds at once.
``--device sim-realtime``: one seed, the simulator paced by the wall clock, the policy in
its own 50 Hz thread (the real-time runtime). ``--device touch --slave NAME``: a Touch.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from bilateral_il import progress
from bilateral_il.commands._common import (
    MAX_TRIALS,
    add_episode_output_arguments,
    add_lpf_lead_argument,
    add_policy_latency_argument,
    add_task_argument,
    check_output_dir,
    check_record_memory,
    duration_s,
    exit_code,
    height_schedule,
    lpf_coefficient,
    nonneg_int,
    open_viewer,
    realism_settings,
    servo_tick,
    task_for_model,
    trial_count,
)
from bilateral_il.errors import UserError
from bilateral_il.evaluation.stats import wilson_interval
from bilateral_il.execution.command import check_compatible
from bilateral_il.execution.outputs import write_run_outputs
from bilateral_il.execution.runner import RunSettings, run_autonomous
from bilateral_il.io import atomic_dir, write_json_atomic
from bilateral_il.policies.policy import load_policy
from bilateral_il.task import HeightSchedule


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "run",
        help="autonomous execution of a trained policy (simulator or Touch)",
        description="Every 20 ms the policy predicts the next slave and master states from "
        "the measured slave state; the slave follows the command (conv: M̂, paper eqs. 3-5; "
        "fb: command feedback, eqs. 12-15) under its 1 kHz controller. With --trials N, N "
        "seeds (S, S+1, ...) run as one batch, each in OUT/seed-K/.",
    )
    p.add_argument("--model", required=True, metavar="DIR", help="checkpoint (train's --out)")
    p.add_argument("--height-mm", type=height_schedule, default="45", metavar="H",
                   help="paper height in mm, or a schedule such as 45,31@6 (31 mm from 6 s)")  # fmt: skip
    p.add_argument("--command", choices=["conv", "fb"], default="conv")
    p.add_argument("--duration-s", type=duration_s, default=13.0)
    p.add_argument("--seed", type=nonneg_int, default=0)
    add_task_argument(p, from_model=True)
    p.add_argument("--trials", type=trial_count, default=1,
                   help=f"seeds run as one batch (at most {MAX_TRIALS})")  # fmt: skip
    p.add_argument("--lpf-k", type=lpf_coefficient, default=0.5, help="LPF coefficient K of eq. 15")
    p.add_argument(
        "--lpf-rate",
        choices=["control", "policy"],
        default="control",
        help="step eq. 15's LPF every 1 ms (default) or every 20 ms policy step",
    )
    p.add_argument(
        "--command-hold",
        choices=["zoh", "linear"],
        default=RunSettings.command_hold,
        help=f"how the 20 ms command reaches the 1 ms controller (default {RunSettings.command_hold}; "
        "docs/execution.md)",
    )
    add_lpf_lead_argument(p)
    add_policy_latency_argument(p, realtime=True)
    add_episode_output_arguments(p, master=False)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    schedule = args.height_mm
    servo_tick(args)
    check_record_memory(
        args.trials, args.duration_s, f"run --trials {args.trials} --duration-s {args.duration_s:g}"
    )
    policy = load_policy(args.model)
    task = args.task = task_for_model(args, policy)
    check_compatible(args.command, policy.kind)
    sim, link = realism_settings(args, RunSettings().sim)
    out = check_output_dir(args.out, args.overwrite, kind="run", inputs={"--model": args.model})
    settings = RunSettings.for_task(
        task,
        duration_s=args.duration_s,
        command=args.command,
        lpf_k=args.lpf_k,
        lpf_rate=args.lpf_rate,
        command_hold=args.command_hold,
        lpf_lead=args.lpf_lead,
        sim=sim,
        link=link,
        policy_latency_ms=_latency(args),
    )
    viewer = open_viewer(args)
    if args.device != "sim":
        return _run_realtime(args, policy, schedule, out, settings)
    seeds = [args.seed + i for i in range(args.trials)]
    steps = int(round(args.duration_s * 1000))
    t0 = time.perf_counter()
    try:
        with progress.bar(total=steps, unit="ms", desc=f"{policy.kind} {args.command} {schedule.label()} mm",
                  leave=False) as bar:  # fmt: skip
            schedules = [schedule] * len(seeds)
            results = run_autonomous(policy, schedules, seeds, settings, bar.update, on_step=viewer)
    finally:
        if viewer is not None:
            viewer.close()
    wall_s = time.perf_counter() - t0
    rows = []
    with atomic_dir(out, marker="run") as tmp:
        for seed, res in zip(seeds, results, strict=False):
            res.meta["model"] = str(args.model)
            metrics = args.task.judge(res, policy.references)
            label = f"{policy.kind} {args.command} {schedule.label()} mm seed {seed}"
            target = tmp if len(seeds) == 1 else tmp / f"seed-{seed}"
            write_run_outputs(res, metrics, target, label, settings.task)
            rows.append({"seed": seed, **{k: metrics[k] for k in ("success", "reason", "loose")}})
        n_ok = sum(r["success"] for r in rows)
        n_loose = sum(r["loose"]["success"] for r in rows)
        lo, hi = wilson_interval(n_ok, len(rows))
        if len(seeds) > 1:
            write_json_atomic(tmp / "summary.json", {
                "trials": rows, "success_fraction": n_ok / len(rows), "success_wilson95": [lo, hi],
                "loose_success_fraction": n_loose / len(rows),
                "rule": "strict" if policy.references else "loose"})  # fmt: skip
    if not policy.references:
        print("note: the checkpoint holds no demonstration references; success is the loose rule")
    for r in rows:
        loose = "" if not policy.references else f" (loose: {'✓' if r['loose']['success'] else '✗'})"
        print(f"seed {r['seed']}: {'success' if r['success'] else 'failure'}{loose} — {r['reason']}")
    if len(seeds) > 1:
        rule = "strict" if policy.references else "loose"
        print(f"{rule}: {n_ok}/{len(rows)} succeeded (95 % interval {lo:.2f}-{hi:.2f}); "
              f"loose: {n_loose}/{len(rows)}")  # fmt: skip
    print(f"wrote {out}/ in {wall_s:.1f} s ({len(seeds) * args.duration_s / wall_s:.1f}x real time)")
    return 0


def _latency(args: argparse.Namespace) -> int:
    if args.policy_latency_ms is not None:
        return args.policy_latency_ms
    from bilateral_il.runtime.servo import DEFAULT_REALTIME_LATENCY_MS

    return DEFAULT_REALTIME_LATENCY_MS if args.device in ("sim-realtime", "touch") else 0


def _run_realtime(
    args: argparse.Namespace, policy, schedule: HeightSchedule, out, settings: RunSettings
) -> int:
    from bilateral_il.runtime.api import hardware_run_metrics, realtime_run, write_timing

    hardware = args.device == "touch"
    if args.trials != 1 and hardware:
        raise UserError(f"--device {args.device} runs one trial at a time; drop --trials {args.trials}")
    runs = []  # sim-realtime --trials N: one after another; a signal ends the series (kept so far)
    for seed in [args.seed + i for i in range(args.trials)]:
        res, session = realtime_run(policy, args.device, settings, schedule, seed, args.slave, args.libhd,
                                    tick=args.servo)  # fmt: skip
        res.meta["model"] = str(args.model)
        if hardware:
            metrics = hardware_run_metrics(res, settings.task, policy.references)
            label = f"{policy.kind} {args.command} touch {args.slave}"
        else:
            metrics = args.task.judge(res, policy.references)
            label = f"{policy.kind} {args.command} {schedule.label()} mm seed {seed} (sim-realtime)"
        metrics.update(device=args.device, ended_by=session.ended_by, realtime=session.realtime)
        runs.append((seed, res, session, metrics, label))
        if exit_code(session.ended_by):
            break
    with atomic_dir(out, marker="run") as tmp:
        for seed, res, session, metrics, label in runs:
            target = tmp if args.trials == 1 else tmp / f"seed-{seed}"
            if hardware:
                from bilateral_il.plots import plot_joints, plot_theta1_tau1

                np.savez_compressed(tmp / "record.npz", **res.record)
                write_json_atomic(tmp / "meta.json", res.meta)
                write_json_atomic(tmp / "summary.json", {"label": label, **metrics})
                if session.ticks:
                    plot_theta1_tau1([res.record], [label], tmp / "theta1_tau1.png", title=label)
                    plot_joints([res.record], [label], tmp / "joints.png", title=label)
            else:
                write_run_outputs(res, metrics, target, label, settings.task, plots=session.ticks > 0)
            write_timing(session, target, label)
        if args.trials > 1:
            rows = []
            for seed, _, se, m, _ in runs:
                keys = ("late_predictions", "policy_misses", "deadline_misses")
                counts = {k: se.realtime.get(k, 0) for k in keys}
                rows.append({"seed": seed, "success": m["success"], "reason": m["reason"],
                             "ended_by": se.ended_by, **counts})  # fmt: skip
            n_ok = sum(bool(r["success"]) for r in rows)
            write_json_atomic(tmp / "summary.json", {
                "trials": rows, "success_fraction": n_ok / len(rows),
                "success_wilson95": list(wilson_interval(n_ok, len(rows))),
                "late_predictions": sum(r["late_predictions"] for r in rows),
                "deadline_misses": sum(r["deadline_misses"] for r in rows)})  # fmt: skip
    for _, _, session, metrics, label in runs:
        rt = session.realtime
        verdict = "n/a (no ground truth)" if metrics["success"] is None else (
            "success" if metrics["success"] else "failure")  # fmt: skip
        print(f"{label}: {session.ended_by}; {verdict}"
              f"{' — ' + metrics['reason'] if metrics.get('reason') else ''}")  # fmt: skip
        print(f"  {rt['ticks']} ticks ({rt.get('servo', 'Python')} tick), period p50 "
              f"{rt['period_p50_us'] or 0:.0f} µs / p99 {rt['period_p99_us'] or 0:.0f} µs, "
              f"{rt['deadline_misses']} deadline misses; policy p99 "
              f"{rt['policy_latency_p99_ms'] or 0:.2f} ms (δ {settings.policy_latency_ms} ms), "
              f"{rt.get('late_predictions', 0)} late predictions and {rt['policy_misses']} misses of "
              f"{rt['policy_requests']}")  # fmt: skip
    print(f"wrote {out}/")
    return max(exit_code(se.ended_by) for _, _, se, _, _ in runs)
