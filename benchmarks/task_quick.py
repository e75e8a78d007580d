"""Wall time of `bilateral-il reproduce --task TASK --preset quick` (issue 25's goal for the wipe: ≤ 4 min).

Usage::

    .venv/bin/python benchmarks/task_quick.py [--tasks wipe letter] [--baseline] [--keep DIR]

Runs `reproduce --task TASK --preset quick --no-video` into a temporary folder as a user
would (its default workers) and prints the wall time and the time of each stage
(``--keep DIR``: into DIR/TASK instead, kept for its report). With
``--baseline`` it first runs the same preset on the arcs in the same run (the paper's task,
whose quick preset is the reference of issue 24's 3 minutes). Time it on a quiet machine.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bilateral_il.experiments.provenance import print_provenance_at_exit

GOAL_S = {"wipe": 240.0}


def _reproduce(task: str, out: Path) -> tuple[float, dict[str, float]]:
    t = time.perf_counter()
    cmd = [sys.executable, "-m", "bilateral_il.cli", "reproduce", "--task", task, "--preset", "quick",
           "--out", str(out), "--no-video", "--no-progress"]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"reproduce --task {task} failed: {proc.stderr[-800:]}")
    found = re.finditer(r"^\s+(\w+)\s+([\d.]+) s$", proc.stdout, re.M)
    stages = {m.group(1): float(m.group(2)) for m in found}
    return time.perf_counter() - t, stages


def main() -> None:
    print_provenance_at_exit()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="+", default=["wipe"])
    ap.add_argument("--baseline", action="store_true", help="also the arcs' quick preset, first")
    ap.add_argument("--keep", type=Path, help="write each run into KEEP/TASK (a new folder) and keep it")
    args = ap.parse_args()
    tasks = (["arcs"] if args.baseline else []) + args.tasks
    if args.keep is not None and any((args.keep / t).exists() for t in tasks):
        print(f"error: {args.keep}/<task> exists; give a new --keep folder", file=sys.stderr)
        sys.exit(2)
    with tempfile.TemporaryDirectory(prefix="bilateral-il-task-quick-") as tmp:
        for task in tasks:
            wall, stages = _reproduce(task, (args.keep or Path(tmp)) / task)
            goal = GOAL_S.get(task)
            met = "met" if goal is not None and wall <= goal else "not met"
            verdict = "" if goal is None else f" (goal ≤ {goal:.0f} s: {met})"
            parts = ", ".join(f"{k} {v:.1f} s" for k, v in stages.items())
            print(f"reproduce --task {task} --preset quick: {wall:.1f} s wall{verdict}; {parts}")


if __name__ == "__main__":
    main()
