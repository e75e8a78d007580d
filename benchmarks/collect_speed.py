"""Wall time of the paper's default collection (70/45/19 mm x 5 trials x 13 s at 1 kHz).

Prints the time of ``collect`` at the default batch size and, as the baseline in the same
run, the time of the same simulated demonstrations one trial at a time (B = 1), plus the
real-time factors. Goal: the default collection in under 2 minutes on the 2-core machine.

    python benchmarks/collect_speed.py [--batch-size 8]
"""

from __future__ import annotations

import argparse
import tempfile
import time

from bilateral_il.task import TRAIN_HEIGHTS_MM, HeightSchedule
from bilateral_il.teleop.collect import collect
from bilateral_il.teleop.loop import TeleopSettings, run_teleop


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch-size", type=int, default=8)
    ap.add_argument("--trials-per-height", type=int, default=5)
    args = ap.parse_args()
    n = len(TRAIN_HEIGHTS_MM) * args.trials_per_height
    sim_s = n * 13.0
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        collect(f"{tmp}/data", list(TRAIN_HEIGHTS_MM), args.trials_per_height, 13.0, 0,
                batch_size=args.batch_size, quiet=True)  # fmt: skip
        t_collect = time.perf_counter() - t0
    t0 = time.perf_counter()
    for i in range(n):  # baseline: the same demonstrations simulated one at a time, not written
        h = TRAIN_HEIGHTS_MM[i // args.trials_per_height]
        run_teleop([HeightSchedule.constant(h)], [i], TeleopSettings(duration_s=13.0))
    t_single = time.perf_counter() - t0
    print(f"episodes: {n} x 13 s = {sim_s:.0f} simulated s")
    print(f"collect (batch {args.batch_size}, incl. writing the dataset): {t_collect:6.1f} s "
          f"({sim_s / t_collect:5.1f}x real time)   goal < 120 s")  # fmt: skip
    print(f"baseline: one trial at a time, no writing:    {t_single:6.1f} s "
          f"({sim_s / t_single:5.1f}x real time)")  # fmt: skip


if __name__ == "__main__":
    main()
