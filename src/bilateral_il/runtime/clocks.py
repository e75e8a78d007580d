"""What calls the 1 kHz step: OpenHaptics' servo loop, or a thread paced by the wall clock.

Both call ``tick() -> bool`` once per period until it returns False (or raises), then set
:attr:`done`. Neither ever waits for the policy; the main thread only waits on
:attr:`done`, so it stays free for Ctrl-C and SIGTERM.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable, Sequence

from bilateral_il.devices import hdapi
from bilateral_il.devices.touch import TouchDevice

Tick = Callable[[], bool]


def request_fifo(priority: int) -> str | None:
    """Ask for SCHED_FIFO ``priority`` for the calling thread; its label, or None if refused."""
    if priority > 0 and hasattr(os, "sched_setscheduler"):
        try:  # pid 0: this thread
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            return f"SCHED_FIFO {priority}"
        except OSError:
            return None
    return None


class PacedLoop:
    """A thread that calls ``tick`` at ``t0 + k·period_s`` (absolute schedule, no drift).

    A late tick is not skipped: the simulator must step every period of its own time, so
    the loop catches up and the timer counts the late ticks as deadline misses.
    """

    absolute_schedule = True

    def __init__(self, period_s: float = 0.001, fifo_priority: int = 50) -> None:
        self.period_s = period_s
        self.fifo_priority = fifo_priority
        """SCHED_FIFO priority asked for the loop thread (0: don't ask). Granted only where
        the process may (root or CAP_SYS_NICE / rtprio limits); else the thread stays
        SCHED_OTHER and :attr:`scheduling` says so. OpenHaptics' own servo thread does the same."""
        self.scheduling = "SCHED_OTHER"
        self.done = threading.Event()
        self.exception: BaseException | None = None
        self._thread: threading.Thread | None = None

    def start(self, tick: Tick) -> None:
        self._thread = threading.Thread(target=self._run, args=(tick,), name="control-1kHz", daemon=True)
        self._thread.start()

    def _run(self, tick: Tick) -> None:
        self.scheduling = request_fifo(self.fifo_priority) or self.scheduling
        t0 = time.perf_counter()
        k = 0
        try:
            while True:
                wait = t0 + k * self.period_s - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
                if not tick():
                    break
                k += 1
        except BaseException as exc:  # re-raised by the main thread after the motors are off
            self.exception = exc
        finally:
            self.done.set()

    def stop(self, timeout_s: float = 2.0) -> None:
        if self._thread is not None and self._thread.is_alive():
            self._thread.join(timeout_s)


class ServoLoop:
    """``tick`` inside OpenHaptics' servo loop (the HD scheduler thread, ~1 kHz).

    The callback is scheduled with ``hdScheduleAsynchronous`` at
    ``HD_MAX_SCHEDULER_PRIORITY``; each call opens a frame on every device
    (``hdBeginFrame``), runs ``tick`` (which reads angles and sets joint torques), and
    closes the frames (``hdEndFrame``), which is when the HD API sends the torques.
    An exception in ``tick`` zeroes every motor, switches force output off and ends the
    callback (``HD_CALLBACK_DONE``); the main thread re-raises it.
    """

    absolute_schedule = False
    scheduling = "HD servo thread (HD_MAX_SCHEDULER_PRIORITY)"

    def __init__(self, lib: hdapi.HDLibrary, devices: Sequence[TouchDevice]) -> None:
        self.lib = lib
        self.devices = list(devices)
        self.done = threading.Event()
        self.exception: BaseException | None = None
        self._handle: int | None = None
        self._running = False
        self._callback = hdapi.HDSchedulerCallback(self._servo)  # kept alive while scheduled

    def start(self, tick: Tick) -> None:
        self._tick = tick
        self._handle = self.lib.hdScheduleAsynchronous(self._callback, None, hdapi.HD_MAX_SCHEDULER_PRIORITY)
        self.lib.check("hdScheduleAsynchronous")
        self.lib.hdStartScheduler()
        self._running = True
        self.lib.check("hdStartScheduler")

    def _servo(self, _user_data: int | None) -> int:
        if self.done.is_set():
            return hdapi.HD_CALLBACK_DONE
        opened = []
        try:
            for d in self.devices:
                d.begin_frame()
                opened.append(d)
            go = self._tick()
            for d in self.devices:
                d.end_frame()
            opened.clear()
            err = self.lib.error()  # any HD call of this tick that failed: a device stopped answering
            if err is not None:
                raise hdapi.HDError("servo tick", err.errorCode, err.internalErrorCode)
            if go:
                return hdapi.HD_CALLBACK_CONTINUE
        except BaseException as exc:
            self.exception = exc
            for d in self.devices:  # motors off before anything else
                try:
                    if d not in opened:
                        d.begin_frame()
                    d.send_zero()
                    d.end_frame()
                    d.disable_force()
                except BaseException:  # noqa: S110 (keep switching the others off)
                    pass
        self.done.set()
        return hdapi.HD_CALLBACK_DONE

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop the scheduler and unschedule the callback (``hdStopScheduler``, ``hdUnschedule``)."""
        if self._running:
            self.lib.hdStopScheduler()
            self._running = False
        if self._handle is not None:
            self.lib.hdUnschedule(self._handle)
            self._handle = None
        self.done.set()
