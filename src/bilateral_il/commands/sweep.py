"""``bilateral-il sweep``: search training choices, scored in closed loop on the dev protocol."""

from __future__ import annotations

import argparse
import time

from bilateral_il.commands._common import (
    add_progress_argument,
    add_task_argument,
    check_output_dir,
    positive_int,
    task_from_args,
)


def register(subparsers: argparse._SubParsersAction) -> None:
    from bilateral_il.experiments.sweep import PRESETS

    p = subparsers.add_parser(
        "sweep",
        help="hyperparameter search (Ray Tune) scored by strict success and fidelity on the dev protocol",
        description="Trains one model family with each drawn set of training choices, runs every "
        "model on the dev protocol and scores it (strict success rate, ties broken by fidelity). "
        "Writes OUT/trials.csv, OUT/best.json and OUT/score_vs_params.png; re-running with the "
        "same --out resumes (from Ray Tune's state with --executor ray). See docs/scaling.md.",
    )
    p.add_argument("--out", required=True)
    p.add_argument("--preset", choices=sorted(PRESETS), default="tiny",
                   help="tiny (a minute; tests) or dev (the paper's demonstrations)")  # fmt: skip
    p.add_argument("--model", choices=["s2m", "sm2sm", "s2sm", "act"], default="s2sm",
                   help="family searched (act: its own search space)")  # fmt: skip
    p.add_argument("--autoregression", type=positive_int, default=None, metavar="N",
                   help="autoregression number N of the family searched (default 5; s2m: 1)")  # fmt: skip
    p.add_argument("--command", choices=["conv", "fb"], default=None,
                   help="command the dev runs use (default fb; s2m: conv)")  # fmt: skip
    p.add_argument("--space", metavar="FILE", default=None,
                   help="search space JSON (docs/scaling.md) instead of the preset's")  # fmt: skip
    p.add_argument(
        "--samples", type=positive_int, default=None, help="trials to draw (default: the preset's)"
    )
    p.add_argument("--executor", choices=["local", "ray"], default="local",
                   help="local: worker processes here (default); ray: a Ray Tune experiment "
                   "(a local Ray instance unless --ray-address names a cluster)")  # fmt: skip
    p.add_argument("--ray-address", metavar="ADDR", default=None,
                   help="a running Ray cluster (head host:port, or 'auto'); for --executor ray")  # fmt: skip
    p.add_argument("--workers", type=positive_int, default=None,
                   help="processes for --executor local (default: min(2, CPU cores))")  # fmt: skip
    add_task_argument(p)
    add_progress_argument(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from bilateral_il.errors import UserError
    from bilateral_il.experiments.reproduce import default_workers
    from bilateral_il.experiments.sweep import PRESETS, act_preset, preset_with, sweep

    n = args.autoregression or (1 if args.model in ("s2m", "act") else 5)
    if args.model in ("s2m", "act") and n != 1:
        raise UserError(f"{args.model} has no autoregression; pass --autoregression 1 or leave it out")
    if args.executor == "local" and args.ray_address:
        raise UserError("--ray-address needs --executor ray")
    if args.executor == "ray" and args.workers is not None:
        raise UserError("--workers is for --executor local; Ray runs as many trials as the cluster has CPUs")
    if args.executor == "ray":
        from bilateral_il.scaling import require_ray
        from bilateral_il.scaling.executors import check_ray_address

        require_ray()  # one line before any work when Ray is missing
        check_ray_address(args.ray_address)  # and when nothing listens at --ray-address
    preset = PRESETS[args.preset]
    preset = preset_with(act_preset(preset) if args.model == "act" else preset, args.space, args.samples)
    # resuming a sweep in the same folder is the point (only a sweep folder, locked)
    check_output_dir(args.out, overwrite=False, reuse=True, kind="sweep")
    t0 = time.perf_counter()
    res = sweep(args.out, preset, model=args.model, autoregression=n, command=args.command,
                executor=args.executor, workers=args.workers or default_workers(),
                address=args.ray_address, task=task_from_args(args).name)  # fmt: skip
    ok = [r for r in res.rows if r["status"] == "ok"]
    print(f"sweep --preset {preset.name}: {len(ok)}/{len(res.rows)} trials scored "
          f"({res.resumed} resumed) in {time.perf_counter() - t0:.1f} s")  # fmt: skip
    b = res.best
    params = ", ".join(f"{k}={b['config'][k]!r}" for k in sorted(preset.space))
    print(f"best: trial {b['trial']} score {b['score']:.3f} ({b['strict_successes']}/{b['runs']} strict, "
          f"fidelity {b['closeness']:.2f}): {params}")  # fmt: skip
    print(f"wrote {res.trials_csv}, {res.best_json}, {res.plot}")
    return 0
