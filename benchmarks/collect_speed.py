"""Speed of ``collect`` (simulation, summaries and dataset writing) against MuJoCo's bare stepping.

Default: 64 trials of 13 s at 45 mm, the default batch size. In the same run, as the
baseline: ``mj_step`` alone of the same single-env model (the compiled loop's), pen pressed on
the paper, for the same simulated time, on one thread per core (MuJoCo releases the GIL), once
before and once after ``collect`` (their mean is the baseline; the load average is printed).
Rates are simulated trial-seconds per second of wall clock, aggregate over the trials;
process start-up is excluded. Also: the same trials simulated by the compiled loop alone
(no summaries, no writing), to tell the simulation's share from the writer's; the CPU-time
ratio (this process's CPU, all threads, which other processes do not change); the time the
compiled loop spent inside ``mj_step`` (MuJoCo's own step timer, ``mjData.timer``), which
is the physics of the very trials collect simulates: the pressed, resting pen of the bare
baseline needs no constraint-solver iteration, the sliding pen of a demonstration about one
per step, so the same simulated time costs more physics (docs/performance.md §3b); and the
writer's cost per episode (``add_episode``, wall and CPU) from the first to the last
episode, which should stay flat.

Goal (issue 20): collect >= 0.75 of the bare stepping on all cores, writing included.

    python benchmarks/collect_speed.py [--trials 64] [--height-mm 45] [--duration-s 13]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time

import mujoco

from bilateral_il.datasets import writer as writer_mod
from bilateral_il.sim import fastloop
from bilateral_il.sim.world import SimConfig
from bilateral_il.task import HeightSchedule
from bilateral_il.teleop import collect as collect_mod
from bilateral_il.teleop.loop import TeleopSettings, run_teleop


def load() -> str:
    a, b, c = os.getloadavg()
    return f"load average {a:.2f} {b:.2f} {c:.2f} on {os.cpu_count()} cores"


def bare_rate(trials: int, duration_s: float, threads: int) -> tuple[float, float]:
    """(wall-clock rate, CPU-time rate) of bare mj_step on ``threads`` threads, for the same trials."""
    sys.path.insert(0, os.path.dirname(__file__))
    from sim_speed import _pressed_world

    sim = SimConfig()
    world = _pressed_world(1, sim)
    steps = int(round(duration_s / sim.control_period_s)) * sim.substeps
    per_thread = [trials // threads + (i < trials % threads) for i in range(threads)]
    datas = [[mujoco.MjData(world.model) for _ in range(k)] for k in per_thread]
    for group in datas:
        for d in group:
            mujoco.mj_copyData(d, world.model, world.data)

    def work(group: list) -> None:
        for d in group:
            mujoco.mj_step(world.model, d, nstep=steps)

    pool = [threading.Thread(target=work, args=(g,)) for g in datas]
    c0, t0 = time.process_time(), time.perf_counter()
    for t in pool:
        t.start()
    for t in pool:
        t.join()
    cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    return trials * duration_s / wall, trials * duration_s / cpu


class TimedWriter(writer_mod.DatasetWriter):
    """The dataset writer, timing each ``add_episode`` (wall and this thread's CPU)."""

    times: list[tuple[float, float]] = []

    def add_episode(self, record, meta, task=writer_mod.v3.DEFAULT_TASK):  # noqa: D102
        c0, t0 = time.thread_time(), time.perf_counter()
        index = super().add_episode(record, meta, task)
        TimedWriter.times.append((time.perf_counter() - t0, time.thread_time() - c0))
        return index


class PhysicsTimer:
    """Keeps the compiled loop's per-env ``MjData`` to read MuJoCo's own ``mj_step`` timer after the run."""

    def __init__(self) -> None:
        self.datas: list = []
        self._orig = fastloop.env_datas

    def __enter__(self) -> PhysicsTimer:
        def keep(*args, **kw):
            datas, noise = self._orig(*args, **kw)
            self.datas.extend(datas)
            return datas, noise

        fastloop.env_datas = keep
        return self

    def __exit__(self, *exc) -> None:
        fastloop.env_datas = self._orig

    def seconds(self) -> tuple[float, float]:
        """(time in mj_step, mean constraint-solver iterations at the last step) over the kept envs."""
        step = sum(d.timer[mujoco.mjtTimer.mjTIMER_STEP].duration for d in self.datas)
        return step, sum(int(d.solver_niter[0]) for d in self.datas) / max(1, len(self.datas))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=64)
    ap.add_argument("--height-mm", type=float, default=45.0)
    ap.add_argument("--duration-s", type=float, default=13.0)
    ap.add_argument("--batch-size", type=int, default=None, help="default: collect's default")
    args = ap.parse_args()
    cores = len(os.sched_getaffinity(0))
    sim_s = args.trials * args.duration_s
    run_teleop([HeightSchedule.constant(45.0)], [0], TeleopSettings(duration_s=0.01))  # build the C loop
    print(f"{args.trials} trials x {args.duration_s:g} s at {args.height_mm:g} mm = {sim_s:.0f} simulated s; "
          f"{cores} cores; {load()}")  # fmt: skip
    bare_before = bare_rate(args.trials, args.duration_s, cores)
    collect_mod.DatasetWriter = TimedWriter  # collect() looks the writer up at call time
    with tempfile.TemporaryDirectory() as tmp:
        c0, t0 = time.process_time(), time.perf_counter()
        collect_mod.collect(f"{tmp}/data", [args.height_mm], args.trials, args.duration_s, 0,
                            batch_size=args.batch_size, quiet=True)  # fmt: skip
        cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    batch = args.batch_size or collect_mod.default_batch_size(TeleopSettings(duration_s=args.duration_s))
    settings = TeleopSettings(duration_s=args.duration_s)
    c0, t0 = time.process_time(), time.perf_counter()
    for b0 in range(0, args.trials, batch):  # the same trials (seeds), simulated only
        seeds = [collect_mod.episode_seed(0, i) for i in range(b0, min(b0 + batch, args.trials))]
        run_teleop([HeightSchedule.constant(args.height_mm)] * len(seeds), seeds, settings)
    sim_cpu, sim_wall = time.process_time() - c0, time.perf_counter() - t0
    # mj_step's share of the C loop, on one thread (MuJoCo's timer is wall time: both parts of
    # the share are wall times of the same pass, so preemption scales them alike)
    n_share = min(8, args.trials)
    seeds = [collect_mod.episode_seed(0, i) for i in range(n_share)]
    with PhysicsTimer() as physics:
        t0 = time.perf_counter()
        run_teleop([HeightSchedule.constant(args.height_mm)] * n_share, seeds, settings, threads=1)
        share_wall = time.perf_counter() - t0
    step_s, iters = physics.seconds()
    share = step_s / share_wall
    physics_cpu = share * sim_cpu  # the physics of all the trials, per CPU second
    bare_after = bare_rate(args.trials, args.duration_s, cores)
    bare_wall = (bare_before[0] + bare_after[0]) / 2
    bare_cpu = (bare_before[1] + bare_after[1]) / 2
    rate, rate_cpu = sim_s / wall, sim_s / cpu
    print(f"bare mj_step, {cores} threads:     wall {bare_before[0]:6.1f}x before, "
          f"{bare_after[0]:6.1f}x after; CPU {bare_cpu:6.1f}x per core")  # fmt: skip
    print(f"collect, writing included:   wall {wall:6.1f} s ({rate:6.1f}x)   "
          f"CPU {cpu:6.1f} s ({rate_cpu:6.1f}x)")  # fmt: skip
    print(f"simulation only (C loop):    wall {sim_wall:6.1f} s ({sim_s / sim_wall:6.1f}x)   "
          f"CPU {sim_cpu:6.1f} s ({sim_s / sim_cpu:6.1f}x)")  # fmt: skip
    print(f"ratio collect / bare stepping: wall {rate / bare_wall:.2f}, CPU {rate_cpu / bare_cpu:.2f}   "
          f"(goal >= 0.75); simulation only / bare: CPU {sim_s / sim_cpu / bare_cpu:.2f}")  # fmt: skip
    print(f"collect's CPU beyond the simulation (summaries, writing): {cpu - sim_cpu:.1f} s, "
          f"{(cpu - sim_cpu) / args.trials * 1e3:.0f} ms per trial")  # fmt: skip
    print(f"physics of these trials: mj_step is {share:.0%} of the simulation ({n_share} trials on one "
          f"thread, MuJoCo's timer; {iters:.1f} solver iterations at the last step): {physics_cpu:.1f} CPU s "
          f"({sim_s / physics_cpu:.1f}x per core), against {sim_s / bare_cpu:.1f} s for the bare pressed "
          "pen")  # fmt: skip
    print(f"ratio collect / the physics of the same trials: CPU {physics_cpu / cpu:.2f}; "
          f"simulation only / the same physics: CPU {physics_cpu / sim_cpu:.2f}")  # fmt: skip
    times = TimedWriter.times
    n = len(times)
    k = max(1, min(8, n // 4))
    first_w, last_w = (sum(w for w, _ in part) / len(part) * 1e3 for part in (times[:k], times[-k:]))
    first_c, last_c = (sum(c for _, c in part) / len(part) * 1e3 for part in (times[:k], times[-k:]))
    print(f"add_episode per episode, episodes 1-{k} vs {n - k + 1}-{n}: wall {first_w:.0f} -> "
          f"{last_w:.0f} ms, CPU {first_c:.0f} -> {last_c:.0f} ms")  # fmt: skip
    marks = sorted({0, 1, n // 4, n // 2, 3 * n // 4, n - 1})
    print("  episode:  " + "  ".join(f"{i + 1:>5d}" for i in marks))
    print("  wall ms:  " + "  ".join(f"{times[i][0] * 1e3:5.0f}" for i in marks))
    print("  CPU ms:   " + "  ".join(f"{times[i][1] * 1e3:5.0f}" for i in marks))
    print(f"after: {load()}")


if __name__ == "__main__":
    from bilateral_il.experiments.provenance import print_provenance_at_exit

    print_provenance_at_exit()
    main()
