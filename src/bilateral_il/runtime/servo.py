"""sim-realtime with the servo tick in C: the 1 kHz step never runs Python (issue 19).

The tick is the batch runner's own compiled tick (``fr_tick`` in sim/fastloop.c: command
hold with the policy latency δ and the 1 ms LPF, encoders, estimator and slave law,
watchdog, world step, recording), driven by a C thread on absolute ``clock_nanosleep``
deadlines (``rt_start``). The policy stays in Python, in a thread of its own, with the batch
runners' :class:`~bilateral_il.execution.kernel.PolicyKernel`; the two exchange S_res and
the next command through two seqlocks in a shared C struct (``RtShared``), and a semaphore
wakes the policy. A prediction made from S_res of frame k is taken at tick k + δ, or when it
comes if later (a *late prediction*, counted); one still missing at the next request is a
*policy miss*. With a policy that meets δ the record is the batch runner's at the same δ
and seed (tests/runtime/test_servo.py).
"""

from __future__ import annotations

import ctypes
import signal
import sys
import threading
import time

import numpy as np

from bilateral_il.errors import UserError
from bilateral_il.execution.kernel import PolicyKernel, policy_period_steps, run_meta
from bilateral_il.execution.watchdog import stop_text
from bilateral_il.runtime.session import SessionResult
from bilateral_il.runtime.timing import TickTimer
from bilateral_il.signals import CONTROL_PERIOD_S, allocate

_I64P = ctypes.POINTER(ctypes.c_int64)

#: δ for real time when none is given: above the policy latency p99 measured under load
#: (S2SM N = 5 on 2 cores with two CPU-bound competitors, benchmarks/realtime_speed.py), with margin.
DEFAULT_REALTIME_LATENCY_MS = 5


class RtShared(ctypes.Structure):
    """Mirror of ``RtShared`` in servo_handoff.h (checked field by field at load)."""

    _fields_ = [
        ("req_seq", ctypes.c_uint64), ("req_k", ctypes.c_int64), ("s_res", ctypes.c_double * 9),
        ("ans_seq", ctypes.c_uint64), ("ans_k", ctypes.c_int64), ("x_next", ctypes.c_double * 9),
        ("pred", ctypes.c_double * 18),
        ("stop", ctypes.c_int32), ("policy_failed", ctypes.c_int32), ("period", ctypes.c_int32),
        ("delta", ctypes.c_int32), ("npred", ctypes.c_int32), ("fifo", ctypes.c_int32),
        ("nticks", ctypes.c_int64), ("tick", ctypes.c_int64), ("requests", ctypes.c_int64),
        ("policy_misses", ctypes.c_int64), ("late", ctypes.c_int64),
        ("start_ns", _I64P), ("taken_tick", _I64P), ("wake", ctypes.c_void_p), ("thread", ctypes.c_void_p),
        ("job", ctypes.c_void_p),
    ]  # fmt: skip


def available() -> str | None:
    """Why the C servo cannot run here (None: it can)."""
    from bilateral_il.sim import fastloop

    try:
        lib = fastloop.library()
        fastloop.check_layout(lib, "RtShared", RtShared)
    except OSError as exc:
        return str(exc)
    return None


def bind_rt(lib: ctypes.CDLL) -> ctypes.CDLL:
    """Declare the real-time thread's and the handoff's C functions (servo_rt.c) on ``lib``."""
    ptr = [ctypes.POINTER(RtShared)]
    lib.rt_init.argtypes = lib.rt_start.argtypes = lib.rt_join.argtypes = lib.rt_free.argtypes = ptr
    lib.rt_start_teleop.argtypes = ptr
    lib.rt_wait.argtypes = [ctypes.POINTER(RtShared), ctypes.c_double]
    lib.rt_now_ns.restype = ctypes.c_int64
    return lib


def drive(lib, sh: RtShared, start, steps: int, side: threading.Thread | None = None) -> str:
    """Start the C thread (``start``: ``rt_start`` or ``rt_start_teleop``) and the policy
    ``side``, wait for ``steps`` ticks, then join both and free the handoff; returns how it
    ended ("completed", or "SIGINT"/"SIGTERM": a signal ends the ticks early)."""
    ended_by = "completed"
    old = {}

    def on_signal(signum, frame) -> None:
        nonlocal ended_by
        ended_by = signal.Signals(signum).name
        sh.stop = 1

    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, on_signal)
    started = False
    try:
        if start(ctypes.byref(sh)) != 0:
            raise OSError("could not start the servo thread")
        started = True
        if side is not None:
            side.start()
        while sh.tick < steps and not sh.stop:
            time.sleep(0.02)
    finally:
        if started:
            sh.stop = 1 if sh.tick < steps else sh.stop  # an exception here: end the ticks too
            lib.rt_join(ctypes.byref(sh))
        if side is not None:
            side.done = True
            if side.is_alive():
                side.join(2.0)
        if side is None or not side.is_alive():  # else it may still wait on the semaphore: leave it
            lib.rt_free(ctypes.byref(sh))
        for sig, handler in old.items():
            signal.signal(sig, handler)
    return ended_by


def servo_teleop(settings, schedule, seed: int, duration_s: float, watchdog=None, hold_ticks: int = 200):
    """4ch teleoperation on sim-realtime with the tick in C: the batch loop's own tick
    (``fl_tick``: encoders, estimator, 4ch law, the virtual operator, world step, recording)
    on a C thread once per millisecond of the wall clock, with the Python session's
    ``watchdog`` (a WatchdogConfig; default: the controller's torque limits) on master and
    slave: a stop holds the damped torque for ``hold_ticks``, then ends the run. Returns
    ``(SessionResult, fastloop.TeleopJob)`` (the job holds the operator's draw and the
    contact time), or None where the compiled loop cannot run these settings (the caller
    runs the Python session). The record is the batch loop's for the same seed (up to a
    watchdog stop, which the batch loop has not)."""
    from bilateral_il.sim import fastloop

    if fastloop.unsupported_reason(settings, [schedule]) is not None or available() is not None:
        return None
    from bilateral_il.execution.watchdog import WatchdogConfig

    steps = max(1, int(round(duration_s / CONTROL_PERIOD_S)))
    wd = watchdog or WatchdogConfig(torque_limit_nm=settings.controller.torque_limit_nm)
    lib, sh, tj, start_ns = prepare_teleop(settings, schedule, seed, steps, wd, hold_ticks)
    ended_by = drive(lib, sh, lib.rt_start_teleop, steps)
    return teleop_result(sh, tj, start_ns, wd, ended_by), tj


def prepare_teleop(settings, schedule, seed: int, steps: int, wd, hold_ticks: int):
    """``(lib, sh, tj, start_ns)`` for ``lib.rt_start_teleop(byref(sh))``: the compiled library,
    the handoff struct, the filled ``fastloop.TeleopJob`` of one env (``steps`` ticks, watchdog
    ``wd`` with its damped hold) and the tick start times it fills (keep all four alive)."""
    from bilateral_il.sim import fastloop

    tj = fastloop.TeleopJob([schedule], [seed], settings, steps, wd, hold_ticks)
    lib = bind_rt(fastloop.library())
    start_ns = np.zeros(steps, dtype=np.int64)
    sh = RtShared()
    sh.period, sh.nticks = 1, steps
    sh.start_ns = start_ns.ctypes.data_as(_I64P)
    sh.job = ctypes.addressof(tj.job)
    return lib, sh, tj, start_ns


def teleop_result(sh: RtShared, tj, start_ns: np.ndarray, wd, ended_by: str) -> SessionResult:
    """The :class:`SessionResult` of a sim-realtime teleoperation thread that has ended: the
    record up to its last tick, the timing, the watchdog's stop (``wd``: its WatchdogConfig)."""
    from bilateral_il.sim import fastloop

    steps = len(start_ns)
    n = int(sh.tick)
    record = {c: v[:n] for c, v in fastloop.records_from_c(tj.out)[0].items()}
    timer = TickTimer(steps)
    timer.start_ns[:n], timer.n = start_ns[:n], n
    rt = timer.stats()
    rt.update(scheduling="SCHED_FIFO 50" if sh.fifo else "SCHED_OTHER", servo="C")
    roles = zip(("master", "slave"), tj.wd_states, strict=True)
    reason = next((f"{role}: {stop_text(w.reason, wd, w.reason_joint, w.reason_value)}"
                   for role, w in roles if w.stopped), "")  # fmt: skip
    stops = [int(w.stop_step) for w in tj.wd_states if w.stop_step >= 0]
    if ended_by == "completed" and reason:
        ended_by = "watchdog"
    return SessionResult(record, ended_by, reason or ("" if ended_by == "completed" else ended_by),
                         min(stops) * CONTROL_PERIOD_S if stops else None, n, rt, timer.periods_us(),
                         {"latencies_s": []})  # fmt: skip


class PolicySide(threading.Thread):
    """The policy thread: waits for a request, runs the kernel, publishes the command.

    ``kernel`` is the run's :class:`PolicyKernel`, or a function that makes it from the start
    pose ``(1, 3)``, called at the first request (on a Touch the start pose is known only
    once priming has read it: the first request's S_res is that pose at rest).
    """

    def __init__(self, lib, sh: RtShared, kernel) -> None:
        super().__init__(name="policy", daemon=True)
        self.lib, self.sh, self.kernel = lib, sh, kernel
        self.answers: dict[int, tuple[np.ndarray | None, np.ndarray]] = {}  # k0 -> (Ŝ, M̂)
        self.latencies_s: list[float] = []
        self.error = ""
        self.done = False
        self.scheduling = "SCHED_OTHER"

    def _request(self) -> tuple[int, np.ndarray] | None:
        sh = self.sh
        for _ in range(100):
            a = sh.req_seq
            if a & 1:
                continue
            k, s_res = int(sh.req_k), np.array(sh.s_res[:], dtype=float)
            if sh.req_seq == a:
                return (k, s_res) if a else None
        return None

    def run(self) -> None:
        from bilateral_il.runtime.clocks import request_fifo

        # below the tick's SCHED_FIFO 50, above everything else (as the Python session's worker)
        self.scheduling = request_fifo(40) or "SCHED_OTHER"
        torch = sys.modules.get("torch")  # one intra-op thread: the tick needs the other core
        if torch is not None:  # (never import it here: that takes seconds, the run is on)
            torch.set_num_threads(1)
        sh, kernel, lib = self.sh, self.kernel, self.lib
        period = sh.period
        last = -1
        start = np.ctypeslib.as_array(sh.start_ns, shape=(sh.nticks,))
        while not self.done and not self.error:
            lib.rt_wait(ctypes.byref(sh), ctypes.c_double(0.05))
            req = self._request()
            if req is None or req[0] == last:
                continue
            k0, s_res = req
            if not isinstance(kernel, PolicyKernel):
                kernel = self.kernel = kernel(s_res[None, :3])
            if last >= 0 and k0 != last + period:  # requests went unanswered: Ŝ is for another instant
                kernel.forget_correction()
            last = k0
            s_seen = s_res[None]
            s_hat, m_hat, error = kernel.call(s_seen)
            if error:
                self.error = error
                sh.policy_failed = 1
                return
            pred = kernel.update(s_hat, m_hat, s_seen)
            sh.ans_seq += 1  # odd: being written
            sh.ans_k = k0
            sh.x_next[:] = kernel.x_next[0].tolist()
            sh.pred[: pred.shape[1]] = pred[0].tolist()
            sh.ans_seq += 1
            self.latencies_s.append((int(self.lib.rt_now_ns()) - int(start[k0])) * 1e-9)
            self.answers[k0] = (s_hat, m_hat)


def servo_run(policy, settings, schedule, seed: int, duration_s: float | None = None):
    """One autonomous run on sim-realtime with the servo tick in C; ``(RunResult, SessionResult)``.

    The session's ``realtime`` is the timing block of summary.json (periods, deadline
    misses, policy latency, policy misses and late predictions). SIGINT/SIGTERM end the
    run early (the slave is left in the damped hold; the record is cut there).
    """
    from bilateral_il.execution.runner import RUN_COLUMNS, RunResult, start_theta
    from bilateral_il.sim.fastrun import CompiledSlaves

    why = available()
    if why:
        raise UserError(f"the C servo tick cannot run here: {why}")
    s = settings
    duration_s = s.duration_s if duration_s is None else duration_s
    steps = max(1, int(round(duration_s / CONTROL_PERIOD_S)))
    period = policy_period_steps(policy)
    s.check_period(period)
    if s.policy_latency_ms < 1:
        raise UserError("real time needs a policy latency of at least 1 ms (--policy-latency-ms)")
    if s.link.delay_steps:
        raise UserError("the real-time runtime has no simulated policy-slave link delay; use --device sim")
    theta0 = start_theta([schedule], [seed], s.start, s.task)
    policy.reset(1)
    kernel = PolicyKernel(policy, s, theta0)
    slaves = CompiledSlaves(s, [schedule], [seed], theta0, steps, kernel.lpf_per_ms, 1, period)
    lib = bind_rt(slaves._lib)
    start_ns = np.zeros(steps, dtype=np.int64)
    taken = np.full(steps // period + 1, -1, dtype=np.int64)
    sh = RtShared()
    sh.req_k = sh.ans_k = -1  # no request, no answer yet (0 would be an answer to request 0)
    sh.period, sh.delta, sh.nticks = period, s.policy_latency_ms, steps
    sh.npred = 9 if policy.kind == "s2m" else 18
    sh.start_ns, sh.taken_tick = start_ns.ctypes.data_as(_I64P), taken.ctypes.data_as(_I64P)
    sh.job = ctypes.addressof(slaves.job)  # the tick reads its constants and writes the record
    side = PolicySide(lib, sh, kernel)
    try:
        ended_by = drive(lib, sh, lib.rt_start, steps, side)
    finally:
        slaves.close()
    n = int(sh.tick)
    rec = allocate(RUN_COLUMNS, steps, batch_size=1)
    out = slaves.out
    names = {"observation.state": "obs", "command.state": "cmd_rec", "control.tau_ref_s": "ref",
             "control.tau_motor_s": "mot", "control.tau_dis_s": "dis", "truth.theta_s": "th",
             "truth.tau_paper_s": "paper", "truth.contact_force_n": "contact", "truth.pen_tip_m": "pen_tip",
             "truth.paper_height_m": "height"}  # fmt: skip
    for col, key in names.items():
        rec[col] = out[key]
    taken_answers = {k0: v for k0, v in side.answers.items() if taken[k0 // period] >= 0}  # (not the missed)
    fill_predictions(rec, taken_answers, period, steps)
    rec = {c: v[0, :n] for c, v in rec.items()}
    env = slaves.envs[0]
    if side.error:
        reason = f"policy raised {side.error}"
    else:
        code, joint, value = slaves.stop_code(0)
        reason = stop_text(code, s.watchdog, joint, value)
    if reason and ended_by == "completed":
        ended_by = "policy failure" if side.error else "watchdog"
    stop_s = float(env.stop_step * CONTROL_PERIOD_S) if env.stop_step >= 0 else None
    meta = {"device": "sim-realtime", **run_meta(s, schedule, seed, policy.kind, period, reason, stop_s,
                                                 duration_s=duration_s)}  # fmt: skip
    timer = TickTimer(steps)
    timer.start_ns[:n], timer.n = start_ns[:n], n
    rt = timer.stats(side.latencies_s)
    rt.update(policy_requests=int(sh.requests), policy_misses=int(sh.policy_misses),
              late_predictions=int(sh.late), scheduling="SCHED_FIFO 50" if sh.fifo else "SCHED_OTHER",
              policy_scheduling=side.scheduling,
              servo="C", ended_by=ended_by, policy_latency_ms=s.policy_latency_ms)  # fmt: skip
    meta.update(ended_by=ended_by, servo="C", policy_requests=rt["policy_requests"],
                policy_misses=rt["policy_misses"], late_predictions=rt["late_predictions"])  # fmt: skip
    session = SessionResult(rec, ended_by, reason, stop_s, n, rt, timer.periods_us(),
                            {"latencies_s": list(side.latencies_s)})  # fmt: skip
    return RunResult(rec, meta, reason), session


def fill_predictions(rec: dict, answers: dict, period: int, steps: int) -> None:
    """Ŝ/M̂ recorded as the batch runners do: each from the frame it is for (k0 + P − 1) on."""
    held: tuple | None = None
    for k0 in range(0, steps, period):
        end = min(k0 + period, steps)
        if held is not None:
            for name, h in zip(("prediction.slave", "prediction.master"), held, strict=True):
                if h is not None:
                    rec[name][:, k0:end] = h[:, None]
        if k0 in answers and k0 + period - 1 < steps:
            held = answers[k0]
            for name, h in zip(("prediction.slave", "prediction.master"), held, strict=True):
                if h is not None:
                    rec[name][:, k0 + period - 1] = h
