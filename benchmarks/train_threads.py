"""Torch threads of a training, and two trainings at once against one after the other (issue 28).

Usage::

    .venv/bin/python benchmarks/train_threads.py [--epochs 15] [--act-epochs 2]

Runs ``bilateral-il train`` (S2SM N = 5 and ACT, ``--select-by val``, on the default
demonstrations collected into a temporary folder) as separate processes and prints, best of
``--repeats``:

- one training with ``--threads 1`` and with ``--threads 2`` (what a second thread buys);
- two trainings with the default threads one after the other, and the same two at once
  (the goal: at once is not slower than one after the other).

Time a benchmark only on a quiet machine; the load average is printed with the figures.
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


def _train(data: Path, out: Path, model: str, epochs: int, threads: int | None) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "bilateral_il.cli", "train", "--data", str(data), "--out", str(out),
           "--model", model, "--epochs", str(epochs), "--select-by", "val", "--no-progress",
           "--overwrite"]  # fmt: skip
    if model == "s2sm":
        cmd += ["--autoregression", "5"]
    if threads is not None:
        cmd += ["--threads", str(threads)]
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    return subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)


def _best(batches: list[list[dict]], repeats: int) -> float:
    """Best wall time over ``repeats`` of: each batch of trainings started together, batches in turn."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for batch in batches:
            procs = [_train(**job) for job in batch]
            for p in procs:
                _, err = p.communicate()
                if p.returncode != 0:
                    raise SystemExit(f"train failed: {err.decode()[-500:]}")
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--epochs", type=int, default=15, help="S2SM epochs per training")
    ap.add_argument("--act-epochs", type=int, default=2, help="ACT epochs per training")
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        data = root / "data"
        subprocess.run([sys.executable, "-m", "bilateral_il.cli", "collect", "--out", str(data),
                        "--no-progress"], check=True, capture_output=True)  # fmt: skip
        print(f"{os.cpu_count()} CPU cores; load average before {os.getloadavg()[0]:.2f}")
        for model, epochs in (("s2sm", args.epochs), ("act", args.act_epochs)):
            job = {"data": data, "model": model, "epochs": epochs}
            a, b = dict(job, out=root / "a", threads=None), dict(job, out=root / "b", threads=None)
            one = _best([[dict(a, threads=1)]], args.repeats)
            two = _best([[dict(a, threads=2)]], args.repeats)
            serial = _best([[a], [b]], args.repeats)
            together = _best([[a, b]], args.repeats)
            print(f"{model} ({epochs} epochs): one training {one:.1f} s with 1 thread, {two:.1f} s with 2 "
                  f"({one / two:.2f}x faster with 2)")  # fmt: skip
            print(f"{model}: two trainings with the default threads: one after the other {serial:.1f} s, "
                  f"at once {together:.1f} s (ratio {together / serial:.2f})")  # fmt: skip
        print(f"load average after {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    print_provenance_at_exit()
    main()
