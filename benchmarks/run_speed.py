"""Speed of autonomous execution (``run_autonomous``), compiled against the Python loop (prints numbers).

A scripted policy (no network: it draws an arc 4 mm below the paper, so the pen touches
down and slides) isolates the 1 kHz part; a real policy adds its own 50 Hz cost on top
(``benchmarks/realtime_speed.py`` times that). For each batch size, in one run: the run
with the 1 ms periods compiled (``engine="c"``, one thread, so CPU and wall agree on an idle
core) and the Python runner (``engine="python"``), as simulated env-seconds per CPU second.
    python benchmarks/run_speed.py [--batch-sizes 1 16] [--duration-s 4]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from bilateral_il import kinematics
from bilateral_il.execution.runner import RunSettings, run_autonomous
from bilateral_il.task import HeightSchedule


class ScriptedArc:
    """Commands an arc 4 mm below the paper (yaw ±0.25 rad), pressing lightly."""

    kind = "s2sm"

    def reset(self, batch_size: int) -> None:
        self.k = 0

    def step(self, s_res: np.ndarray, m_prev: np.ndarray | None = None):
        self.k += 1
        b = len(s_res)
        yaw = 0.25 * np.sin(self.k * 0.06)
        x, y = 0.16 * np.cos(yaw), 0.16 * np.sin(yaw)
        tip = np.stack([np.full(b, x), np.full(b, y), np.full(b, 0.041)], -1)  # (B, 3)
        m_hat = np.zeros((b, 9))
        m_hat[:, :3] = kinematics.inverse(tip)
        m_hat[:, 7] = 0.02
        return s_res.copy(), m_hat


def rate(b: int, duration_s: float, engine: str, command: str) -> float:
    s = RunSettings(duration_s=duration_s, command=command)
    c0 = time.process_time()
    schedules = [HeightSchedule.constant(45.0)] * b
    run_autonomous(ScriptedArc(), schedules, list(range(b)), s, engine=engine, threads=1)
    return b * duration_s / (time.process_time() - c0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 16])
    ap.add_argument("--duration-s", type=float, default=4.0)
    ap.add_argument("--command", default="fb", choices=["conv", "fb"])
    args = ap.parse_args()
    rate(1, 0.05, "c", args.command)  # build the compiled loop
    a, b_, c = os.getloadavg()
    print(f"{args.command} runs of {args.duration_s:g} s at 45 mm; load average {a:.2f} {b_:.2f} {c:.2f}")
    print(f"{'B':>4} {'compiled x':>11} {'Python x':>9} {'speed-up':>9}")
    for b in args.batch_sizes:
        fast = max(rate(b, args.duration_s, "c", args.command) for _ in range(2))
        slow = rate(b, args.duration_s, "python", args.command)
        print(f"{b:>4} {fast:>11.1f} {slow:>9.1f} {fast / slow:>9.1f}")
    print("x = simulated env-seconds per CPU second (aggregate over B)")


if __name__ == "__main__":
    from bilateral_il.experiments.provenance import print_provenance_at_exit

    print_provenance_at_exit()
    main()
