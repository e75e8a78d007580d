"""Wall time of ``bilateral-il reproduce`` per stage, for the quick and/or paper preset.

Each preset runs from scratch in a fresh folder (nothing reused); the per-stage seconds
come from the run's ``timings.json``. Goals on the 2-core machine: quick < 3 min,
paper < 25 min (issue 8: 7 configurations x 3 training seeds, 10 test seeds per cell).
The paper's own training alone took 1 h 53 min on an RTX 2080 (Table I). ``--workers 1``
against the default (2) in the same run shows what the worker processes buy.

    python benchmarks/reproduce_time.py --preset quick [--preset paper] [--workers 1 2] [--keep DIR]
        [--no-video] [--baseline]

``--baseline`` also runs each preset with ``overlap=False`` first (the stages one after the
other, as before 2026-12-25: no run batch before the last training), in the same run, and
checks that both give the same tables.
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
    ap.add_argument("--no-video", action="store_true", help="no clips (as reproduce --no-video)")
    ap.add_argument("--baseline", action="store_true",
                    help="first the preset with the stages one after the other (overlap=False)")  # fmt: skip
    args = ap.parse_args()
    rows = []
    for name in args.preset or ["quick"]:
        for workers in args.workers:
            tables = {}
            for overlap in ([False] if args.baseline else []) + [True]:
                with tempfile.TemporaryDirectory() as tmp:
                    out = Path(args.keep or tmp) / f"{name}-w{workers}-{'overlap' if overlap else 'stages'}"
                    t0 = time.perf_counter()
                    reproduce(str(out), PRESETS[name], workers=workers, video=not args.no_video,
                              overlap=overlap)  # fmt: skip
                    total = time.perf_counter() - t0
                    stages = json.loads((out / "timings.json").read_text())["seconds"]
                    res = json.loads((out / "report" / "results.json").read_text())
                    tables[overlap] = {k: res[k] for k in ("run_cells", "variance_ratios", "sudden_changes")}
                rows.append((name, workers, overlap, stages, total))
            if len(tables) == 2:
                print(f"{name}: the tables of both ways equal: {tables[False] == tables[True]}")
    for name, workers, overlap, stages, total in rows:
        parts = "  ".join(f"{k} {v:6.1f} s" for k, v in stages.items())
        w = "default" if workers is None else workers
        how = "overlapped" if overlap else "stage by stage"
        print(f"{name:6s} workers {w}, {how:14s}: {parts}  total {total:6.1f} s  "
              f"(goal < {GOAL_S[name]:.0f} s)")  # fmt: skip


if __name__ == "__main__":
    from bilateral_il.experiments.provenance import print_provenance_at_exit

    print_provenance_at_exit()
    main()
