"""Wall time of ``bilateral-il reproduce`` per stage, for the quick and/or paper preset.

Each preset runs from scratch in a fresh folder (nothing reused); the per-stage seconds
come from the run's ``timings.json``. Goals on the 2-core machine: quick < 3 min,
paper < 20 min. The paper's own training alone took 1 h 53 min on an RTX 2080 (Table I).

    python benchmarks/reproduce_time.py --preset quick [--preset paper] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from bilateral_il.evaluation.reproduce import PRESETS, reproduce

GOAL_S = {"quick": 180.0, "paper": 1200.0, "tiny": 60.0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", action="append", choices=sorted(PRESETS))
    ap.add_argument("--keep", help="folder to keep the outputs in (default: a temp folder)")
    args = ap.parse_args()
    rows = []
    for name in args.preset or ["quick"]:
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(args.keep or tmp) / name
            t0 = time.perf_counter()
            reproduce(str(out), PRESETS[name])
            total = time.perf_counter() - t0
            stages = json.loads((out / "timings.json").read_text())["seconds"]
        rows.append((name, stages, total))
    for name, stages, total in rows:
        parts = "  ".join(f"{k} {v:6.1f} s" for k, v in stages.items())
        print(f"{name:6s} {parts}  total {total:6.1f} s  (goal < {GOAL_S[name]:.0f} s)")


if __name__ == "__main__":
    main()
