"""``bilateral-il train``: train S2M / SM2SM / S2SM on a demonstration dataset (Sec. III-B)."""

from __future__ import annotations

import argparse

from bilateral_il.commands._common import nonneg_float, nonneg_int, positive_float, positive_int
from bilateral_il.training.trainer import DEFAULT_EPOCHS, TrainConfig, train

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
    p.add_argument("--model", default=_DEFAULTS.model, help="s2m, sm2sm or s2sm")
    p.add_argument(
        "--autoregression",
        type=positive_int,
        default=_DEFAULTS.autoregression,
        metavar="N",
        help="autoregression number N (1 = teacher forcing; s2m needs 1)",
    )
    p.add_argument(
        "--epochs",
        type=positive_int,
        default=None,
        help=f"maximum epochs (default by N: {DEFAULT_EPOCHS}; S2SM N >= 2: 60)",
    )
    p.add_argument("--seed", type=nonneg_int, default=_DEFAULTS.seed)
    p.add_argument("--hidden-size", type=positive_int, default=_DEFAULTS.hidden_size)
    p.add_argument("--layers", type=positive_int, default=_DEFAULTS.num_layers, help="LSTM layers")
    p.add_argument("--lr", type=positive_float, default=_DEFAULTS.lr, help="Adam learning rate")
    p.add_argument("--device", default=_DEFAULTS.device, help="auto, cpu or cuda")
    p.add_argument(
        "--input-noise",
        type=nonneg_float,
        default=_DEFAULTS.input_noise_std,
        help="std of Gaussian noise on the recorded inputs, normalised units",
    )
    p.add_argument(
        "--segment-steps",
        type=nonneg_int,
        default=None,
        help="train on zero-state segments of this many 20 ms steps (0 = whole sequences; "
        "default by N: 100 for N = 1, whole sequences for N >= 2)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing checkpoint")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Train and print a one-line summary; UserError → exit 2 (handled by the CLI)."""
    config = TrainConfig(
        model=args.model,
        autoregression=args.autoregression,
        hidden_size=args.hidden_size,
        num_layers=args.layers,
        epochs=args.epochs,
        lr=args.lr,
        seed=args.seed,
        device=args.device,
        input_noise_std=args.input_noise,
        segment_steps="auto" if args.segment_steps is None else (args.segment_steps or None),
        progress=not args.no_progress,
    )
    result = train(config, args.data, args.out, overwrite=args.overwrite)
    print(
        f"trained {config.model} N={config.autoregression}: {result.epochs} epochs in "
        f"{result.wall_time_s:.1f} s; best val loss {result.best_val_loss:.5f} "
        f"(epoch {result.best_epoch}; trivial {result.trivial_val_loss:.5f}) → "
        f"{result.checkpoint_path}"
    )
    return 0
