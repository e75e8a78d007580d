"""Real-time runtime figures (prints numbers): sim-realtime autonomous run and the Touch stand-in.

1. ``--model CK``: a ``--duration-s`` (default 60 s) autonomous fb run on ``sim-realtime``
   (the MuJoCo world paced by the wall clock, the policy in its own thread), once with the
   C servo tick (runtime/servo.py) and once with the Python session tick it replaces, both
   at the same δ (``--policy-latency-ms``, default 5) while ``--competitors`` (default 2)
   CPU-bound processes compete for the cores: ticks, period p50/p99/max, deadline misses
   (ticks starting > 1 ms late), policy latency p50/p99, late predictions and misses, side
   by side; then the batch runner at the same δ, seed and height, the verdicts and how far
   each real-time slave trajectory is from the batch one.
2. ``--teleop``: ``--teleop-s`` (default 20 s) of 4ch teleop with the virtual operator on
   ``sim-realtime``, the C tick (the batch loop's own, on a C thread) beside the Python
   session tick, with the same competitors; and whether the C record equals the batch's.
3. ``--standin``: compiles the stand-in libHD.so (tests/devices/fake_hd/fake_hd.c) and runs
   ``--standin-s`` of 4ch teleop on its two devices through the HD servo loop, the C servo
   shim beside the Python tick, with the same competitors: master-slave RMS, timing, and
   whether both devices ended with force off and zero torque; with ``--model`` also the
   autonomous run on its slave (timing, late predictions, the exit).

The run and teleop sections end with the *platform floor* under the same competitors for the
same time (``--no-floor`` skips it):
``benchmarks/rt_floor.c``, a thread that does nothing but wait on the same absolute 1 ms
``clock_nanosleep`` deadlines at the same SCHED_FIFO 50, memory locked. Its late ticks are
the machine's (scheduler, hypervisor, interrupts), not the servo tick's; a tick cannot do
better than it. Each row also says how much CPU time the hypervisor took from this guest
meanwhile (``steal``, /proc/stat).

The machine's load average is printed before and after: timings on a loaded machine are
worse than on an idle one (the paced loop asks for SCHED_FIFO where it may; see
``realtime.scheduling``).
Run: ``.venv/bin/python benchmarks/realtime_speed.py --model runs/s2sm-n5 --teleop --standin``.
"""

from __future__ import annotations

import argparse
import ctypes
import json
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
    rt.setdefault("steal_s", LAST_STEAL_S[0])
    print(f"  ticks {rt['ticks']}, period p50 {rt['period_p50_us']:.1f} µs, p99 {rt['period_p99_us']:.1f} "
          f"µs, max {rt['period_max_us']:.0f} µs, deadline misses {rt['deadline_misses']} "
          f"({rt.get('scheduling')}); steal meanwhile {rt['steal_s']:.2f} s")  # fmt: skip
    if rt.get("policy_latency_p99_ms") is not None:
        print(f"  policy latency p50 {rt['policy_latency_p50_ms']:.2f} ms, p99 "
              f"{rt['policy_latency_p99_ms']:.2f} ms; late predictions {rt.get('late_predictions', 0)}, "
              f"missed {rt['policy_misses']} of {rt['policy_requests']}")  # fmt: skip


def table(rows: list[tuple[str, dict]]) -> None:
    """The rows' timing side by side (one row per tick)."""
    print(f"  {'tick':8s} {'ticks':>7s} {'misses':>7s} {'p50 µs':>8s} {'p99 µs':>8s} {'max µs':>8s} "
          f"{'policy p99 ms':>14s} {'late':>5s} {'miss':>5s} {'steal s':>8s}  scheduling")  # fmt: skip
    for tick, rt in rows:
        lat = rt["policy_latency_p99_ms"]
        print(f"  {tick:8s} {rt['ticks']:7d} {rt['deadline_misses']:7d} {rt['period_p50_us']:8.1f} "
              f"{rt['period_p99_us']:8.1f} {rt['period_max_us']:8.0f} "
              f"{'-' if lat is None else format(lat, '.2f'):>14s} "
              f"{rt.get('late_predictions', 0):5d} "
              f"{rt.get('policy_misses', 0):5d} {rt.get('steal_s', float('nan')):8.2f}  "
              f"{rt.get('scheduling')}")  # fmt: skip


def steal_s() -> float:
    """CPU time the hypervisor has taken from this guest since boot, all CPUs [s] (/proc/stat)."""
    try:
        fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


LAST_STEAL_S = [0.0]  # steal during the last loaded() call


def loaded(n_competitors: int, fn, *args, **kwargs):
    """``fn(*args, **kwargs)`` while ``n_competitors`` CPU-bound processes run; its result and wall time."""
    procs = competitors(n_competitors)
    s0 = steal_s()
    try:
        t0 = time.perf_counter()
        out = fn(*args, **kwargs)
        return out, time.perf_counter() - t0
    finally:
        LAST_STEAL_S[0] = steal_s() - s0
        for p in procs:
            p.kill()
            p.wait()


def _floor(duration_s: float) -> dict:
    cc = shutil.which("cc") or shutil.which("gcc")
    exe = Path(tempfile.mkdtemp(prefix="rt_floor.")) / "rt_floor"
    subprocess.run([cc, "-O2", "-o", str(exe), str(ROOT / "benchmarks" / "rt_floor.c"), "-lpthread", "-lm"],
                   check=True)  # fmt: skip
    out = subprocess.run([str(exe), str(duration_s)], check=True, capture_output=True, text=True).stdout
    shutil.rmtree(exe.parent, ignore_errors=True)
    return {**json.loads(out), "policy_latency_p99_ms": None}


def floor_row(duration_s: float, n_competitors: int) -> tuple[str, dict]:
    """The platform floor (rt_floor.c) under the same competitors for ``duration_s``."""
    rt, _ = loaded(n_competitors, _floor, duration_s)
    rt["steal_s"] = LAST_STEAL_S[0]
    print(f"  platform floor (a SCHED_FIFO thread waiting on the same deadlines, no work) ({load()})")
    show(rt)
    return "floor", rt


def competitors(n: int) -> list[subprocess.Popen]:
    """``n`` CPU-bound processes (busy loops) competing for the cores; the caller kills them."""
    import sys

    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def sim_realtime(model: str, duration_s: float, seed: int, height: str, command: str, latency_ms: int,
                 ticks: list[str], n_competitors: int, floor: bool = True) -> None:  # fmt: skip
    import torch

    from bilateral_il.execution.outputs import run_metrics
    from bilateral_il.execution.runner import RunSettings, run_autonomous
    from bilateral_il.policies.policy import load_policy
    from bilateral_il.runtime.api import realtime_run
    from bilateral_il.task import HeightSchedule

    torch.set_num_threads(1)
    settings = RunSettings(duration_s=duration_s, command=command, policy_latency_ms=latency_ms)
    schedule = HeightSchedule.parse(height)
    print(f"sim-realtime {command} run, {duration_s:g} s, {height} mm, seed {seed}, δ {latency_ms} ms, "
          f"model {model}, {n_competitors} CPU-bound competitors ({load()})")  # fmt: skip
    rows, runs = [], {}
    for tick in ticks:
        policy = load_policy(model)
        (rr, res), wall = loaded(n_competitors, realtime_run, policy, "sim-realtime", settings, schedule,
                                 seed, tick=tick)  # fmt: skip
        rt = res.realtime
        why = f" ({rr.stop_reason} at {rr.meta.get('stop_time_s')} s)" if rr.stop_reason else ""
        print(f"  {tick} tick: wall {wall:.1f} s, ended by {res.ended_by}{why} ({load()})")
        show(rt)
        rows.append((tick, rt))
        runs[tick] = (rr, run_metrics(rr, settings.task, policy.references))
    if floor:
        rows.append(floor_row(duration_s, n_competitors))
    table(rows)
    policy = load_policy(model)
    batch = run_autonomous(policy, [schedule], [seed], settings)[0]
    m_b = run_metrics(batch, settings.task, policy.references)
    for name, (rr, m) in [*runs.items(), ("batch", (batch, m_b))]:
        strict = "n/a" if m["strict"] is None else m["strict"]["success"]
        th = rr.record["truth.theta_s"]
        d = np.abs(th - batch.record["truth.theta_s"][: len(th)])
        print(f"  {name:8s}: strict {strict}, loose {m['loose']['success']}, θ1 amplitude "
              f"{m['theta1_amplitude']:.3f} rad; slave θ vs batch at the same δ: "
              f"max |Δ| {d.max():.2e} rad")  # fmt: skip
    print(f"  after: {load()}")


def teleop(duration_s: float, ticks: list[str], n_competitors: int, floor: bool = True) -> None:
    from bilateral_il.runtime.api import realtime_teleop
    from bilateral_il.task import HeightSchedule
    from bilateral_il.teleop.loop import TeleopSettings, run_teleop

    settings, schedule = TeleopSettings(duration_s=duration_s), HeightSchedule.constant(45)
    print(f"sim-realtime 4ch teleop, virtual operator, {duration_s:g} s, 45 mm, seed 0, "
          f"{n_competitors} CPU-bound competitors ({load()})")  # fmt: skip
    rows = []
    for tick in ticks:
        (res, _), wall = loaded(
            n_competitors, realtime_teleop, "sim-realtime", settings, schedule, 0, tick=tick
        )
        print(f"  {tick} tick: wall {wall:.1f} s, ended by {res.ended_by} ({load()})")
        show(res.realtime)
        rows.append((tick, res.realtime))
        if tick == "c":
            batch = run_teleop([schedule], [0], settings)[0][0]
            d = max(float(np.nanmax(np.abs(batch[c] - res.record[c]))) for c in batch)
            print(f"  C record vs the batch loop's (same seed): max |Δ| over all columns {d:.1e}")
    if floor:
        rows.append(floor_row(duration_s, n_competitors))
    table(rows)
    print(f"  after: {load()}")


def standin(duration_s: float, ticks: list[str], n_competitors: int, model: str | None = None,
            command: str = "fb", latency_ms: int = 5) -> None:  # fmt: skip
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
    fake = ctypes.CDLL(str(lib))
    print(f"stand-in libHD.so, 4ch teleop {duration_s:g} s through the HD servo loop, "
          f"{n_competitors} CPU-bound competitors ({load()})")  # fmt: skip
    rows = []
    for tick in ticks:
        fake.fakehd_reset()
        (res, _), wall = loaded(n_competitors, realtime_teleop, "touch",
                                TeleopSettings(duration_s=duration_s), HeightSchedule.constant(45), 0,
                                "master", "slave", str(lib), SessionSettings(duration_s=duration_s),
                                tick=tick)  # fmt: skip
        m, s = res.record["action"], res.record["observation.state"]
        rms = np.sqrt(np.mean((m[:, :3] - s[:, :3]) ** 2))
        print(f"  {tick} tick: ended by {res.ended_by}; master θ1 range {np.ptp(m[:, 0]):.2f} rad; "
              f"slave-master RMS {rms:.4f} rad (goal < 0.02) ({load()})")  # fmt: skip
        show(res.realtime)
        rows.append((tick, res.realtime))
        for name in ("master", "slave"):
            t = (ctypes.c_double * 3)()
            fake.fakehd_last_torque_mnm(name.encode(), t)
            print(f"    {name}: force output {'ON' if fake.fakehd_force_enabled(name.encode()) else 'off'}, "
                  f"last torque {list(t)} mN m")  # fmt: skip
    table(rows)
    if model:
        standin_run(str(lib), fake, model, duration_s, ticks, n_competitors, command, latency_ms)
    shutil.rmtree(tmp, ignore_errors=True)


def standin_run(lib: str, fake, model: str, duration_s: float, ticks: list[str], n_competitors: int,
                command: str, latency_ms: int) -> None:  # fmt: skip
    """The autonomous run on the stand-in's slave (timing and the exit; its dynamics are not a Touch's)."""
    import torch

    from bilateral_il.execution.runner import RunSettings
    from bilateral_il.policies.policy import load_policy
    from bilateral_il.runtime.api import realtime_run
    from bilateral_il.runtime.session import SessionSettings
    from bilateral_il.task import HeightSchedule

    torch.set_num_threads(1)
    settings = RunSettings(duration_s=duration_s, command=command, policy_latency_ms=latency_ms)
    print(f"stand-in libHD.so, {command} run of {model} on its slave, {duration_s:g} s, δ {latency_ms} ms, "
          f"{n_competitors} CPU-bound competitors ({load()})")  # fmt: skip
    rows = []
    for tick in ticks:
        fake.fakehd_reset()
        policy = load_policy(model)
        (rr, res), _ = loaded(n_competitors, realtime_run, policy, "touch", settings,
                              HeightSchedule.constant(45), 0, "slave", lib,
                              SessionSettings(duration_s=duration_s), tick=tick)  # fmt: skip
        why = f" ({rr.stop_reason})" if rr.stop_reason else ""
        off = not fake.fakehd_force_enabled(b"slave")
        print(f"  {tick} tick: ended by {res.ended_by}{why}; slave force off at the end: {off} ({load()})")
        show(res.realtime)
        rows.append((tick, res.realtime))
    table(rows)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", help="checkpoint for the sim-realtime run (skipped without)")
    p.add_argument("--duration-s", type=float, default=60.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--height-mm", default="45")
    p.add_argument("--command", default="fb", choices=["conv", "fb"])
    p.add_argument("--policy-latency-ms", type=int, default=5, help="δ for both ticks (default 5)")
    p.add_argument(
        "--tick",
        choices=["c", "python", "both"],
        default="both",
        help="the 1 kHz tick: C, the Python session it replaces, or both (default)",
    )
    p.add_argument("--competitors", type=int, default=2, help="CPU-bound processes meanwhile (default 2)")
    p.add_argument("--no-floor", action="store_true", help="skip the platform floor rows (rt_floor.c)")
    p.add_argument("--teleop", action="store_true", help="also run 4ch teleop on sim-realtime")
    p.add_argument("--teleop-s", type=float, default=20.0)
    p.add_argument("--standin", action="store_true", help="also run 4ch teleop on the stand-in libHD.so")
    p.add_argument("--standin-s", type=float, default=10.0)
    args = p.parse_args()
    ticks = ["c", "python"] if args.tick == "both" else [args.tick]
    if args.model:
        sim_realtime(args.model, args.duration_s, args.seed, args.height_mm, args.command,
                     args.policy_latency_ms, ticks, args.competitors, not args.no_floor)  # fmt: skip
    if args.teleop:
        teleop(args.teleop_s, ticks, args.competitors, not args.no_floor)
    if args.standin:
        standin(args.standin_s, ticks, args.competitors, args.model, args.command, args.policy_latency_ms)


if __name__ == "__main__":
    from bilateral_il.experiments.provenance import print_provenance_at_exit

    print_provenance_at_exit()
    main()
