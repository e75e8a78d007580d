"""``bilateral-il reproduce``: rerun the paper's experiment end to end and write the report."""

from __future__ import annotations

import argparse
import time

from bilateral_il.commands._common import check_output_dir, positive_int


def register(subparsers: argparse._SubParsersAction) -> None:
    from bilateral_il.experiments.reproduce import PRESETS

    p = subparsers.add_parser(
        "reproduce",
        help="collect, train the seven models, run them at five heights, write the report",
        description="Reruns the paper's experiment (demonstrations, the seven trained "
        "configurations of Table I, autonomous runs at 70/55/45/31/19 mm with conv and fb) and "
        "writes OUT/report/report.md and report.html beside the paper's tables. Re-running with "
        "the same --out reuses finished stages.",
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
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from bilateral_il.experiments.reproduce import PRESETS, reproduce

    # Reusing a previous run's stages is the point, so an existing folder is fine, but only
    # one this tool made (its marker file): nothing else in it could be told from our own.
    check_output_dir(args.out, overwrite=True)
    t0 = time.perf_counter()
    preset = PRESETS[args.preset]
    md, html, times = reproduce(args.out, preset, workers=args.workers, robustness=args.robustness)
    for stage, sec in times.seconds.items():
        print(f"  {stage:8s} {sec:7.1f} s")
    for stage, reused in times.reused.items():
        if reused:
            print(f"  {stage:8s} reused from {args.out}")
    print(f"reproduce --preset {args.preset}: done in {time.perf_counter() - t0:.1f} s")
    print(f"report: {md}")
    print(f"        {html}")
    return 0
