"""One real-time session with the tick in Python: checks before start, priming, ramp-in, the run,
and a safe end (``tick="python"``; the C servo shim, runtime/hdservo.py, keeps the same order).

Order of events (every way out ends in :meth:`Session._shutdown`, motors off):

1. connect every device (UserError, exit 2, when one is not found);
2. start the clock with force output off; for ``prime_ticks`` ticks read the angles,
   reset the estimators to them, and check that every device is calibrated and at rest
   (UserError with one line when not);
3. enable force output and ramp the torque scale from 0 to 1 over ``ramp_s``;
4. run ``duration_s`` of control ticks; a watchdog stop (including a policy failure)
   holds the damped torque for ``hold_s``, then ends the run;
5. on the last tick, zero torque and force off inside the servo loop; then, from the main
   thread, stop the scheduler, force off again and release the devices. Ctrl-C, SIGTERM
   and exceptions take the same path.
"""

from __future__ import annotations

import gc
import signal
import sys
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from bilateral_il.devices import hdapi
from bilateral_il.errors import UserError
from bilateral_il.runtime.timing import TickTimer
from bilateral_il.signals import CONTROL_PERIOD_S


@dataclass
class SessionSettings:
    """Timing and safety of a real-time session."""

    duration_s: float = 13.0
    prime_ticks: int = 100
    """Ticks with force off before start: estimators settle, the at-rest check reads them."""
    rest_tolerance_rad: float = 0.01
    """Largest joint motion during priming that still counts as at rest (rad)."""
    ramp_s: float = 0.5
    """Ramp-in of the torque scale from 0 to 1 after force output is enabled (s)."""
    hold_s: float = 0.2
    """Damped hold after a watchdog stop, before the motors go off (s)."""
    switch_interval_s: float = 2e-4
    """Python's thread switch interval while running (default 5 ms would starve the loop)."""
    stall_s: float = 0.25
    """No tick for this long (after the first) means the servo loop stopped answering: the
    main thread switches force off on every device and ends the session ("servo stalled")."""


@dataclass
class SessionResult:
    """What a session produced: the record up to its end, why it ended, timing."""

    record: dict[str, np.ndarray]
    ended_by: str
    """"completed", "watchdog", "policy failure", "SIGINT", "SIGTERM" or "exception"."""
    stop_reason: str
    stop_time_s: float | None
    ticks: int
    realtime: dict
    periods_us: np.ndarray
    extra: dict = field(default_factory=dict)


def rest_problem(motion_rad: float) -> str:
    """The at-rest check's refusal: a device moved ``motion_rad`` while priming."""
    return f"a device moved {motion_rad:.3f} rad while priming; hold both still (at rest) and start again"


class Session:
    """Runs ``step`` on ``plant`` at 1 kHz (see the module docstring)."""

    def __init__(self, plant, step, settings: SessionSettings, worker=None) -> None:
        self.plant = plant
        self.step = step
        self.s = settings
        self.worker = worker
        self.steps = max(1, int(round(settings.duration_s / CONTROL_PERIOD_S)))
        self.hold_ticks = max(1, int(round(settings.hold_s / CONTROL_PERIOD_S)))
        self.ramp_ticks = max(0, int(round(settings.ramp_s / CONTROL_PERIOD_S)))
        self.timer = None
        self.stop_request = ""
        self.scheduling = ""
        self.problem = ""
        self.device_error = ""
        self.j = 0  # controlled ticks done
        self.stop_at: int | None = None
        self._theta0: np.ndarray | None = None
        self._motion = 0.0

    # -- the 1 kHz tick ------------------------------------------------------------------
    def tick(self) -> bool:
        k = self.timer.mark()
        plant = self.plant
        if self.stop_request:
            return self._last_tick()
        theta = plant.read()
        if k < self.s.prime_ticks:
            plant.idle()
            if k == 0:
                self._theta0 = theta.copy()
            self._motion = max(self._motion, float(np.max(np.abs(theta - self._theta0))))
            if k == self.s.prime_ticks - 1:
                return self._go(theta)
            return True
        j = self.j
        if j >= self.steps or (self.stop_at is not None and j >= self.stop_at):
            return self._last_tick()
        plant.set_force_scale(1.0 if self.ramp_ticks == 0 else min(1.0, (j + 1) / self.ramp_ticks))
        tau = self.step.compute(j, theta)
        plant.record_truth(j)
        applied = plant.write(tau)
        self.step.commit(j, applied)
        self.j = j + 1
        if self.stop_at is None and self.step.stop_reason:
            self.stop_at = self.j + self.hold_ticks
        return True

    def _go(self, theta: np.ndarray) -> bool:
        problems = self.plant.calibration_problems()
        if self._motion > self.s.rest_tolerance_rad:
            problems.append(rest_problem(self._motion))
        if problems:
            self.problem = problems[0]
            return self._last_tick()
        self.step.reset(theta)  # the latest reading: no velocity kick at the first step
        self.plant.enable_force()  # only now that the controller is primed
        return True

    def _last_tick(self) -> bool:
        self.plant.idle()
        self.plant.force_off()
        return False

    # -- the main thread -------------------------------------------------------------------
    def run(self) -> SessionResult:
        ended_by = "completed"
        old_term = old_int = old_interval = None
        in_main = threading.current_thread() is threading.main_thread()
        loop = None
        frozen = False
        try:
            if in_main:
                old_term = signal.signal(signal.SIGTERM, self._on_sigterm)
                # A process started with SIGINT ignored (a script's background job) would not
                # see Ctrl-C: a run on the devices takes it all the same, as the C ticks do.
                if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
                    old_int = signal.signal(signal.SIGINT, signal.default_int_handler)
            old_interval = sys.getswitchinterval()
            sys.setswitchinterval(self.s.switch_interval_s)
            self.plant.connect()
            # A full collection holds the GIL for as long as it scans (0.36 s over a heap of a
            # million objects), and the tick and the stall watchdog both need the GIL: freeze
            # what exists now, so that a collection during the session scans only what it made.
            gc.collect()
            gc.freeze()
            frozen = True
            loop = self.plant.make_loop()
            self.timer = TickTimer(self.s.prime_ticks + self.steps + 16, CONTROL_PERIOD_S,
                                   absolute=loop.absolute_schedule)  # fmt: skip
            if self.worker is not None:
                self.worker.start()
            loop.start(self.tick)
            try:
                last_n, last_t = -1, time.monotonic()
                while not loop.done.wait(0.1):  # rare wakes: each one takes the GIL
                    n, now = self.timer.n, time.monotonic()
                    if n != last_n:
                        last_n, last_t = n, now
                    elif now - last_t > (self.s.stall_s if n else 2.0):  # the first tick may take a while
                        self.stop_request = ended_by = "servo stalled"
                        break
            except KeyboardInterrupt:
                self.stop_request = ended_by = "SIGINT"
                loop.done.wait(1.0)
            if self.stop_request == "SIGTERM":
                ended_by = "SIGTERM"
            if isinstance(loop.exception, hdapi.HDError):  # a device stopped answering: a clean end
                ended_by, self.device_error = "device error", str(loop.exception)
            elif loop.exception is not None:
                raise loop.exception
        except BaseException:
            ended_by = "exception"
            raise
        finally:
            self.stop_request = self.stop_request or "ended"
            self._shutdown(loop)
            if frozen:
                gc.unfreeze()
            if old_interval is not None:
                sys.setswitchinterval(old_interval)
            if in_main and old_term is not None:
                signal.signal(signal.SIGTERM, old_term)
            if in_main and old_int is not None:
                signal.signal(signal.SIGINT, old_int)
        if self.problem:
            raise UserError(self.problem)
        reason = self.step.stop_reason or self.device_error
        if ended_by == "completed" and reason:
            ended_by = "policy failure" if reason.startswith("policy raised") else "watchdog"
        return self._result(ended_by, reason)

    def _on_sigterm(self, signum, frame) -> None:
        self.stop_request = "SIGTERM"

    def _shutdown(self, loop) -> None:
        if loop is not None:
            self.scheduling = loop.scheduling
            loop.done.wait(0.5)  # the last tick switches force off in the loop itself
            loop.stop()
        try:
            self.plant.force_off()
        finally:
            self.plant.disconnect()
            if self.worker is not None:
                self.worker.stop()

    def _result(self, ended_by: str, reason: str) -> SessionResult:
        n = self.j
        record = {c: v[:n] for c, v in self.step.record.items()}
        if self.plant.has_truth:
            record.update({c: v[:n] for c, v in self.plant.truth.items()})
        wd = self.step.watchdog
        stopped = [int(k) for k in wd.stop_step if k >= 0]
        stop_time = min(stopped) * CONTROL_PERIOD_S if stopped else None
        latencies = self.worker.latencies_s if self.worker is not None else []
        realtime = self.timer.stats(latencies)
        realtime["scheduling"] = self.scheduling
        if self.worker is not None:
            realtime["policy_scheduling"] = self.worker.scheduling
        return SessionResult(
            record=record, ended_by=ended_by,
            stop_reason=reason or ("" if ended_by == "completed" else ended_by),
            stop_time_s=stop_time, ticks=n, realtime=realtime,
            periods_us=self.timer.periods_us(), extra={"latencies_s": list(latencies)},
        )  # fmt: skip
