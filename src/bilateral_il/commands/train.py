"""``bilateral-il train``: train S2M / SM2SM / S2SM (Sec. III-B) or ACT on a demonstration dataset."""

from __future__ import annotations

import argparse
from dataclasses import asdict
from pathlib import Path

from bilateral_il.commands._common import (
    MAX_WIDTH,
    Number,
    add_progress_argument,
    check_output_dir,
    epoch_count,
    given_options,
    layer_count,
    lpf_coefficient,
    nonneg_float,
    nonneg_int,
    positive_float,
    record_given_options,
    step_count,
    width,
)
from bilateral_il.commands._train_act import (
    act_config_from_args,
    act_resumed_config,
    add_act_arguments,
    check_act_options,
)
from bilateral_il.errors import UserError
from bilateral_il.scaling.threads import TRAIN_THREADS, available_cores, set_torch_threads
from bilateral_il.training.act_trainer import ACTTrainConfig, legacy_lstm_fields, train_any
from bilateral_il.training.resume import read_state_meta
from bilateral_il.training.trainer import DEFAULT_EPOCHS, TrainConfig, by_n

_DEFAULTS = TrainConfig()


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``train`` subcommand (see ``bilateral_il.cli``)."""
    p = subparsers.add_parser(
        "train",
        help="train a policy on demonstrations",
        description="Train a policy (paper Sec. III-B); writes OUT/checkpoint/, OUT/metrics.jsonl.",
    )
    p.add_argument("--data", required=True, metavar="DIR", help="dataset folder (LeRobot v3)")
    p.add_argument("--out", required=True, metavar="DIR", help="run folder to write")
    p.add_argument("--model", default=_DEFAULTS.model, help="s2m, sm2sm, s2sm or act")
    p.add_argument(
        "--autoregression",
        type=Number(int, low=1, high=1000),
        default=_DEFAULTS.autoregression,
        metavar="N",
        help="autoregression number N (1 = teacher forcing; s2m needs 1)",
    )
    p.add_argument(
        "--epochs",
        type=epoch_count,
        default=None,
        help=f"maximum epochs (default by N: {DEFAULT_EPOCHS}; S2SM N >= 2: 60)",
    )
    p.add_argument("--seed", type=nonneg_int, default=_DEFAULTS.seed)
    p.add_argument("--hidden-size", type=width, default=_DEFAULTS.hidden_size,
                   help=f"LSTM width (at most {MAX_WIDTH})")  # fmt: skip
    p.add_argument(
        "--layers", type=layer_count, default=_DEFAULTS.num_layers, help="LSTM layers (at most 16)"
    )
    p.add_argument(
        "--threads",
        type=Number(int, low=1, high=256),
        default=None,
        help=f"torch threads of this training, at most 256 (default {TRAIN_THREADS}: at these model sizes a "
        "second thread buys little and two trainings at once would fight for the cores; "
        "benchmarks/train_threads.py)",
    )
    p.add_argument(
        "--lower",
        choices=("linear", "feedback"),
        default=_DEFAULTS.lower,
        help="layer under the LSTM: linear (the paper's head) or feedback (a memoryless layer of the "
        "LSTM output and the current input beside it; docs/training.md)",
    )
    p.add_argument("--lr", type=positive_float, default=_DEFAULTS.lr, help="Adam learning rate")
    p.add_argument("--device", default=_DEFAULTS.device, help="auto, cpu or cuda")
    p.add_argument(
        "--input-noise",
        type=nonneg_float,
        default=None,
        help="std of Gaussian noise on the recorded inputs, normalised units (default by model and N: "
        "0.1 for S2SM with 2 <= N < 10, else 0.05)",
    )
    p.add_argument(
        "--tau-noise",
        type=nonneg_float,
        default=None,
        help="std of more noise on the recorded tau2 input (the pen's pressure axis), normalised "
        "units, LSTM models only (default by model and N: 0.3 for S2SM with N >= 2, else 0; "
        'docs/training.md, "The force channel\'s copy")',
    )
    p.add_argument(
        "--ema-decay",
        type=lpf_coefficient,
        default=None,
        help="decay per optimiser step of an exponential moving average of the weights, which "
        "validation, snapshots and the checkpoint use (0 = off; default by model: see docs/training.md)",
    )
    p.add_argument(
        "--segment-steps",
        type=step_count,
        default=None,
        help="train on zero-state segments of this many 20 ms steps (0 = whole sequences; "
        "default by N: 100 for N = 1, whole sequences for N >= 2)",
    )
    p.add_argument(
        "--input-lag-ms",
        type=nonneg_int,
        default=_DEFAULTS.input_lag_ms,
        help="train on inputs up to this many ms older than their 20 ms target (a policy latency)",
    )
    p.add_argument(
        "--rollout-steps",
        type=step_count,
        default=_DEFAULTS.rollout_steps,
        help="add a free-running rollout loss over windows of this many steps (> N; 0 = off)",
    )
    p.add_argument(
        "--select-by",
        choices=["auto", "val", "dev", "last"],
        default="auto",
        help="dev: race the lowest-validation-loss weights and --select-snapshots snapshots by the "
        "closed-loop dev score (docs/training.md); val: keep the lowest-validation-loss weights "
        "(the quick path); last: keep the last epoch's weights (no selection, as lerobot-train; "
        "docs/lerobot.md); auto (default): dev when the demonstrations have ground truth, else val",
    )
    p.add_argument(
        "--select-snapshots",
        type=Number(int, low=1, high=100),
        default=6,
        help="snapshots (candidates) of --select-by dev",
    )
    p.add_argument(
        "--select-runs",
        type=Number(int, low=1, high=100),
        default=2,
        help="selection runs per dev height and command in each racing round (at most 100)",
    )
    p.add_argument(
        "--select-command",
        choices=["both", "conv", "fb"],
        default="both",
        help="the command of the selection runs: choose for the command the policy will run with "
        "(fb: the proposed command feedback; S2M runs conv only); both (default): conv and fb",
    )
    p.add_argument(
        "--select-rounds",
        type=Number(int, low=1, high=100),
        default=2,
        help="racing rounds of --select-by dev (successive halving: after each round but the last "
        "the lower half is dropped, and each round runs fresh seeds; default 2: the finalists get "
        'twice the runs, docs/training.md "Selection with power"; 1 = score every candidate once; '
        "at most 100)",
    )
    p.add_argument(
        "--candidates",
        type=Number(int, low=1, high=100),
        default=None,
        help="training seeds SEED ... SEED+K-1 whose checkpoints and snapshots race (--select-by dev; "
        f"at most 100; default {ACT_CANDIDATES} for act and for s2sm with N >= 10, 1 for the other LSTM "
        'models: docs/training.md "Selection with power"); an autoregressive LSTM (N >= 2) trains them '
        "as one batched model",
    )
    p.add_argument(
        "--dagger-rounds",
        type=Number(int, low=0, high=100),
        default=0,
        help="rounds of closed-loop data: the operator takes over from the policy's runs, then "
        "retrain on the aggregate (0 = off; docs/training.md)",
    )
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--overwrite", action="store_true", help="replace an existing checkpoint")
    mode.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in OUT from its last saved epoch (OUT/resume/), with its saved "
        "training settings; an option given here must equal the saved one",
    )
    add_progress_argument(p)
    add_act_arguments(p)
    record_given_options(p)
    p.set_defaults(func=run)


def _config_from_args(args: argparse.Namespace) -> TrainConfig | ACTTrainConfig:
    if args.model == "act":
        return act_config_from_args(args)
    return TrainConfig(
        model=args.model,
        autoregression=args.autoregression,
        hidden_size=args.hidden_size,
        num_layers=args.layers,
        lower=args.lower,
        epochs="auto" if args.epochs is None else args.epochs,
        lr=args.lr,
        seed=args.seed,
        device=args.device,
        input_noise_std="auto" if args.input_noise is None else args.input_noise,
        tau_noise_std="auto" if args.tau_noise is None else args.tau_noise,
        segment_steps="auto" if args.segment_steps is None else (args.segment_steps or None),
        input_lag_ms=args.input_lag_ms,
        rollout_steps=args.rollout_steps,
        progress=not args.no_progress,
        **({} if args.ema_decay is None else {"ema_decay": args.ema_decay}),
        **({"select": "last"} if args.select_by == "last" else {}),
    )


def _resumed_config(args: argparse.Namespace, argv_given: set[str]) -> TrainConfig:
    """The saved run's settings; an option given on the command line must agree with them."""
    saved = read_state_meta(Path(args.out))["training"]
    if saved.get("model") == "act" or args.model == "act":
        return act_resumed_config(args, argv_given, saved)
    saved = legacy_lstm_fields(saved)
    mine = asdict(_config_from_args(args))
    fields = {"model": "model", "autoregression": "autoregression", "epochs": "epochs", "seed": "seed",
              "hidden_size": "hidden_size", "layers": "num_layers", "lr": "lr",
              "input_noise": "input_noise_std", "tau_noise": "tau_noise_std",
              "segment_steps": "segment_steps", "ema_decay": "ema_decay", "lower": "lower"}  # fmt: skip
    for dest, field in fields.items():
        if dest in argv_given and mine[field] != saved[field]:
            raise UserError(
                f"--{dest.replace('_', '-')} {getattr(args, dest)} differs from the saved run's "
                f"{saved[field]!r}; drop it to resume, or start a new run"
            )
    saved.update(progress=not args.no_progress, device=args.device)
    return TrainConfig(**saved)


def _train_closed_loop(args: argparse.Namespace, config: TrainConfig):
    """``--select-by dev`` and/or ``--dagger-rounds``: recipes that run the policy in the simulator."""
    if args.resume:
        raise UserError("--select-by dev and --dagger-rounds cannot be combined with --resume")
    if args.dagger_rounds and args.model == "act":
        raise UserError("--dagger-rounds needs an LSTM model (s2m, sm2sm, s2sm)")
    from bilateral_il.experiments.selection import Selection, train_selected

    def train_fn(cfg: TrainConfig, out: str | Path):
        if not args.dagger_rounds:
            return train_any(cfg, args.data, out, overwrite=True)
        from bilateral_il.datasets import load_dataset
        from bilateral_il.teleop.dagger import DaggerConfig, train_dagger

        ds = load_dataset(args.data)
        return train_dagger(cfg, ds.episodes, out, DaggerConfig(rounds=args.dagger_rounds), overwrite=True,
                            dataset_root=str(args.data))  # fmt: skip

    from bilateral_il.policies.checkpoint import RUN_CHECKPOINT_DIR

    out = Path(args.out)
    if (out / RUN_CHECKPOINT_DIR).exists() and not args.overwrite:
        raise UserError(f"checkpoint {out / RUN_CHECKPOINT_DIR} already exists; pass --overwrite to "
                        "replace it or choose another --out")  # fmt: skip
    if args.select_by != "dev":
        return train_fn(config, out)
    commands = None if args.select_command == "both" else (args.select_command,)
    if commands == ("fb",) and config.model == "s2m":
        raise UserError(
            "--select-command fb needs a model that predicts S (sm2sm, s2sm, act); s2m runs conv only"
        )
    selection = Selection.for_task(_dataset_task(args.data), snapshots=args.select_snapshots,
                                   runs_per_height=args.select_runs, rounds=args.select_rounds,
                                   commands=commands)  # fmt: skip
    train_many_fn = None
    if not args.dagger_rounds:  # the K seeds in one batched training (training.candidates)
        from bilateral_il.training.candidates import train_any_many

        def train_many_fn(cfgs, outs):
            return train_any_many(cfgs, args.data, outs, overwrite=True)

    return train_selected(config, train_fn, out, selection, candidates=args.candidates,
                          train_many_fn=train_many_fn)  # fmt: skip


def _dataset_task(data: str) -> str:
    """The task of the dataset's episodes (:func:`bilateral_il.tasks.task_for_episodes`), from
    its index alone (``meta/``: the recorded name, else the episodes' task strings)."""
    from bilateral_il.datasets.reader import Episode, read_index
    from bilateral_il.tasks import task_for_episodes

    idx = read_index(Path(data))
    block = idx.info.get("bilateral_il")
    name = block.get("task") if isinstance(block, dict) else None
    stubs = [Episode(index=r["episode_index"], columns={}, meta={}, task=(r["tasks"] or [""])[0],
                     task_name=name) for r in idx.rows]  # fmt: skip
    return task_for_episodes(stubs).name


def _has_ground_truth(data: str) -> bool:
    """Whether the dataset's episodes carry what the strict rule's references need."""
    from bilateral_il.datasets import load_dataset

    root = Path(data)
    if not root.is_dir():
        return False  # the trainer says so in one line
    need = ("truth.theta_s", "truth.contact_force_n", "truth.pen_tip_m")
    eps = load_dataset(root).episodes
    return bool(eps) and all(all(c in e.columns for c in need) and "paper_height_mm" in e.meta for e in eps)


def _selection_summary(out: Path) -> tuple[str, str] | None:
    import json

    from bilateral_il.policies.checkpoint import RUN_CHECKPOINT_DIR

    try:
        sel = json.loads((out / RUN_CHECKPOINT_DIR / "config.json").read_text()).get("selection")
    except (OSError, ValueError):
        return None
    if not sel:
        return None
    best = next(c for c in sel["candidates"] if c["candidate"] == sel["chosen"])
    n, runs = len(sel["candidates"]), sel["runs_scored"]
    from bilateral_il.experiments.selection import SELECT_SEED0

    line = (f"selection: raced {n} candidates over {runs} selection runs (dev heights, seeds "
            f"{SELECT_SEED0}+); kept {sel['chosen']} "
            f"({best['strict_successes']}/{best['runs']} strict on the selection runs)")  # fmt: skip
    raced = len({c["candidate"].split("/")[0] for c in sel["candidates"] if "/" in c["candidate"]}) or 1
    return line, _poor_draw(best["strict_successes"], best["runs"], raced)


#: Training seeds ``train --model act`` races by default (docs/training.md, "Selection with power":
#: on the dev protocol three seeds a call lifted the worst call from 9 to 19 of 24 strict).
ACT_CANDIDATES = 3
#: Training seeds ``train --model s2sm`` races by default, by N (the first N at or below the
#: model's): five from N = 10 (dev, fresh seeds 44–73: 122/144 strict for five seeds a call against
#: 187/240 for three, which had beaten one seed a call 91/120 to 70/120; docs/training.md, "The
#: force channel's copy" and the ninth rule); for N = 5 three seeds gained 9 of 120 only, short of
#: the rule's 15, so one.
S2SM_CANDIDATES: dict[int, int] = {1: 1, 10: 5}


def default_candidates(model: str, autoregression: int) -> int:
    """How many training seeds ``train --select-by dev`` races when ``--candidates`` is not given."""
    if model == "act":
        return ACT_CANDIDATES
    if model == "s2sm":
        return by_n(S2SM_CANDIDATES, autoregression)
    return 1


#: The strict rate a policy should reach (the project's goal, a Table II cell's ✓).
GOAL_RATE = 0.8


def _poor_draw(k: int, n: int, raced: int = 1) -> str:
    """A warning line when the selection runs rule out :data:`GOAL_RATE` at 95 % (Wilson)."""
    from bilateral_il.evaluation.stats import wilson_interval

    lo, hi = wilson_interval(k, n)
    if n == 0 or hi >= GOAL_RATE:
        return ""
    return (f"warning: the kept checkpoint drew {k}/{n} strict on the selection runs (95 % interval "
            f"{lo:.2f}–{hi:.2f}, below {GOAL_RATE:.0%}): this training run is unlikely to draw like the "
            f"demonstrations; race {'more' if raced > 1 else 'several'} training seeds (--candidates "
            f"{max(3, 2 * raced + 1)}) or train with another --seed (docs/training.md, 'Training that sees "
            "the loop')")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    """Train and print a one-line summary; UserError → exit 2 (handled by the CLI)."""
    # The run folder: not the dataset, not a user's folder or another kind of output; locked.
    # An existing train folder is the trainer's to judge (--overwrite, --resume).
    check_output_dir(args.out, args.overwrite, "run folder", kind="train", inputs={"--data": args.data},
                     reuse=True)  # fmt: skip
    if args.select_by == "auto":
        args.select_by = "dev" if not args.resume and _has_ground_truth(args.data) else "val"
        if args.select_by == "val" and not args.resume:
            print("note: the demonstrations have no ground truth, so no closed-loop selection: keeping the "
                  "lowest-validation-loss weights (--select-by val)")  # fmt: skip
    threads = set_torch_threads(args.threads)
    if args.threads is None and available_cores() > threads:
        print(f"torch threads: {threads} of {available_cores()} cores (--threads to use more)")
    if args.resume:
        config = _resumed_config(args, given_options(args))
    else:
        check_act_options(args, given_options(args))
        config = _config_from_args(args)
    given = given_options(args)
    if args.select_by != "dev" and (
        ("candidates" in given and args.candidates > 1)
        or ("select_rounds" in given and args.select_rounds > 1) or args.select_command != "both"
    ):  # fmt: skip
        raise UserError("--candidates, --select-rounds and --select-command need --select-by dev")
    if args.candidates is None:  # ACT races three training seeds, S2SM N >= 10 five (dev: the worst call)
        race_seeds = args.select_by == "dev" and not args.dagger_rounds
        args.candidates = default_candidates(config.model, config.autoregression) if race_seeds else 1
    if args.select_by == "dev" or args.dagger_rounds:
        result = _train_closed_loop(args, config)
    else:
        result = train_any(config, args.data, args.out, overwrite=args.overwrite, resume=args.resume)
    print(
        f"trained {config.model}{'' if config.model == 'act' else f' N={config.autoregression}'}: "
        f"{result.epochs} epochs in "
        f"{result.wall_time_s:.1f} s; best val loss {result.best_val_loss:.5f} "
        f"(epoch {result.best_epoch}; trivial {result.trivial_val_loss:.5f}) → "
        f"{result.checkpoint_path}"
    )
    summary = _selection_summary(Path(args.out)) if args.select_by == "dev" else None
    if summary:
        print(summary[0] + f"; {result.wall_time_s:.0f} s in all (--select-by val skips the selection)")
        if summary[1]:
            print(summary[1])
    return 0
