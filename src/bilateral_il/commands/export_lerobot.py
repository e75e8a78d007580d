"""``bilateral-il export-lerobot``: one of our checkpoints as LeRobot's ``bilateral`` policy folder."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "export-lerobot",
        help="write an S2M/SM2SM/S2SM checkpoint as a LeRobot 0.4.4 'bilateral' policy folder",
        description="Writes what lerobot-train writes in pretrained_model/ (config.json, model.safetensors, "
        "the processor files) for LeRobot's BilateralPolicy.from_pretrained or lerobot-record "
        "--policy.path (the lerobot_policy_bilateral plugin; docs/lerobot.md). The weights and the "
        "normalisation are the checkpoint's own.",
    )
    p.add_argument("--model", required=True, metavar="DIR", help="checkpoint (train's --out)")
    p.add_argument("--out", required=True, metavar="DIR", help="the LeRobot policy folder to write")
    p.add_argument("--overwrite", action="store_true", help="replace a folder this command wrote")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from bilateral_il.commands._common import check_output_dir
    from bilateral_il.policies.lerobot_bilateral import export_to_lerobot

    out = check_output_dir(args.out, args.overwrite, kind="lerobot-export", inputs={"--model": args.model})
    export_to_lerobot(args.model, out)
    print(f"wrote {out}/ (LeRobot policy type 'bilateral': config.json, model.safetensors)")
    return 0
