"""Simulation speed of the closed 4ch loop against the bare MuJoCo step (prints numbers).

For each batch size B it measures, in one run and on the same machine:

- *closed loop, C*: :func:`bilateral_il.teleop.loop.run_teleop` with ``engine="c"`` (the
  compiled loop: encoders, pseudo-derivative, DOB/RFOB, 4ch law, virtual operator,
  recording of every column; each env on its own MjData of the single-env model);
- *closed loop, Python*: the same with ``engine="python"`` (one MuJoCo model for the batch);
- *bare step, same model*: ``mj_step`` alone on B MjData of the single-env model that the
  C loop steps (``nstep`` calls, no Python per step), the same substeps per 1 ms period;
- *bare step, batch model*: ``mj_step`` alone on ``build_model(B)``, the Python loop's model.

Every bare step has the pens pressed on the paper (45 mm, 1 N), so contacts are solved as
in the closed loop. Rates are simulated env-seconds per second of this process's CPU time
(aggregate over the B envs, all threads summed: other processes' load does not count),
best of ``--repeat``; the C loop's wall-clock rate on ``--threads`` threads is printed too,
with the load average (wall-clock figures need idle cores). Goals (issue 11): closed loop at
B = 1 >= 40x real time; at B = 64 a cost <= 2x the bare step of the same model.
Run: ``.venv/bin/python benchmarks/sim_speed.py [--batch-sizes 1 64] [--physics-dt-ms 1]``.
"""

from __future__ import annotations

import argparse
import os
import time

import mujoco
import numpy as np

from bilateral_il import kinematics
from bilateral_il.sim.world import SimConfig, TouchWorld
from bilateral_il.task import HeightSchedule
from bilateral_il.teleop.loop import TeleopSettings, run_teleop


def _pressed_world(batch_size: int, sim: SimConfig) -> TouchWorld:
    """A world whose slaves press their pens with 1 N on the paper at 45 mm (constant torques)."""
    world = TouchWorld(batch_size, sim)
    theta = kinematics.inverse(np.array([[0.16, 0.0, 0.045]]))[0]
    world.reset(theta, 0.045)
    model, data = world.model, world.data
    gravity = data.qfrc_bias[world._vadr]  # (B, 2, 3) at rest = gravity torque
    press = kinematics.jacobian(theta[None])[0].T @ np.array([0.0, 0.0, -1.0])
    ctrl = gravity.copy()
    ctrl[:, 1] += press
    data.ctrl[world._act] = ctrl
    mujoco.mj_step(model, data, nstep=50 * sim.substeps)  # settle onto the paper
    assert np.all(world.contact_normal_force() > 0.5)
    return world


def bare_batch_model_rate(batch_size: int, sim: SimConfig, steps: int) -> float:
    """Env-seconds per CPU second of mj_step alone on the B-env model (the Python loop's)."""
    world = _pressed_world(batch_size, sim)
    t0 = time.process_time()
    mujoco.mj_step(world.model, world.data, nstep=steps * sim.substeps)
    return batch_size * steps * sim.control_period_s / (time.process_time() - t0)


def bare_single_model_rate(batch_size: int, sim: SimConfig, steps: int) -> float:
    """Env-seconds per CPU second of mj_step alone on B MjData of the single-env model (the C loop's)."""
    world = _pressed_world(1, sim)
    datas = [mujoco.MjData(world.model) for _ in range(batch_size)]
    for d in datas:
        mujoco.mj_copyData(d, world.model, world.data)
    t0 = time.process_time()
    for d in datas:
        mujoco.mj_step(world.model, d, nstep=steps * sim.substeps)
    return batch_size * steps * sim.control_period_s / (time.process_time() - t0)


def closed_loop_rate(batch_size: int, sim: SimConfig, duration_s: float, engine: str,
                     threads: int | None = None) -> tuple[float, float]:  # fmt: skip
    """(CPU-time rate, wall-clock rate) of run_teleop, set-up and recording included."""
    settings = TeleopSettings(duration_s=duration_s, sim=sim)
    schedules = [HeightSchedule.constant(45.0)] * batch_size
    t0, w0 = time.process_time(), time.perf_counter()
    run_teleop(schedules, list(range(batch_size)), settings, engine=engine, threads=threads)
    cpu, wall = time.process_time() - t0, time.perf_counter() - w0
    return batch_size * duration_s / cpu, batch_size * duration_s / wall


def load() -> str:
    a, b, c = os.getloadavg()
    return f"load average {a:.2f} {b:.2f} {c:.2f} on {os.cpu_count()} cores"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 64])
    parser.add_argument("--duration-s", type=float, default=13.0,
                        help="simulated seconds per run (set-up included)")  # fmt: skip
    parser.add_argument("--python-duration-s", type=float, default=2.0,
                        help="simulated seconds of the (slow) Python reference runs")  # fmt: skip
    parser.add_argument("--physics-dt-ms", type=float, default=None)
    parser.add_argument("--threads", type=int, default=len(os.sched_getaffinity(0)))
    parser.add_argument("--repeat", type=int, default=2, help="best of this many runs")
    args = parser.parse_args()
    sim = SimConfig() if args.physics_dt_ms is None else SimConfig(physics_dt_s=args.physics_dt_ms / 1e3)
    run_teleop([HeightSchedule.constant(45.0)], [0], TeleopSettings(duration_s=0.01), engine="c")  # build
    print(f"physics step {sim.physics_dt_s * 1e3:g} ms, {sim.substeps} substeps per 1 ms period; {load()}")
    print(f"{'B':>4} {'C loop x':>9} {'bare same x':>12} {'cost ratio':>11} {'Python x':>9} "
          f"{'bare batch x':>13} {'C wall x':>9} (threads {args.threads})")  # fmt: skip
    for b in args.batch_sizes:
        steps = int(args.duration_s * 1000)
        c_cpu = max(closed_loop_rate(b, sim, args.duration_s, "c", 1)[0] for _ in range(args.repeat))
        py = max(closed_loop_rate(b, sim, args.python_duration_s, "python")[0] for _ in range(args.repeat))
        bare_same = max(bare_single_model_rate(b, sim, steps) for _ in range(args.repeat))
        bare_batch = max(bare_batch_model_rate(b, sim, steps) for _ in range(args.repeat))
        c_wall = max(closed_loop_rate(b, sim, args.duration_s, "c", args.threads)[1]
                     for _ in range(args.repeat))  # fmt: skip
        print(f"{b:>4} {c_cpu:>9.1f} {bare_same:>12.1f} {bare_same / c_cpu:>11.2f} {py:>9.1f} "
              f"{bare_batch:>13.1f} {c_wall:>9.1f}")  # fmt: skip
    print("x = simulated env-seconds per second (CPU time, aggregate over B; 'C wall': wall clock")
    print("on --threads threads); cost ratio = C closed-loop time / bare-step time of the same model")
    print(f"after: {load()}")


if __name__ == "__main__":
    from bilateral_il.experiments.provenance import print_provenance_at_exit

    print_provenance_at_exit()
    main()
