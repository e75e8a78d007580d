"""Scoring selection candidates together against one at a time (issue 28).

Usage::

    .venv/bin/python benchmarks/selection_speed.py [--candidates 35] [--runs 2]

Scores K S2SM policies (random weights, the default size; 5 training seeds × 7 snapshots is
K = 35) on the selection runs (the dev heights × ``--runs`` seeds × conv and fb) three ways:
one candidate alone (the baseline), the K candidates one after the other
(:func:`closed_loop_rows` each) and the K together (:func:`closed_loop_rows_many`, one
simulated batch of up to ``MAX_GROUP_ENVS`` envs). Prints the wall times and the ratio
together / one (issue 28's goal: ≤ 2 for K = 35). Time it on a quiet machine; the load
average is printed beside the figures.
"""

from __future__ import annotations

import argparse
import os
import time

import torch

from bilateral_il.experiments.provenance import print_provenance_at_exit
from bilateral_il.experiments.selection import (
    MAX_GROUP_ENVS,
    Selection,
    closed_loop_rows,
    closed_loop_rows_many,
)
from bilateral_il.policies import Policy, make_config, make_model


def _policies(k: int) -> list[Policy]:
    out = []
    for i in range(k):
        model = make_model(make_config("s2sm", autoregression=5), torch.Generator().manual_seed(i))
        for p in model.backbone.head.parameters():
            torch.nn.init.normal_(p, std=0.02, generator=torch.Generator().manual_seed(i))
        out.append(Policy(model))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--candidates", type=int, default=35)
    ap.add_argument("--runs", type=int, default=2, help="selection runs per dev height and command")
    args = ap.parse_args()
    torch.set_num_threads(1)
    sel = Selection(runs_per_height=args.runs)
    seeds = sel.seeds(0)
    pols = _policies(args.candidates)
    print(f"{os.cpu_count()} CPU cores; load average before {os.getloadavg()[0]:.2f}")
    t = time.perf_counter()
    closed_loop_rows(pols[0], sel, {}, seeds)
    one = time.perf_counter() - t
    t = time.perf_counter()
    for p in pols:
        closed_loop_rows(p, sel, {}, seeds)
    serial = time.perf_counter() - t
    t = time.perf_counter()
    closed_loop_rows_many(pols, sel, {}, seeds)
    together = time.perf_counter() - t
    runs = len(sel.heights_mm) * args.runs * 2
    print(f"one candidate ({runs} runs of {sel.duration_s:g} s): {one:.1f} s")
    print(f"{args.candidates} candidates one after the other: {serial:.1f} s ({serial / one:.1f}x one)")
    print(f"{args.candidates} candidates together (batches of <= {MAX_GROUP_ENVS} envs): {together:.1f} s "
          f"({together / one:.1f}x one; {serial / together:.1f}x faster than one by one)")  # fmt: skip
    print(f"load average after {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    print_provenance_at_exit()
    main()
