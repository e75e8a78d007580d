"""Speed of ``collect`` (simulation, summaries and dataset writing) against its parts (prints numbers).

Default: 64 trials of 13 s (16 at each of 70, 55, 45 and 19 mm) at the default batch size
(``collect.default_batch_size``). In the same run, as baselines: the same trials simulated by
the compiled loop alone (no summaries, no writing) on the same threads, and the bare
``mj_step`` of the same single-env model for the same simulated time. Rates are
simulated trial-seconds per second, aggregate over the trials: wall clock (what a user
waits; needs idle cores, so the load average is printed) and this process's CPU time (all
threads summed; not affected by other processes). Goal (issue 11): >= 300x real time in
aggregate, writing included.

    python benchmarks/collect_speed.py [--trials-per-height 16] [--batch-size N]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

from bilateral_il.sim.world import SimConfig
from bilateral_il.task import HeightSchedule
from bilateral_il.teleop.collect import collect, default_batch_size, episode_seed
from bilateral_il.teleop.loop import TeleopSettings, run_teleop

HEIGHTS_MM = (70.0, 55.0, 45.0, 19.0)


def load() -> str:
    a, b, c = os.getloadavg()
    return f"load average {a:.2f} {b:.2f} {c:.2f} on {os.cpu_count()} cores"


def main() -> None:
    import sys

    sys.path.insert(0, os.path.dirname(__file__))
    from sim_speed import bare_single_model_rate

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials-per-height", type=int, default=16)
    ap.add_argument("--duration-s", type=float, default=13.0)
    ap.add_argument("--batch-size", type=int, default=None, help="default: collect's default")
    args = ap.parse_args()
    settings = TeleopSettings(duration_s=args.duration_s)
    batch = args.batch_size or default_batch_size(settings)
    n = len(HEIGHTS_MM) * args.trials_per_height
    sim_s = n * args.duration_s
    run_teleop([HeightSchedule.constant(45.0)], [0], TeleopSettings(duration_s=0.01))  # build the C loop
    print(f"{n} trials x {args.duration_s:g} s = {sim_s:.0f} simulated s; batch {batch}; {load()}")
    with tempfile.TemporaryDirectory() as tmp:
        c0, t0 = time.process_time(), time.perf_counter()
        collect(f"{tmp}/data", list(HEIGHTS_MM), args.trials_per_height, args.duration_s, 0,
                batch_size=args.batch_size, quiet=True)  # fmt: skip
        cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    print(f"collect, writing included:     wall {wall:6.1f} s ({sim_s / wall:6.1f}x)   "
          f"CPU {cpu:6.1f} s ({sim_s / cpu:6.1f}x)   goal >= 300x")  # fmt: skip
    jobs = [h for h in HEIGHTS_MM for _ in range(args.trials_per_height)]
    c0, t0 = time.process_time(), time.perf_counter()
    for b0 in range(0, n, batch):  # baseline: the same trials, simulated only
        hs = jobs[b0 : b0 + batch]
        seeds = [episode_seed(0, b0 + i) for i in range(len(hs))]
        run_teleop([HeightSchedule.constant(h) for h in hs], seeds, settings)
    cpu_s, wall_s = time.process_time() - c0, time.perf_counter() - t0
    print(f"simulation only (C loop):      wall {wall_s:6.1f} s ({sim_s / wall_s:6.1f}x)   "
          f"CPU {cpu_s:6.1f} s ({sim_s / cpu_s:6.1f}x)")  # fmt: skip
    bare = bare_single_model_rate(8, SimConfig(), int(args.duration_s * 1000))
    cores = len(os.sched_getaffinity(0))
    print(f"bare mj_step, same model:      CPU {sim_s / bare:6.1f} s ({bare:6.1f}x); "
          f"on {cores} idle cores at best {bare * cores:.0f}x wall")  # fmt: skip
    print(f"writing and summaries cost {cpu - cpu_s:.1f} CPU s ({(cpu - cpu_s) / n * 1e3:.0f} ms per trial); "
          f"after: {load()}")  # fmt: skip


if __name__ == "__main__":
    main()
