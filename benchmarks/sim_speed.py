"""Simulation speed of the closed 4ch loop against the bare MuJoCo step (prints numbers).

For each batch size B it measures, in one run and on the same machine:

- *closed loop*: :func:`bilateral_il.teleop.loop.run_teleop` (two robots per env, encoders,
  pseudo-derivative, DOB/RFOB, 4ch law, virtual operator, recording of every column);
- *bare step*: ``mj_step`` on the same compiled model (``build_model(B)``, built by
  TouchWorld), the same number of physics substeps per 1 ms control period, nothing else.

It prints simulated seconds per second of this process's CPU time (aggregate over the B
envs; CPU time rather than wall time because the machine is shared, so other processes'
load does not count; the loop is single-threaded, so on an idle machine the two agree),
best of ``--repeat`` runs, and the ratio closed-loop cost / bare-step cost.
Run: ``.venv/bin/python benchmarks/sim_speed.py [--physics-dt-ms 1]``.
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

from bilateral_il import kinematics
from bilateral_il.sim.world import SimConfig, TouchWorld
from bilateral_il.task import HeightSchedule
from bilateral_il.teleop.loop import TeleopSettings, run_teleop


def bare_step_rate(batch_size: int, sim: SimConfig, steps: int) -> float:
    """Simulated env-seconds per CPU second of the bare mj_step loop.

    Same compiled model and the same contacts as the closed loop: every slave's pen is
    put on the paper (45 mm) and pressed with 1 N by constant motor torques (gravity
    torque + J^T F); the masters hold against gravity. Only mj_step runs in the loop.
    """
    world = TouchWorld(batch_size, sim)
    theta = kinematics.inverse(np.array([[0.16, 0.0, 0.045]]))[0]
    world.reset(theta, 0.045)
    model, data = world.model, world.data
    gravity = data.qfrc_bias[world._vadr]  # (B, 2, 3) at rest = gravity torque
    press = kinematics.jacobian(theta[None])[0].T @ np.array([0.0, 0.0, -1.0])
    ctrl = gravity.copy()
    ctrl[:, 1] += press
    data.ctrl[world._act] = ctrl
    for _ in range(50 * sim.substeps):  # settle onto the paper
        mujoco.mj_step(model, data)
    assert np.all(world.contact_normal_force() > 0.5)
    sub = sim.substeps
    t0 = time.process_time()
    for _ in range(steps):
        for _ in range(sub):
            mujoco.mj_step(model, data)
    wall = time.process_time() - t0
    return batch_size * steps * sim.control_period_s / wall


def closed_loop_rate(batch_size: int, sim: SimConfig, duration_s: float) -> float:
    """Simulated env-seconds per CPU second of run_teleop (set-up and recording included)."""
    settings = TeleopSettings(duration_s=duration_s, sim=sim)
    schedules = [HeightSchedule.constant(45.0)] * batch_size
    t0 = time.process_time()
    run_teleop(schedules, list(range(batch_size)), settings)
    wall = time.process_time() - t0
    return batch_size * duration_s / wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 64])
    parser.add_argument(
        "--duration-s", type=float, default=3.0,
        help="simulated seconds per run (model building, about 0.1 s at B = 64, included)",
    )  # fmt: skip
    parser.add_argument("--physics-dt-ms", type=float, default=None)
    parser.add_argument("--repeat", type=int, default=2, help="best of this many runs")
    args = parser.parse_args()
    sim = SimConfig() if args.physics_dt_ms is None else SimConfig(physics_dt_s=args.physics_dt_ms / 1e3)
    print(f"physics step {sim.physics_dt_s * 1e3:g} ms, {sim.substeps} substeps per 1 ms period")
    print(f"{'B':>4} {'closed loop x':>14} {'bare mj_step x':>15} {'cost ratio':>11}")
    for b in args.batch_sizes:
        duration = args.duration_s
        closed = max(closed_loop_rate(b, sim, duration) for _ in range(args.repeat))
        bare = max(bare_step_rate(b, sim, int(duration * 1000)) for _ in range(args.repeat))
        print(f"{b:>4} {closed:>14.1f} {bare:>15.1f} {bare / closed:>11.2f}")
    print("x = simulated env-seconds per CPU second (aggregate over B); "
          "cost ratio = closed-loop time / bare-step time")  # fmt: skip


if __name__ == "__main__":
    main()
