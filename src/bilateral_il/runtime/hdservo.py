"""Real Touch devices with the 1 kHz tick in C: the HD servo shim (sim/servo_hd.c, issue 19).

The shim's callback is registered with ``hdScheduleAsynchronous`` by C itself, and does the
whole session tick that :class:`~bilateral_il.runtime.session.Session` does in Python
(priming with force off, the at-rest and calibration checks, force on, the ramp-in, the
control law of sim/servo_law.h, the watchdog's damped hold, the torque map and the limits,
zero torque and force off at the end, an HD error: everything off). Python only opens the
devices (:class:`~bilateral_il.runtime.plants.TouchPlant`), fills the shim's struct, starts
it, waits (switching force off itself when the ticks stop: a stalled servo loop), and reads
the preallocated record. On an autonomous run the policy runs beside it in a Python thread
(:class:`~bilateral_il.runtime.servo.PolicySide`, the handoff of sim-realtime's C tick).
"""

from __future__ import annotations

import ctypes
import signal
import threading
import time
from enum import IntEnum

import numpy as np

from bilateral_il.devices import hdapi, touch
from bilateral_il.errors import UserError
from bilateral_il.execution.watchdog import stop_text
from bilateral_il.runtime.servo import PolicySide, RtShared, bind_rt, fill_predictions
from bilateral_il.runtime.session import SessionResult, SessionSettings, rest_problem
from bilateral_il.runtime.timing import TickTimer
from bilateral_il.signals import CONTROL_PERIOD_S, allocate
from bilateral_il.sim import fastloop

_D = ctypes.POINTER(ctypes.c_double)
_I64P = ctypes.POINTER(ctypes.c_int64)
_M33 = (ctypes.c_double * 3) * 3
_R23 = (ctypes.c_double * 3) * 2
SCHEDULING = "HD servo thread (HD_MAX_SCHEDULER_PRIORITY), tick in C"


class HsStatus(IntEnum):
    """How the shim's session ended (``HS_*`` in servo_hd.h, checked by name at load)."""

    RUNNING = 0
    COMPLETED = 1
    STOPPED = 2
    UNCALIBRATED = 3
    MOVING = 4
    DEVICE_ERROR = 5


class Handoff(ctypes.Structure):
    """Mirror of ``Handoff`` in servo_handoff.h (the tick's side of the policy handoff)."""

    _fields_ = [("xp", ctypes.c_double * 9), ("xn", ctypes.c_double * 9), ("pred", ctypes.c_double * 18),
                ("k0", ctypes.c_int64), ("pending", ctypes.c_int)]  # fmt: skip


class HdServo(ctypes.Structure):
    """Mirror of ``HdServo`` in servo_hd.h (checked field by field at load)."""

    _fields_ = [("lib", ctypes.c_void_p)] + [
        (n, ctypes.c_void_p)
        for n in ("hdBeginFrame", "hdEndFrame", "hdMakeCurrentDevice", "hdEnable", "hdDisable",
                  "hdGetDoublev", "hdSetDoublev", "hdGetError", "hdCheckCalibration",
                  "hdScheduleAsynchronous", "hdUnschedule", "hdStartScheduler",
                  "hdStopScheduler")  # fmt: skip
    ] + [
        ("ndev", ctypes.c_int32), ("follow", ctypes.c_int32), ("handle", ctypes.c_uint * 2),
        ("law", fastloop.Law), ("wd", fastloop.WdConfig),
        ("linear", ctypes.c_int32), ("lpf_per_ms", ctypes.c_int32), ("lpf_k", ctypes.c_double),
        ("joint_map", _M33), ("torque_map", _M33), ("torque_back", _M33),
        ("torque_limit", ctypes.c_double * 3), ("device_limit_mnm", ctypes.c_double),
        ("prime_ticks", ctypes.c_int64), ("ramp_ticks", ctypes.c_int64), ("hold_ticks", ctypes.c_int64),
        ("steps", ctypes.c_int64), ("nstart", ctypes.c_int64), ("rest_tol", ctypes.c_double),
        ("sh", ctypes.POINTER(RtShared)),
        ("obs", _D), ("act", _D), ("cmd_rec", _D), ("ref", _D), ("mot", _D), ("dis", _D), ("start_ns", _I64P),
        ("stop_request", ctypes.c_int32), ("done", ctypes.c_int32), ("status", ctypes.c_int32),
        ("problem_dev", ctypes.c_int32), ("err_code", ctypes.c_uint32), ("err_internal", ctypes.c_int32),
        ("calib", ctypes.c_uint32 * 2), ("k", ctypes.c_int64), ("j", ctypes.c_int64),
        ("stop_at", ctypes.c_int64),
        ("sched", ctypes.c_ulong), ("motion", ctypes.c_double), ("theta0", _R23),
        ("theta", _R23), ("omega", _R23), ("tau_res", _R23), ("theta_prev", _R23), ("lpf_y", _R23),
        ("applied", _R23), ("cmd", ctypes.c_double * 9), ("wds", fastloop.WdState * 2), ("ho", Handoff),
    ]  # fmt: skip


def library() -> ctypes.CDLL:
    """The compiled loop with the shim's layouts and status names checked; raises OSError."""
    lib = fastloop.library()
    for name, mirror in (("HdServo", HdServo), ("Handoff", Handoff), ("RtShared", RtShared)):
        fastloop.check_layout(lib, name, mirror)
    lib.hs_status_name.argtypes = [ctypes.c_int]
    lib.hs_status_name.restype = ctypes.c_char_p
    names = []
    while (n := lib.hs_status_name(len(names))) is not None:
        names.append(n.decode())
    if names != [c.name for c in HsStatus]:
        mine = [c.name for c in HsStatus]
        raise OSError(f"session status codes differ: servo_hd.c {names}, HsStatus {mine}")
    ptr = [ctypes.POINTER(HdServo)]
    lib.hs_open.argtypes = [ctypes.POINTER(HdServo), ctypes.c_char_p]
    lib.hs_start.argtypes = lib.hs_stop.argtypes = lib.hs_force_off.argtypes = lib.hs_close.argtypes = ptr
    lib.hs_start.restype = ctypes.c_uint
    bind_rt(lib)
    return lib


def available() -> str | None:
    """Why the C servo shim cannot run here (None: it can)."""
    try:
        library()
    except OSError as exc:
        return str(exc)
    return None


def _m33(dst, a: np.ndarray) -> None:
    for i in range(3):
        dst[i][:] = [float(v) for v in a[i]]


class HdRun:
    """One session of the shim on ``plant``'s devices (connected here, released at the end).

    Parameters
    ----------
    plant : TouchPlant with two names (teleop: master, slave) or one (autonomous: the slave).
    ctrl : the controller whose constants the C law takes (``FourChannelBilateral`` for two
        devices, ``CommandFollower`` for one), B = 1.
    watchdog : WatchdogConfig.
    session : SessionSettings (priming, ramp-in, hold, stall detection).
    follow : for one device, ``(run_settings, policy, period_steps)``: the policy beside the tick.
    """

    def __init__(self, plant, ctrl, watchdog, session: SessionSettings, follow=None) -> None:
        self.lib = library()
        self.plant, self.ctrl, self.wd_cfg, self.ss, self.follow = plant, ctrl, watchdog, session, follow
        self.steps = max(1, int(round(session.duration_s / CONTROL_PERIOD_S)))
        self.ndev = len(plant.names)
        if (self.ndev == 1) != (follow is not None):
            raise ValueError("the shim drives two devices (teleop) or one with a policy (autonomous)")
        self.ended_by = "completed"
        self.side: PolicySide | None = None

    @property
    def ticks(self) -> int:
        """Controlled ticks so far (0 before the devices are primed and force is on)."""
        s = getattr(self, "_s", None)
        return 0 if s is None else int(s.j)

    def request_stop(self) -> None:
        """From another thread: end the run (the last tick zeroes the torque, force off)."""
        s = getattr(self, "_s", None)
        if s is not None:
            s.stop_request = 1

    # -- setting up ----------------------------------------------------------------------
    def _fill(self) -> HdServo:
        s, ss, steps, r = HdServo(), self.ss, self.steps, self.ndev
        path = str(self.plant.lib.path).encode()
        rc = self.lib.hs_open(ctypes.byref(s), path)
        if rc:
            raise UserError(f"the C servo shim cannot use {self.plant.lib.path}: "
                            + ("dlopen failed" if rc < 0 else "an HD function is missing"))  # fmt: skip
        self._s = s
        s.ndev, s.follow = r, int(self.follow is not None)
        for i, d in enumerate(self.plant.devices):
            s.handle[i] = d.handle
        fastloop.fill_law(s.law, self.ctrl)
        fastloop.fill_watchdog(s.wd, self.wd_cfg, self.ctrl.limit)
        _m33(s.joint_map, touch.JOINT_MAP)
        _m33(s.torque_map, touch.TORQUE_MAP)
        _m33(s.torque_back, np.linalg.inv(touch.TORQUE_MAP))
        dev = self.plant.devices[0]
        s.torque_limit[:] = [float(v) for v in dev.torque_limit_nm]
        s.device_limit_mnm = float(dev.device_limit_mnm)
        s.prime_ticks = max(1, int(ss.prime_ticks))
        s.ramp_ticks = max(0, int(round(ss.ramp_s / CONTROL_PERIOD_S)))
        s.hold_ticks = max(1, int(round(ss.hold_s / CONTROL_PERIOD_S)))
        s.steps, s.rest_tol = steps, float(ss.rest_tolerance_rad)
        s.nstart = s.prime_ticks + steps + 16
        self.start_ns = np.zeros(s.nstart, dtype=np.int64)
        self.rec = {"obs": np.full((steps, 9), np.nan), "act": np.full((steps, 9), np.nan),
                    "cmd_rec": np.full((steps, 9), np.nan), "ref": np.full((steps, r, 3), np.nan),
                    "mot": np.full((steps, r, 3), np.nan), "dis": np.full((steps, r, 3), np.nan)}  # fmt: skip
        for name, a in self.rec.items():
            setattr(s, name, a.ctypes.data_as(_D))
        s.start_ns = self.start_ns.ctypes.data_as(_I64P)
        if self.follow is not None:
            self._fill_follow(s)
        return s

    def _fill_follow(self, s: HdServo) -> None:
        from bilateral_il.execution.kernel import PolicyKernel, lpf_mode

        settings, policy, period = self.follow
        s.linear = int(settings.command_hold == "linear")
        s.lpf_per_ms = lpf_mode(settings)
        s.lpf_k = float(settings.lpf_k)
        sh = self.sh = RtShared()
        sh.req_k = sh.ans_k = -1
        sh.period, sh.delta, sh.nticks = period, settings.policy_latency_ms, self.steps
        sh.npred = 9 if policy.kind == "s2m" else 18
        self.taken = np.full(self.steps // period + 1, -1, dtype=np.int64)
        # the handoff counts controlled ticks j; call k = prime + j started at start_ns[k]
        sh.start_ns = ctypes.cast(self.start_ns.ctypes.data + 8 * int(s.prime_ticks), _I64P)
        sh.taken_tick = self.taken.ctypes.data_as(_I64P)
        if self.lib.rt_init(ctypes.byref(sh)) != 0:
            raise OSError("could not make the policy handoff's semaphore")
        s.sh = ctypes.pointer(sh)
        policy.reset(1)
        self.side = PolicySide(self.lib, sh, lambda theta0: PolicyKernel(policy, settings, theta0))

    # -- running -------------------------------------------------------------------------
    def run(self) -> SessionResult:
        """Connect, run, and release the devices (motors off on every way out)."""
        old, started, in_main = {}, False, threading.current_thread() is threading.main_thread()
        s = None

        def on_signal(signum, frame) -> None:
            self.ended_by = signal.Signals(signum).name
            if s is not None:
                s.stop_request = 1

        try:
            if in_main:
                for sig in (signal.SIGINT, signal.SIGTERM):
                    old[sig] = signal.signal(sig, on_signal)
            self.plant.connect()  # UserError when a device is not found
            s = self._fill()
            if self.ended_by != "completed":  # a signal came while connecting
                s.stop_request = 1
            if self.side is not None:
                self.side.start()
            code = self.lib.hs_start(ctypes.byref(s))
            started = True
            if code:
                raise hdapi.HDError("hdScheduleAsynchronous", code, 0)
            self._wait(s)
        except BaseException:
            if self.ended_by == "completed":
                self.ended_by = "exception"
            raise
        finally:
            self._shutdown(s, started)
            for sig, handler in old.items():
                signal.signal(sig, handler)
        return self._result(s)

    def _wait(self, s: HdServo) -> None:
        last_k, last_t = -1, time.monotonic()
        while not s.done and not s.stop_request:
            time.sleep(0.02)
            k, now = int(s.k), time.monotonic()
            if k != last_k:
                last_k, last_t = k, now
            elif now - last_t > (self.ss.stall_s if k else 2.0):  # the first tick may take a while
                self.ended_by = "servo stalled"
                s.stop_request = 1
        deadline = time.monotonic() + 1.0  # the last tick switches force off in the loop itself
        while not s.done and time.monotonic() < deadline:
            time.sleep(0.005)

    def _shutdown(self, s: HdServo | None, started: bool) -> None:
        try:
            if s is not None:
                s.stop_request = 1
                if started:
                    deadline = time.monotonic() + 0.5
                    while not s.done and time.monotonic() < deadline:
                        time.sleep(0.005)
                    self.lib.hs_stop(ctypes.byref(s))
                if self.plant.devices:
                    self.lib.hs_force_off(ctypes.byref(s))
        finally:
            try:
                self.plant.force_off()
            finally:
                self.plant.disconnect()
                if self.side is not None:
                    self.side.done = True
                    if self.side.is_alive():
                        self.side.join(2.0)
                    if not self.side.is_alive():
                        self.lib.rt_free(ctypes.byref(self.sh))
                if s is not None:
                    self.lib.hs_close(ctypes.byref(s))

    # -- the outcome -----------------------------------------------------------------------
    def _problem(self, s: HdServo) -> str:
        if s.status == HsStatus.UNCALIBRATED:
            i = s.problem_dev
            return touch.calibration_problem(self.plant.names[i], int(s.calib[i]))
        if s.status == HsStatus.MOVING:
            return rest_problem(s.motion)
        return ""

    def _result(self, s: HdServo) -> SessionResult:
        problem = self._problem(s)
        if problem:
            raise UserError(problem)
        n, ended_by = int(s.j), self.ended_by
        device_error = ""
        if s.status == HsStatus.DEVICE_ERROR:
            ended_by = "device error"
            device_error = str(hdapi.HDError("servo tick", int(s.err_code), int(s.err_internal)))
        record = self._record(n)
        roles = ("master", "slave") if self.ndev == 2 else ("slave",)
        wds = s.wds[: self.ndev]
        reasons = [stop_text(w.reason, self.wd_cfg, w.reason_joint, w.reason_value) for w in wds]
        if self.side is not None and self.side.error:
            reason = f"policy raised {self.side.error}"
        elif self.ndev == 2:
            reason = next((f"{role}: {r}" for role, r in zip(roles, reasons, strict=True) if r), "")
        else:
            reason = reasons[0]
        reason = reason or device_error
        if ended_by == "completed" and reason:
            ended_by = "policy failure" if reason.startswith("policy raised") else "watchdog"
        stops = [int(w.stop_step) for w in wds if w.stop_step >= 0]
        timer = TickTimer(len(self.start_ns), CONTROL_PERIOD_S, absolute=False)
        timer.n = min(int(s.k), len(self.start_ns))
        timer.start_ns[:] = self.start_ns
        latencies = self.side.latencies_s if self.side is not None else []
        rt = timer.stats(latencies)
        rt.update(scheduling=SCHEDULING, servo="C")
        if self.side is not None:
            sh = self.sh
            rt.update(policy_scheduling=self.side.scheduling, policy_requests=int(sh.requests),
                      policy_misses=int(sh.policy_misses), late_predictions=int(sh.late),
                      policy_latency_ms=int(sh.delta))  # fmt: skip
        return SessionResult(
            record=record, ended_by=ended_by,
            stop_reason=reason or ("" if ended_by == "completed" else ended_by),
            stop_time_s=min(stops) * CONTROL_PERIOD_S if stops else None, ticks=n, realtime=rt,
            periods_us=timer.periods_us(),
            extra={"latencies_s": list(latencies), "start_theta": np.array(s.theta0)[: self.ndev]},
        )  # fmt: skip

    def _record(self, n: int) -> dict[str, np.ndarray]:
        r = self.rec
        if self.ndev == 2:
            from bilateral_il.runtime.steps import TELEOP_COLUMNS

            out = allocate(TELEOP_COLUMNS, n)
            out["action"], out["observation.state"] = r["act"][:n], r["obs"][:n]
            for i, role in enumerate(("m", "s")):
                out[f"control.tau_ref_{role}"] = r["ref"][:n, i]
                out[f"control.tau_motor_{role}"] = r["mot"][:n, i]
                out[f"control.tau_dis_{role}"] = r["dis"][:n, i]
            return out
        from bilateral_il.runtime.steps import RUN_COLUMNS

        period = self.follow[2]
        out = allocate(RUN_COLUMNS, self.steps, batch_size=1)
        out["observation.state"][0], out["command.state"][0] = r["obs"], r["cmd_rec"]
        out["control.tau_ref_s"][0], out["control.tau_motor_s"][0] = r["ref"][:, 0], r["mot"][:, 0]
        out["control.tau_dis_s"][0] = r["dis"][:, 0]
        taken = {k0: v for k0, v in self.side.answers.items() if self.taken[k0 // period] >= 0}
        fill_predictions(out, taken, period, self.steps)
        return {c: v[0, :n] for c, v in out.items()}
