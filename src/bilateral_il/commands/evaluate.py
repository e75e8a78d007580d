"""``bilateral-il evaluate``: one checkpoint on the dev or test protocol, strict and loose.

Runs the policy at every height of the protocol (dev: 62, 38, 25 mm; test: the paper's
70, 55, 45, 31, 19 mm) with ``--seeds`` run seeds of that protocol, as one simulated batch
per command, and prints per height and command the strict success with its 95 % Wilson
interval, the loose success and the median fidelity ratios. This is the closed-loop score
that every choice (recipe, epochs, checkpoint, LPF reading) is made on; see
docs/evaluation.md. Writes ``OUT/results.json`` (one row per run, every metric).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from bilateral_il import progress
from bilateral_il.commands._common import (
    Number,
    add_lpf_lead_argument,
    add_policy_latency_argument,
    add_progress_argument,
    add_task_argument,
    check_output_dir,
    check_record_memory,
    duration_s,
    task_for_model,
)
from bilateral_il.errors import UserError
from bilateral_il.evaluation.protocols import MAX_PROTOCOL_SEEDS, PROTOCOLS
from bilateral_il.evaluation.stats import wilson_interval
from bilateral_il.execution.command import check_compatible
from bilateral_il.execution.runner import RunSettings, run_autonomous
from bilateral_il.experiments.provenance import provenance
from bilateral_il.io import atomic_dir, write_json_atomic
from bilateral_il.policies.policy import load_policy


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "evaluate",
        help="score a checkpoint on the dev (or test) protocol: strict and loose success",
        description=__doc__.splitlines()[0].split(": ", 1)[1],
    )
    p.add_argument("--model", required=True, metavar="DIR", help="checkpoint (train's --out)")
    p.add_argument("--protocol", choices=sorted(PROTOCOLS), default="dev",
                   help="dev (default; where choices are made) or test (for reporting only)")  # fmt: skip
    p.add_argument("--seeds", type=Number(int, low=1, high=MAX_PROTOCOL_SEEDS), default=3,
                   help=f"run seeds per height (default 3, at most {MAX_PROTOCOL_SEEDS}: the protocols' "
                   "seeds stay apart from each other's and the selection's)")  # fmt: skip
    p.add_argument("--command", choices=["conv", "fb", "both"], default="both")
    p.add_argument("--duration-s", type=duration_s, default=13.0)
    p.add_argument("--lpf-rate", choices=["control", "policy"], default=RunSettings.lpf_rate)
    p.add_argument("--command-hold", choices=["zoh", "linear"], default=RunSettings.command_hold)
    add_lpf_lead_argument(p)
    add_policy_latency_argument(p)
    p.add_argument("--data", metavar="DIR", default=None,
                   help="the training dataset, for the diagnostics (step slopes on the validation "
                        "demonstrations, the replay baseline); default: the one the checkpoint "
                        "records")  # fmt: skip
    p.add_argument(
        "--no-diagnostics", action="store_true", help="skip the step slopes and the replay baseline"
    )
    p.add_argument("--out", required=True)
    p.add_argument("--overwrite", action="store_true")
    add_task_argument(p, from_model=True)
    add_progress_argument(p)
    p.set_defaults(func=run)


def _diagnostics(args: argparse.Namespace, policy, settings: RunSettings, commands: list[str],
                 task=None) -> dict | None:  # fmt: skip
    """Step slopes on the validation demonstrations and the replay baseline (None: no dataset)."""
    from pathlib import Path

    from bilateral_il.datasets import is_dataset, load_dataset
    from bilateral_il.execution.diagnostics import replay_baseline, step_slopes

    cfg = policy.checkpoint_config or {}
    root = args.data or (cfg.get("dataset") or {}).get("root")
    if not root or not is_dataset(root):
        if args.data:
            raise UserError(
                f"--data {args.data} is not a dataset (the folder written by bilateral-il collect)"
            )
        print(f"diagnostics skipped: the training dataset {root!r} is not here; give it with --data DIR")
        return None
    ds = load_dataset(Path(root))
    val_ids = set((cfg.get("dataset") or {}).get("val_episodes") or [])
    val = [e for e in ds.episodes if e.index in val_ids] or list(ds.episodes)
    # the step slopes read an LSTM model's one-step forward; a chunking model (ACT) has none
    slopes = None if policy.kind in ("act", "lerobot_act") else step_slopes(policy, val).to_dict()
    replay = replay_baseline(ds.episodes, policy.references, commands, settings, task)
    return {"dataset": str(root), "validation_episodes": sorted(val_ids),
            "step_slopes": slopes, "replay": [r.to_dict() for r in replay]}  # fmt: skip


def print_diagnostics(diag: dict) -> None:
    """The step slopes and the replay rows, as ``evaluate`` prints them."""
    sl = diag["step_slopes"]
    if sl is not None:  # (None for ACT: no one-step forward)
        m = " ".join(f"θ{j + 1} {v:.2f}" for j, v in enumerate(sl["master"]))
        line = "open-loop step slope (validation demos, teacher forced; 1 = the demonstrated 20 ms step): "
        line += f"M̂ {m}"
        line += f" (θ1 calibration {sl['master_calibration'][0]:.2f})"
        if sl["slave"] is not None:
            line += "; Ŝ " + " ".join(f"θ{j + 1} {v:.2f}" for j, v in enumerate(sl["slave"]))
        print(line)
    for r in diag["replay"]:
        per = "—" if r["period_ratio"] is None else f"{r['period_ratio']:.2f}"
        amp = "—" if r["amplitude_ratio"] is None else f"{r['amplitude_ratio']:.2f}"
        print(
            f"replay baseline {r['command']:4s} (the demonstrations' own S and M, {r['n']} runs at their "
            f"heights): strict {r['strict']}/{r['n']}, loose {r['loose']}/{r['n']}, amp {amp}, period {per}"
        )


def _median(rows: list[dict], key: str) -> str:
    from bilateral_il.execution.diagnostics import median_fidelity

    m = median_fidelity(rows, key)
    return "—" if m is None else f"{m:.2f}"


def run(args: argparse.Namespace) -> int:
    if not (args.duration_s > 0 and np.isfinite(args.duration_s)):
        raise UserError(f"--duration-s must be a positive number, got {args.duration_s}")
    policy = load_policy(args.model)
    task = task_for_model(args, policy)
    if not policy.references:
        raise UserError(
            f"{args.model} holds no demonstration references (trained on data without ground truth); "
            "strict success cannot be judged"
        )
    commands = ["conv", "fb"] if args.command == "both" else [args.command]
    if policy.kind == "s2m":
        commands = [c for c in commands if c == "conv"]
    for c in commands:
        check_compatible(c, policy.kind)
    proto = task.protocol(args.protocol)
    conditions = proto.conditions()  # heights × surfaces (the paper on the desk for the arcs)
    n_runs = len(conditions) * args.seeds
    check_record_memory(n_runs, args.duration_s, f"evaluate --seeds {args.seeds} ({n_runs} runs at once)")
    out = check_output_dir(args.out, args.overwrite, kind="evaluate",
                           inputs={"--model": args.model, "--data": args.data})  # fmt: skip
    envs = [(cond, s) for cond in conditions for s in proto.seeds(args.seeds)]
    rows: list[dict] = []
    t0, started = time.perf_counter(), time.time()
    for c in commands:
        settings = RunSettings.for_task(task, duration_s=args.duration_s, command=c, lpf_rate=args.lpf_rate,
                                     command_hold=args.command_hold, lpf_lead=args.lpf_lead,
                                     policy_latency_ms=args.policy_latency_ms)  # fmt: skip
        steps = int(round(args.duration_s * 1000))
        desc = f"{policy.kind} {c} ({len(envs)} runs)"
        with progress.bar(total=steps, unit="ms", desc=desc, leave=False) as bar:
            results = run_autonomous(policy, [cond for cond, _ in envs], [s for _, s in envs], settings,
                                     bar.update)  # fmt: skip
        for (cond, s), res in zip(envs, results, strict=True):
            m = task.judge(res, policy.references)
            where = {"height_mm": cond.initial_mm} | ({"surface": cond.surface} if cond.surface else {})
            rows.append({"protocol": proto.name, "command": c, **where, "seed": s, **m})
    diag = None if args.no_diagnostics else _diagnostics(args, policy, settings, commands, task)
    with atomic_dir(out, marker="evaluate") as tmp:  # the old results stay until the new are whole
        write_json_atomic(tmp / "results.json", {
            "model": str(args.model), "task": task.name, "protocol": proto.name, "lpf_rate": args.lpf_rate,
            "command_hold": args.command_hold, "lpf_lead": args.lpf_lead,
            "policy_latency_ms": args.policy_latency_ms,
            "diagnostics": diag, "rows": rows,
            "provenance": provenance(started=started)})  # fmt: skip
    lpf = "1 ms" if args.lpf_rate == "control" else "20 ms"
    print(f"{args.model} on the {proto.name} protocol ({args.seeds} seeds per height, "
          f"hold {args.command_hold}, LPF every {lpf}, "
          f"policy latency {args.policy_latency_ms} ms):")  # fmt: skip
    cols = task.summary_columns
    width = 14 if any(cond.surface for cond in conditions) else 7
    print(
        f"{'command':8s} {'height':>{width}s}  {'strict':>18s}  {'loose':>6s}  "
        + " ".join(f"{h:>7s}" for h, _ in cols)
    )
    for c in commands:
        for cond in [*conditions, None]:
            mine = [r for r in rows if r["command"] == c and (cond is None or (
                r["height_mm"] == cond.initial_mm and r.get("surface") == cond.surface))]  # fmt: skip
            k = sum(r["success"] for r in mine)
            lo, hi = wilson_interval(k, len(mine))
            loose = sum(r["loose"]["success"] for r in mine)
            where = "all" if cond is None else f"{cond.initial_mm:g} mm {cond.surface or ''}".rstrip()
            figs = " ".join(f"{_median(mine, key):>7s}" for _, key in cols)
            print(f"{c:8s} {where:>{width}s}  {k:3d}/{len(mine):<3d} [{lo:.2f}-{hi:.2f}]  "
                  f"{loose:3d}/{len(mine):<3d} {figs}")  # fmt: skip
    if diag is not None:
        print_diagnostics(diag)
    print(f"wrote {out}/results.json in {time.perf_counter() - t0:.1f} s")
    return 0
