"""Wall time of ``bilateral-il reproduce`` per stage, for the quick and/or paper preset.

Each preset runs from scratch in a fresh folder (nothing reused); the per-stage seconds
come from the run's ``timings.json``. Goals on the 2-core machine: quick < 3 min,
paper < 25 min (issue 8: 7 configurations x 3 training seeds, 10 test seeds per cell).
The paper's own training alone took 1 h 53 min on an RTX 2080 (Table I). ``--workers 1``
against the default (2) in the same run shows what the worker processes buy.

    python benchmarks/reproduce_time.py --preset quick [--preset paper] [--workers 1 2] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from bilateral_il.experiments.reproduce import PRESETS, reproduce

GOAL_S = {"quick": 180.0, "paper": 1500.0, "tiny": 60.0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", action="append", choices=sorted(PRESETS))
    ap.add_argument("--workers", type=int, nargs="+", default=[None],
                    help="worker processes to compare (default: reproduce's default)")  # fmt: skip
    ap.add_argument("--keep", help="folder to keep the outputs in (default: a temp folder)")
    args = ap.parse_args()
    rows = []
    for name in args.preset or ["quick"]:
        for workers in args.workers:
            with tempfile.TemporaryDirectory() as tmp:
                out = Path(args.keep or tmp) / f"{name}-w{workers}"
                t0 = time.perf_counter()
                reproduce(str(out), PRESETS[name], workers=workers)
                total = time.perf_counter() - t0
                stages = json.loads((out / "timings.json").read_text())["seconds"]
            rows.append((name, workers, stages, total))
    for name, workers, stages, total in rows:
        parts = "  ".join(f"{k} {v:6.1f} s" for k, v in stages.items())
        w = "default" if workers is None else workers
        print(f"{name:6s} workers {w}: {parts}  total {total:6.1f} s  (goal < {GOAL_S[name]:.0f} s)")


if __name__ == "__main__":
    from bilateral_il.experiments.provenance import print_provenance_at_exit

    print_provenance_at_exit()
    main()
