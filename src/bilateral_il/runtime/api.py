"""Real-time teleoperation and autonomous runs on ``touch`` or ``sim-realtime``, and their outputs."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from bilateral_il import __version__
from bilateral_il.devices import hdapi
from bilateral_il.errors import UserError
from bilateral_il.runtime.handoff import PolicyWorker
from bilateral_il.runtime.plants import SimSlavePlant, SimTeleopPlant, TouchPlant
from bilateral_il.runtime.session import Session, SessionResult, SessionSettings
from bilateral_il.runtime.steps import AutonomousStep, TeleopStep
from bilateral_il.signals import COLUMNS, CONTROL_PERIOD_S
from bilateral_il.task import HeightSchedule

REALTIME_DEVICES = ("sim-realtime", "touch")
#: Touch limits [N m] in our joints; device units are checked separately (devices/touch.py).
TOUCH_TORQUE_LIMIT_NM = 0.35


def default_session(device: str, duration_s: float) -> SessionSettings:
    """Touch: 100 ms priming with force off, 0.5 s ramp. Sim: start as the batch runners do."""
    if device == "touch":
        return SessionSettings(duration_s=duration_s)
    return SessionSettings(duration_s=duration_s, prime_ticks=1, ramp_s=0.0)


def touch_plant(names: list[str | None], libhd: str | None) -> TouchPlant:
    """The Touch devices named ``names`` (master, slave; or the slave), not yet opened."""
    if any(not n for n in names):
        raise UserError(
            "--device touch needs the device names: --master NAME --slave NAME (run: --slave NAME)"
        )
    if len(set(names)) != len(names):
        raise UserError(f"--master and --slave must name two different devices, got {names[0]!r} twice")
    return TouchPlant(list(names), hdapi.HDLibrary(libhd), TOUCH_TORQUE_LIMIT_NM)


def touch_controller(controller):
    """``controller`` with the Touch's torque limits (:data:`TOUCH_TORQUE_LIMIT_NM`)."""
    return replace(controller, torque_limit_nm=(TOUCH_TORQUE_LIMIT_NM,) * 3)


def _check_tick(tick: str) -> None:
    if tick not in ("auto", "c", "python"):
        raise ValueError(f"tick must be 'auto', 'c' or 'python', got {tick!r}")


def _touch_tick_in_c(tick: str) -> bool:
    """Whether a Touch session runs the C servo shim (runtime/hdservo.py): "auto" where it
    builds (else the Python session, with the compiled loop's note), "c" always (an error
    where it cannot), "python" never."""
    if tick == "python":
        return False
    from bilateral_il.runtime import hdservo

    why = hdservo.available()
    if why and tick == "c":
        raise UserError(f"the C servo shim cannot run here: {why}")
    return why is None


def realtime_teleop(device: str, settings, schedule: HeightSchedule, seed: int, master: str | None = None,
                    slave: str | None = None, libhd: str | None = None,
                    session: SessionSettings | None = None,
                    tick: str = "auto") -> tuple[SessionResult, dict]:  # fmt: skip
    """4ch teleoperation in real time; ``settings`` a :class:`~bilateral_il.teleop.loop.TeleopSettings`.

    The 1 kHz tick runs in C (``tick`` "auto" or "c"): on a Touch inside the HD servo loop
    (:mod:`bilateral_il.runtime.hdservo`), on sim-realtime the batch loop's tick with the
    virtual operator on a C thread (:func:`bilateral_il.runtime.servo.servo_teleop`; its
    record is the batch loop's for the same seed). "python" runs the Python session instead
    (and "auto" does where the compiled loop cannot run the settings).
    """
    _check_tick(tick)
    ss = session or default_session(device, settings.duration_s)
    steps = max(1, int(round(ss.duration_s / CONTROL_PERIOD_S)))
    controller = settings.controller
    meta: dict = {"device": device, "duration_s": ss.duration_s, "package_version": __version__}
    sim_c = None
    if device == "touch":
        plant = touch_plant([master, slave], libhd)
        controller = touch_controller(controller)
        meta.update(master=master, slave=slave, libhd=plant.lib.path)
    else:
        if tick != "python":  # the batch loop's tick in C on a thread of its own (runtime/servo.py)
            from bilateral_il.runtime.servo import servo_teleop

            hold = max(1, int(round(ss.hold_s / CONTROL_PERIOD_S)))  # as the Python session's
            sim_c = servo_teleop(settings, schedule, seed, ss.duration_s, hold_ticks=hold)
            if sim_c is None and tick == "c":
                raise UserError("the compiled teleop loop cannot run these settings on sim-realtime")
        trial = sim_c[1].op.trials.episode(0) if sim_c is not None else None
        if sim_c is None:
            plant = SimTeleopPlant(schedule, seed, settings, steps)
            trial = plant.trial
        meta.update(paper_height_mm=schedule.initial_mm, height_schedule=schedule.label(), seed=int(seed),
                    operator=trial, sim=settings.sim.to_dict(), task=settings.task.to_dict())  # fmt: skip
    from bilateral_il.execution.watchdog import WatchdogConfig

    wd = WatchdogConfig(torque_limit_nm=controller.torque_limit_nm)
    if device != "touch" and sim_c is not None:
        result = sim_c[0]
    elif device == "touch" and _touch_tick_in_c(tick):
        from bilateral_il.control import FourChannelBilateral
        from bilateral_il.runtime.hdservo import HdRun

        result = HdRun(plant, FourChannelBilateral(controller, 1), wd, ss).run()
    else:
        result = Session(plant, TeleopStep(controller, wd, steps), ss).run()
    meta["servo"] = result.realtime.setdefault("servo", "python")
    meta.update(controller=controller.to_dict(), session=vars(ss).copy(), ended_by=result.ended_by,
                stop_reason=result.stop_reason, stop_time_s=result.stop_time_s)  # fmt: skip
    return result, meta


def _duration(session: SessionSettings | None, settings) -> float:
    return settings.duration_s if session is None else session.duration_s


def realtime_run(policy, device: str, settings, schedule: HeightSchedule, seed: int, slave: str | None = None,
                 libhd: str | None = None, session: SessionSettings | None = None,
                 tick: str = "auto"):  # fmt: skip
    """Autonomous execution in real time; ``settings`` a :class:`~bilateral_il.execution.runner.RunSettings`.

    On ``sim-realtime`` with a policy latency of at least 1 ms (and the compiled loop
    available) the 1 kHz tick runs in C (:mod:`bilateral_il.runtime.servo`); on a Touch it
    runs in C inside the HD servo loop (:mod:`bilateral_il.runtime.hdservo`); otherwise the
    Python session runs it. ``tick`` "python" forces the Python session (benchmarks compare
    the two), "c" the C tick (an error where it cannot run).

    Returns ``(RunResult, SessionResult)``; the RunResult's meta matches the batch runner's.
    """
    from bilateral_il.execution.command import check_compatible
    from bilateral_il.execution.kernel import run_meta
    from bilateral_il.execution.runner import RunResult

    check_compatible(settings.command, policy.kind)
    _check_tick(tick)
    if device == "sim-realtime" and tick != "python" and (tick == "c" or settings.policy_latency_ms >= 1):
        from bilateral_il.runtime import servo

        if tick == "c" or servo.available() is None:  # the tick in C, the policy beside it (runtime/servo.py)
            return servo.servo_run(policy, settings, schedule, seed, _duration(session, settings))
    ss = session or default_session(device, settings.duration_s)
    steps = max(1, int(round(ss.duration_s / CONTROL_PERIOD_S)))
    if device == "touch":
        plant = touch_plant([slave], libhd)
        settings = replace(settings, controller=touch_controller(settings.controller))
    else:
        plant = SimSlavePlant(schedule, seed, settings, steps)
    if device == "touch" and _touch_tick_in_c(tick):
        res, period = _touch_run_c(policy, settings, plant, ss)
    else:
        worker = PolicyWorker(policy)
        step = AutonomousStep(settings, worker, steps)
        res, period = Session(plant, step, ss, worker).run(), step.period
        res.realtime.update(policy_misses=step.policy_misses, policy_requests=step.policy_requests,
                            late_predictions=step.late_predictions, servo="python")  # fmt: skip
    rt = res.realtime
    meta = {"device": device, **run_meta(settings, schedule, seed, policy.kind, period, res.stop_reason,
                                          res.stop_time_s, duration_s=ss.duration_s)}  # fmt: skip
    meta.update(ended_by=res.ended_by, session=vars(ss).copy(), policy_requests=rt["policy_requests"],
                policy_misses=rt["policy_misses"], late_predictions=rt["late_predictions"],
                servo=rt["servo"])  # fmt: skip
    if device == "touch":
        meta.update(slave=slave, libhd=plant.lib.path)
        del meta["sim"]
    return RunResult(res.record, meta, res.stop_reason), res


def _touch_run_c(policy, settings, plant: TouchPlant, ss: SessionSettings) -> tuple[SessionResult, int]:
    """An autonomous run on one Touch with the C servo shim and the policy beside it."""
    from bilateral_il.control import CommandFollower
    from bilateral_il.execution.kernel import policy_period_steps
    from bilateral_il.runtime.hdservo import HdRun

    if settings.link.delay_steps:
        raise UserError("the real-time runtime has no simulated policy-slave link delay "
                        "(RunSettings.link); it is for the batch simulator (--device sim)")  # fmt: skip
    period = policy_period_steps(policy)
    settings.check_period(period)
    follower = CommandFollower(settings.controller, 1)
    return HdRun(plant, follower, settings.watchdog, ss, follow=(settings, policy, period)).run(), period


def hardware_run_metrics(result, task, references) -> dict:
    """run_metrics without ground truth: success needs truth.*, so it is left out (None)."""
    from bilateral_il.execution.outputs import run_metrics

    n = len(result.record["observation.state"])
    rec = dict(result.record)
    for c in ("truth.pen_tip_m", "truth.contact_force_n", "truth.theta_s", "truth.tau_paper_s",
              "truth.paper_height_m"):  # fmt: skip
        rec[c] = np.full((n,) + COLUMNS[c].shape, np.nan)
    m = run_metrics(type(result)(rec, result.meta, result.stop_reason), task, None)
    for k in (
        "success",
        "reason",
        "loose",
        "strict",
        "fidelity",
        "passes_a",
        "passes_b",
        "strokes",
        "contact_fraction",
        "theta1_amplitude_drawing",
        "theta1_mean_drawing",
        "tau1_amplitude_drawing",
        "tau1_mean_drawing",
    ):  # these need truth.* (contact, touchdown)
        if k in m:
            m[k] = None
    m["success_note"] = ("strict and loose success need the simulator's ground truth (truth.*), "
                         "which hardware does not have; judge the drawing on the paper")  # fmt: skip
    return m


def hardware_teleop_summary(record: dict[str, np.ndarray]) -> dict:
    """4ch figures that need no ground truth: θ_m − θ_s RMS (eq. 1), τ_m + τ_s RMS (eq. 2)."""
    m, s = record["action"], record["observation.state"]

    def rms(x: np.ndarray) -> float | None:
        return float(np.sqrt(np.mean(x**2))) if x.size else None

    return {
        "metrics": {
            "sync_position_rms_rad": rms(m[:, :3] - s[:, :3]),
            "force_sum_rms_nm": rms(m[:, 6:] + s[:, 6:]),
        },
        "success": None,
        "reason": "success needs the simulator's ground truth (truth.*), which hardware does not have",
    }


def write_timing(result: SessionResult, out_dir: Path, label: str) -> Path:
    """``timing.png``: histograms of tick period and policy latency."""
    from bilateral_il.runtime.plots import plot_timing

    lat_ms = np.asarray(result.extra.get("latencies_s", []), dtype=float) * 1e3
    return plot_timing(result.periods_us, lat_ms, result.realtime,
                       Path(out_dir) / "timing.png", title=f"{label}: real-time timing")  # fmt: skip
