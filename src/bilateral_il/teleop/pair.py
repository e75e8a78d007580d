"""A master/slave pair under 4ch bilateral control, ticking on its own while a slower loop reads it.

The LeRobot plugins (``lerobot_robot_touch``, ``lerobot_teleoperator_touch``; docs/lerobot.md)
are a thin layer over this: LeRobot's loop runs at the dataset's fps and reads the latest
state here, while the 1 kHz tick runs in C and never waits for it (DESIGN.md §10):

- ``sim-realtime``: the batch teleop loop's compiled tick (``fl_tick``: 4ch law, the virtual
  operator's hand on the master, world step, recording) on a C thread on absolute 1 ms
  deadlines (:mod:`bilateral_il.runtime.servo`), so the 1 kHz record of a session is the one
  ``bilateral-il teleop --device sim-realtime`` (and the batch ``teleop``) writes for the same
  seed, height and duration, bit for bit;
- ``touch``: two Touch devices with the HD servo shim (:mod:`bilateral_il.runtime.hdservo`),
  its safety sequence (priming with force off, calibration and at-rest checks, ramp-in, zero
  torque and force off at the end), run in a thread of its own.

A session ticks for at most ``duration_s`` (its records are preallocated); then the devices
are left with their motors off and :meth:`PairSession.latest` keeps returning the last state.
:meth:`PairSession.stop` ends the ticks (motors off) and, with ``record_dir``, writes the
1 kHz record, ``meta.json`` and ``summary.json`` (the 4ch figures) there, as ``teleop`` does.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from bilateral_il.errors import UserError
from bilateral_il.runtime.session import SessionResult
from bilateral_il.signals import CONTROL_PERIOD_S

PAIR_DEVICES = ("sim-realtime", "touch")


@dataclass(frozen=True)
class PairSettings:
    """What a pair session runs; the plugins' configs carry these fields."""

    device: str = "sim-realtime"
    """"sim-realtime" (the simulator paced by the wall clock) or "touch" (two Touch devices)."""
    duration_s: float = 60.0
    """Longest session (s): the 1 kHz records are preallocated for it; then motors off."""
    height_mm: str = "45"
    """sim-realtime: paper height (mm) or schedule, e.g. "45,31@6"."""
    seed: int = 0
    """sim-realtime: the virtual operator's draw and the sensor noise."""
    master: str | None = None
    """touch: the master device's name (Touch_Setup)."""
    slave: str | None = None
    """touch: the slave device's name."""
    libhd: str | None = None
    """touch: path of libHD.so (default: found by the dynamic linker, or $BILATERAL_IL_LIBHD)."""
    record_dir: str | None = None
    """Where :meth:`PairSession.stop` writes the session's 1 kHz record and summary (None: nowhere)."""

    def __post_init__(self) -> None:
        if self.device not in PAIR_DEVICES:
            raise UserError(f"device must be one of {', '.join(PAIR_DEVICES)}, got {self.device!r}")
        if not (isinstance(self.duration_s, int | float) and 0 < self.duration_s <= 3600):
            raise UserError(f"duration_s must be in (0, 3600] s, got {self.duration_s!r}")
        from bilateral_il.task import HeightSchedule

        HeightSchedule.parse(self.height_mm)  # a bad height or schedule: one line
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise UserError(f"seed must be an integer >= 0, got {self.seed!r}")
        if self.device == "touch" and (not self.master or not self.slave or self.master == self.slave):
            raise UserError("device touch needs two different device names: master=NAME slave=NAME")


class PairSession:
    """One running pair: start, read the latest state, stop (motors off on every way out)."""

    def __init__(self, settings: PairSettings) -> None:
        from bilateral_il.task import HeightSchedule

        self.settings = settings
        self.schedule = HeightSchedule.parse(settings.height_mm)
        self.steps = max(1, int(round(settings.duration_s / CONTROL_PERIOD_S)))
        self.result: SessionResult | None = None
        self.meta: dict = {}
        self._lock = threading.Lock()
        self._sim = None  # (lib, sh, tj, start_ns, wd) on sim-realtime
        self._hd = None  # (HdRun, thread, outcome) on touch
        self._started = False

    # -- running -----------------------------------------------------------------------------
    def start(self) -> None:
        """Start the 1 kHz tick (UserError, one line, when the devices cannot be used)."""
        if self._started:
            return
        from bilateral_il.teleop.loop import TeleopSettings

        s = self.settings
        teleop = TeleopSettings(duration_s=s.duration_s)
        if s.device == "sim-realtime":
            self._start_sim(teleop)
        else:
            self._start_touch(teleop)
        self._started = True
        atexit.register(self.stop)  # an interpreter that exits without disconnect: motors off

    def _start_sim(self, teleop) -> None:
        from bilateral_il.execution.watchdog import WatchdogConfig
        from bilateral_il.runtime import servo
        from bilateral_il.sim import fastloop

        why = fastloop.unsupported_reason(teleop, [self.schedule]) or servo.available()
        if why:
            raise UserError(f"the compiled teleop tick cannot run here: {why}")
        wd = WatchdogConfig(torque_limit_nm=teleop.controller.torque_limit_nm)
        from bilateral_il.runtime.session import SessionSettings

        hold = max(1, int(round(SessionSettings().hold_s / CONTROL_PERIOD_S)))  # as teleop sim-realtime's
        lib, sh, tj, start_ns = servo.prepare_teleop(
            teleop, self.schedule, self.settings.seed, self.steps, wd, hold
        )
        if lib.rt_start_teleop(ctypes.byref(sh)) != 0:
            raise OSError("could not start the servo thread")
        self._sim = (lib, sh, tj, start_ns, wd)
        self.meta = {"device": "sim-realtime", "paper_height_mm": self.schedule.initial_mm,
                     "height_schedule": self.schedule.label(), "seed": self.settings.seed,
                     "operator": tj.op.trials.episode(0), "sim": teleop.sim.to_dict(),
                     "controller": teleop.controller.to_dict(), "task": teleop.task.to_dict()}  # fmt: skip

    def _start_touch(self, teleop) -> None:
        from bilateral_il.control import FourChannelBilateral
        from bilateral_il.execution.watchdog import WatchdogConfig
        from bilateral_il.runtime.api import default_session, touch_controller, touch_plant
        from bilateral_il.runtime.hdservo import HdRun

        s = self.settings
        plant = touch_plant([s.master, s.slave], s.libhd)
        controller = touch_controller(teleop.controller)
        wd = WatchdogConfig(torque_limit_nm=controller.torque_limit_nm)
        hd = HdRun(plant, FourChannelBilateral(controller, 1), wd, default_session("touch", s.duration_s))
        outcome: dict = {}
        ready = threading.Event()

        def body() -> None:
            try:
                outcome["result"] = hd.run()
            except BaseException as exc:  # noqa: BLE001 (reported to the caller's thread)
                outcome["error"] = exc
            finally:
                ready.set()

        thread = threading.Thread(target=body, name="touch-servo", daemon=True)
        thread.start()
        # the devices open, prime (100 ms, force off) and pass their checks before force is on
        while not ready.is_set() and hd.ticks == 0:
            ready.wait(0.01)
        if "error" in outcome:
            raise outcome["error"]
        self._hd = (hd, thread, outcome)
        self.meta = {"device": "touch", "master": s.master, "slave": s.slave, "libhd": plant.lib.path,
                     "controller": controller.to_dict()}  # fmt: skip

    @property
    def ticks(self) -> int:
        """Controlled 1 kHz ticks so far."""
        if self._sim is not None:
            return int(self._sim[1].tick)
        return self._hd[0].ticks if self._hd is not None else 0

    def latest(self) -> dict[str, np.ndarray]:
        """The state of the latest tick: ``observation.state`` S ``(9,)``, ``action`` M ``(9,)``
        and ``control.tau_motor_m`` ``(3,)`` (the torque the operator feels), and ``tick``."""
        if not self._started:
            raise UserError("the pair is not running: connect both the robot and the teleoperator first")
        deadline = time.monotonic() + 1.0
        while self.ticks == 0 and self.result is None and time.monotonic() < deadline:
            time.sleep(0.001)  # the tick thread has just started
        k = self.ticks - 1
        if k < 0:
            raise RuntimeError("the 1 kHz tick did not start within 1 s")
        if self._sim is not None:
            out = self._sim[2].out
            return {"observation.state": out["obs"][0, k].copy(), "action": out["act_rec"][0, k].copy(),
                    "control.tau_motor_m": out["mot_m"][0, k].copy(), "tick": k + 1}  # fmt: skip
        rec = self._hd[0].rec
        return {"observation.state": rec["obs"][k].copy(), "action": rec["act"][k].copy(),
                "control.tau_motor_m": rec["mot"][k, 0].copy(), "tick": k + 1}  # fmt: skip

    @property
    def running(self) -> bool:
        """Whether the tick still runs (False once ``duration_s`` is reached or after a stop)."""
        if self._sim is not None:
            return not self._sim[1].stop and self.result is None
        if self._hd is not None:
            return self._hd[1].is_alive()
        return False

    def stop(self) -> SessionResult | None:
        """End the ticks with the motors off, keep the record; idempotent. With ``record_dir``,
        write ``record.npz``, ``meta.json`` and ``summary.json`` there."""
        with self._lock:
            if not self._started or self.result is not None:
                return self.result
            if self._sim is not None:
                from bilateral_il.runtime.servo import teleop_result

                lib, sh, tj, start_ns, wd = self._sim
                completed = int(sh.tick) >= self.steps
                sh.stop = 1
                lib.rt_join(ctypes.byref(sh))
                lib.rt_free(ctypes.byref(sh))
                self.result = teleop_result(sh, tj, start_ns, wd, "completed" if completed else "stopped")
            else:
                hd, thread, outcome = self._hd
                hd.request_stop()
                thread.join(5.0)
                if "error" in outcome:
                    raise outcome["error"]
                self.result = outcome.get("result")
                if (
                    self.result is not None
                    and self.result.ended_by == "completed"
                    and self.ticks < self.steps
                ):
                    self.result.ended_by = "stopped"
            atexit.unregister(self.stop)
        if self.settings.record_dir and self.result is not None:
            self._write(Path(self.settings.record_dir))
        return self.result

    def _write(self, out: Path) -> None:
        from bilateral_il.io import atomic_dir, write_json_atomic
        from bilateral_il.runtime.api import hardware_teleop_summary

        r = self.result
        if self.settings.device == "sim-realtime" and len(r.record["action"]):
            from bilateral_il.task import DrawingTask
            from bilateral_il.teleop.episode import summarize

            summary = summarize(r.record, DrawingTask())
        else:
            summary = hardware_teleop_summary(r.record)
        summary.update(device=self.settings.device, ticks=r.ticks, duration_s=r.ticks * CONTROL_PERIOD_S,
                       ended_by=r.ended_by, stop_reason=r.stop_reason, realtime=r.realtime)  # fmt: skip
        meta = dict(
            self.meta, ended_by=r.ended_by, stop_reason=r.stop_reason, duration_s=self.settings.duration_s
        )
        with atomic_dir(out, marker="teleop") as tmp:
            np.savez_compressed(tmp / "record.npz", **r.record)
            write_json_atomic(tmp / "meta.json", meta)
            write_json_atomic(tmp / "summary.json", summary)


#: The running sessions by pair name: the robot (slave) and the teleoperator (master) of one
#: pair are two LeRobot objects over one session.
_PAIRS: dict[str, dict] = {}


def attach(
    pair: str, role: str, device: str, settings: PairSettings | None = None, master: str | None = None
) -> PairSession | None:
    """Attach ``role`` ("robot" or "teleop") on ``device`` to the pair named ``pair``; the robot
    brings the settings, the teleoperator may name the ``master`` device. Returns the session
    once both are attached (it is then started), else None."""
    entry = _PAIRS.setdefault(pair, {"roles": {}, "settings": None, "session": None, "master": None})
    if role in entry["roles"]:
        raise UserError(f"pair {pair!r} already has a {role} connected")
    other = next(iter(entry["roles"].values()), device)
    if other != device:
        raise UserError(f"the robot and the teleoperator of pair {pair!r} name different devices: "
                        f"{other!r} and {device!r}; give both the same --*.device")  # fmt: skip
    entry["roles"][role] = device
    if settings is not None:
        entry["settings"] = settings
    if master:
        entry["master"] = master
    if len(entry["roles"]) == 2 and entry["session"] is None:
        s = entry["settings"]
        if entry["master"] and s.device == "touch":
            s = replace(s, master=entry["master"])
        session = PairSession(s)
        try:
            session.start()
        except BaseException:
            del entry["roles"][role]
            raise
        entry["session"] = session
    return entry["session"]


def session_of(pair: str) -> PairSession | None:
    """The running session of ``pair`` (None before both roles are attached)."""
    entry = _PAIRS.get(pair)
    return None if entry is None else entry["session"]


def detach(pair: str, role: str) -> None:
    """Detach ``role``; the first detach stops the session (motors off), the last forgets it."""
    entry = _PAIRS.get(pair)
    if entry is None:
        return
    entry["roles"].pop(role, None)
    if entry["session"] is not None:
        entry["session"].stop()
    if not entry["roles"]:
        del _PAIRS[pair]


class ExitSignals:
    """While a pair is connected under someone else's loop (LeRobot's), SIGTERM and SIGINT
    raise KeyboardInterrupt in the main thread, so that the loop's ``finally`` disconnects
    (motors off) instead of the process dying with the tick running; SIGINT too when the
    process inherited it ignored (a script's background job). Restored at :meth:`release`."""

    def __init__(self) -> None:
        self._old: dict = {}

    def install(self) -> None:
        import signal

        if self._old or threading.current_thread() is not threading.main_thread():
            return

        def on_signal(signum, frame) -> None:
            raise KeyboardInterrupt(signal.Signals(signum).name)

        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, on_signal)

    def release(self) -> None:
        import signal

        for sig, handler in self._old.items():
            signal.signal(sig, handler)
        self._old = {}


def state_dict(values: np.ndarray) -> dict[str, float]:
    """A 9-vector ``[θ, ω, τ]`` as LeRobot's named scalars (``signals.STATE_NAMES``)."""
    from bilateral_il.signals import STATE_NAMES

    return {n: float(v) for n, v in zip(STATE_NAMES, values, strict=True)}


@contextlib.contextmanager
def one_line_exit() -> Iterator[None]:
    """Under someone else's command line (LeRobot's): a :class:`UserError` becomes our CLI's answer,
    one line on stderr and exit code 2, instead of a traceback (a device not found, a bad value)."""
    try:
        yield
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr, flush=True)
        raise SystemExit(2) from None
