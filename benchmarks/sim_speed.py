"""Simulation speed of the closed 4ch loop against the bare MuJoCo step (prints numbers).

For each batch size B it measures, in one run and on the same machine:

- *closed loop*: :func:`bilateral_il.teleop.loop.run_teleop` (two robots per env, encoders,
  pseudo-derivative, DOB/RFOB, 4ch law, virtual operator, recording of every column);
- *bare step*: ``mj_step`` on the same compiled model (``build_model(B)``), the same
  number of physics substeps per 1 ms control period, nothing else.

It prints simulated seconds per wall second (aggregate over the B envs) and the ratio
closed-loop cost / bare-step cost. Run: ``.venv/bin/python benchmarks/sim_speed.py``.
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

from bilateral_il.sim.world import SimConfig, TouchWorld, build_model
from bilateral_il.task import HeightSchedule
from bilateral_il.teleop.loop import TeleopSettings, run_teleop


def bare_step_rate(batch_size: int, sim: SimConfig, steps: int) -> float:
    """Simulated env-seconds per wall second of the bare mj_step loop."""
    world = TouchWorld(batch_size, sim)  # same model, a realistic start pose
    theta0 = np.array([0.0, 0.6, -1.4])
    world.reset(theta0, 0.045)
    model, data = world.model, world.data
    sub = sim.substeps
    t0 = time.perf_counter()
    for _ in range(steps):
        for _ in range(sub):
            mujoco.mj_step(model, data)
    wall = time.perf_counter() - t0
    assert model.nu == build_model(batch_size, sim).nu
    return batch_size * steps * sim.control_period_s / wall


def closed_loop_rate(batch_size: int, sim: SimConfig, duration_s: float) -> float:
    """Simulated env-seconds per wall second of run_teleop (recording included)."""
    settings = TeleopSettings(duration_s=duration_s, sim=sim)
    schedules = [HeightSchedule.constant(45.0)] * batch_size
    t0 = time.perf_counter()
    run_teleop(schedules, list(range(batch_size)), settings)
    wall = time.perf_counter() - t0
    return batch_size * duration_s / wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 64])
    parser.add_argument(
        "--duration-s", type=float, default=3.0,
        help="simulated seconds per closed-loop run (B=1; shorter for big B)",
    )  # fmt: skip
    parser.add_argument("--physics-dt-ms", type=float, default=None)
    args = parser.parse_args()
    sim = (
        SimConfig()
        if args.physics_dt_ms is None
        else SimConfig(physics_dt_s=args.physics_dt_ms / 1e3)
    )
    print(f"physics step {sim.physics_dt_s * 1e3:g} ms, {sim.substeps} substeps per 1 ms period")
    print(f"{'B':>4} {'closed loop x':>14} {'bare mj_step x':>15} {'cost ratio':>11}")
    for b in args.batch_sizes:
        duration = max(0.5, args.duration_s / max(1, b // 8))
        closed = closed_loop_rate(b, sim, duration)
        bare = bare_step_rate(b, sim, int(duration * 1000))
        print(f"{b:>4} {closed:>14.1f} {bare:>15.1f} {bare / closed:>11.2f}")
    print("x = simulated env-seconds per wall second (aggregate over B); "
          "cost ratio = closed-loop wall time / bare-step wall time")  # fmt: skip


if __name__ == "__main__":
    main()
