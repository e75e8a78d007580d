"""Wall time of `bilateral-il train` with its defaults, selection included (issue 24's goal: ≤ 6 min a model).

Usage::

    .venv/bin/python benchmarks/train_default.py [--models s2sm5 act]

Collects the default demonstrations into a temporary folder, then per model runs `train` as
a user would (defaults: `--select-by auto`, which races the val-best weights and 6
snapshots on the selection runs) and, as the baseline in the same run, `train --select-by
val` (the same training without the race). Prints both wall times, the race's share and
the selection summary line `train` printed (``act_k3``, ``--candidates 3``, and ``act`` and
``s2sm10``, which race three seeds by default: their baseline is one seed's training without the
race). Time it on a quiet machine.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bilateral_il.experiments.provenance import print_provenance_at_exit

MODELS = {"s2sm5": ["--model", "s2sm", "--autoregression", "5"], "act": ["--model", "act"],
          "act_k3": ["--model", "act", "--candidates", "3"],
          # S2SM N = 10 races three training seeds by default since 2026-12-25, five since its ninth rule
          "s2sm10": ["--model", "s2sm", "--autoregression", "10"],
          # five seeds a call (docs/training.md, the ninth rule)
          "s2sm10_k5": ["--model", "s2sm", "--autoregression", "10", "--candidates", "5"]}  # fmt: skip
#: The baseline of a recipe that races several training seeds: one seed's training alone
#: (``--select-by val`` trains one seed).
ALONE = {"act_k3": ["--model", "act"], "s2sm10_k5": ["--model", "s2sm", "--autoregression", "10"]}
GOAL_S = 360.0


def _train(data: Path, out: Path, args: list[str]) -> tuple[float, str]:
    t = time.perf_counter()
    cmd = [sys.executable, "-m", "bilateral_il.cli", "train", "--data", str(data), "--out", str(out),
           "--no-progress", *args]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"train failed: {proc.stderr[-800:]}")
    return time.perf_counter() - t, proc.stdout


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", nargs="+", choices=sorted(MODELS), default=["s2sm5", "act"])
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        subprocess.run([sys.executable, "-m", "bilateral_il.cli", "collect", "--out", str(root / "data"),
                        "--no-progress"], check=True, capture_output=True)  # fmt: skip
        print(f"{os.cpu_count()} CPU cores; load average before {os.getloadavg()[0]:.2f}")
        for name in args.models:
            full, out = _train(root / "data", root / f"{name}-default", MODELS[name])
            val, _ = _train(root / "data", root / f"{name}-val",
                            [*ALONE.get(name, MODELS[name]), "--select-by", "val"])  # fmt: skip
            line = next((x for x in out.splitlines() if x.startswith("selection:")), "(no selection line)")
            mark = "within" if full <= GOAL_S else "OVER"
            print(f"{name}: train with its defaults {full:.1f} s ({mark} the {GOAL_S:.0f} s goal); "
                  f"--select-by val {val:.1f} s; the race {full - val:.1f} s")  # fmt: skip
            print(f"  {line}")
        print(f"load average after {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    print_provenance_at_exit()
    main()
