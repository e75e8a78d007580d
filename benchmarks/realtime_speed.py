"""Real-time runtime figures (prints numbers): sim-realtime autonomous run and the Touch stand-in.

1. ``--model CK``: a ``--duration-s`` (default 60 s) autonomous fb run on ``sim-realtime``
   (the MuJoCo world paced by the wall clock, the policy in its 50 Hz thread): ticks,
   period p50/p99/max, deadline misses (ticks starting > 1 ms late), policy latency
   p50/p99, late predictions; then the batch runner on the same model, seed and height,
   and both verdicts (strict and loose success) side by side.
2. ``--standin``: compiles the stand-in libHD.so (tests/devices/fake_hd/fake_hd.c) and runs
   ``--standin-s`` of 4ch teleop on its two devices through the HD servo loop: master-slave
   RMS, timing, and whether both devices ended with force off and zero torque.

The machine's load average is printed before and after: timings on a loaded machine are
worse than on an idle one (the paced loop asks for SCHED_FIFO where it may; see
``realtime.scheduling``).
Run: ``.venv/bin/python benchmarks/realtime_speed.py --model runs/s2sm-n5 --standin``.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def load() -> str:
    a, b, c = os.getloadavg()
    return f"load average {a:.2f} {b:.2f} {c:.2f} on {os.cpu_count()} cores"


def show(rt: dict) -> None:
    print(f"  ticks {rt['ticks']}, period p50 {rt['period_p50_us']:.1f} µs, p99 {rt['period_p99_us']:.1f} "
          f"µs, max {rt['period_max_us']:.0f} µs, deadline misses {rt['deadline_misses']} "
          f"({rt.get('scheduling')})")  # fmt: skip
    if rt.get("policy_latency_p99_ms") is not None:
        print(f"  policy latency p50 {rt['policy_latency_p50_ms']:.2f} ms, p99 "
              f"{rt['policy_latency_p99_ms']:.2f} ms; late predictions {rt['policy_misses']} of "
              f"{rt['policy_requests']}")  # fmt: skip


def sim_realtime(model: str, duration_s: float, seed: int, height: str, command: str) -> None:
    import torch

    from bilateral_il.execution.outputs import run_metrics
    from bilateral_il.execution.runner import RunSettings, run_autonomous
    from bilateral_il.policies.policy import load_policy
    from bilateral_il.runtime.api import realtime_run
    from bilateral_il.task import HeightSchedule

    torch.set_num_threads(1)
    settings = RunSettings(duration_s=duration_s, command=command)
    schedule = HeightSchedule.parse(height)
    print(f"sim-realtime {command} run, {duration_s:g} s, {height} mm, seed {seed}, model {model} ({load()})")
    policy = load_policy(model)
    t0 = time.perf_counter()
    rr, res = realtime_run(policy, "sim-realtime", settings, schedule, seed)
    print(f"  wall {time.perf_counter() - t0:.1f} s, ended by {res.ended_by}")
    show(res.realtime)
    m_rt = run_metrics(rr, settings.task, policy.references)
    policy = load_policy(model)
    batch = run_autonomous(policy, [schedule], [seed], settings)[0]
    m_b = run_metrics(batch, settings.task, policy.references)
    for name, m in (("sim-realtime", m_rt), ("batch runner", m_b)):
        strict = "n/a" if m["strict"] is None else m["strict"]["success"]
        print(f"  {name:12s}: strict {strict}, loose {m['loose']['success']}, θ1 amplitude "
              f"{m['theta1_amplitude']:.3f} rad — {m['reason']}")  # fmt: skip
    d = np.abs(rr.record["truth.theta_s"] - batch.record["truth.theta_s"])
    print(f"  slave θ, realtime vs batch: max |Δ| {d.max():.4f} rad, RMS {np.sqrt(np.mean(d**2)):.4f} rad")
    print(f"  after: {load()}")


def standin(duration_s: float) -> None:
    from bilateral_il.runtime.api import realtime_teleop
    from bilateral_il.runtime.session import SessionSettings
    from bilateral_il.task import HeightSchedule
    from bilateral_il.teleop.loop import TeleopSettings

    cc = shutil.which("gcc") or shutil.which("cc")
    tmp = Path(tempfile.mkdtemp(prefix="fake_hd."))
    lib = tmp / "libHD.so"
    src = ROOT / "tests" / "devices" / "fake_hd" / "fake_hd.c"
    subprocess.run([cc, "-shared", "-fPIC", "-O2", "-o", str(lib), str(src), "-lpthread", "-lm"], check=True)
    os.environ.update(FAKE_HD_DEVICES="master,slave", FAKE_HD_HAND="master,0,0.3,0.5,0.2,0.005")
    print(f"stand-in libHD.so, 4ch teleop {duration_s:g} s through the HD servo loop ({load()})")
    res, _ = realtime_teleop("touch", TeleopSettings(duration_s=duration_s), HeightSchedule.constant(45), 0,
                             "master", "slave", str(lib), SessionSettings(duration_s=duration_s))  # fmt: skip
    m, s = res.record["action"], res.record["observation.state"]
    print(f"  ended by {res.ended_by}; master θ1 range {np.ptp(m[:, 0]):.2f} rad; slave-master RMS "
          f"{np.sqrt(np.mean((m[:, :3] - s[:, :3]) ** 2)):.4f} rad (goal < 0.02)")  # fmt: skip
    show(res.realtime)
    fake = ctypes.CDLL(str(lib))
    for name in ("master", "slave"):
        t = (ctypes.c_double * 3)()
        fake.fakehd_last_torque_mnm(name.encode(), t)
        print(f"  {name}: force output {'ON' if fake.fakehd_force_enabled(name.encode()) else 'off'}, "
              f"last torque {list(t)} mN m")  # fmt: skip
    shutil.rmtree(tmp, ignore_errors=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", help="checkpoint for the sim-realtime run (skipped without)")
    p.add_argument("--duration-s", type=float, default=60.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--height-mm", default="45")
    p.add_argument("--command", default="fb", choices=["conv", "fb"])
    p.add_argument("--standin", action="store_true", help="also run 4ch teleop on the stand-in libHD.so")
    p.add_argument("--standin-s", type=float, default=10.0)
    args = p.parse_args()
    if args.model:
        sim_realtime(args.model, args.duration_s, args.seed, args.height_mm, args.command)
    if args.standin:
        standin(args.standin_s)


if __name__ == "__main__":
    main()
