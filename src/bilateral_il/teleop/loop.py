"""The 1 kHz bilateral teleoperation loop: B simulated operators demonstrate at once.

dm_control's three layers: the *world* (:class:`~bilateral_il.sim.world.TouchWorld`) holds
the physics, the *controller* (:class:`~bilateral_il.control.FourChannelBilateral`) sees only
encoder angles, and this loop owns time: every 1 ms it reads the encoders, runs the 4ch
law, lets the virtual operator's hand act on the master, steps the physics and records.
This module's loop is the reference; by default :func:`run_teleop` runs the same
computation compiled (:mod:`bilateral_il.sim.fastloop`, docs/performance.md).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from bilateral_il import __version__
from bilateral_il.control import ControllerConfig, FourChannelBilateral, LinkConfig
from bilateral_il.errors import UserError
from bilateral_il.operator.virtual_operator import (
    OperatorConfig,
    draw_trials,
    operator_class,
)
from bilateral_il.signals import CONTROL_PERIOD_S, DEMO_COLUMNS
from bilateral_il.sim.world import SimConfig, TouchWorld
from bilateral_il.task import DrawingTask, HeightSchedule


@dataclass
class TeleopSettings:
    """Everything that defines a batch of demonstrations, saved with every episode."""

    duration_s: float = 13.0
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    operator: OperatorConfig = field(default_factory=OperatorConfig)
    task: DrawingTask = field(default_factory=DrawingTask)
    link: LinkConfig = field(default_factory=LinkConfig)
    """Master-slave communication delay (0 = none; docs/simulation.md)."""

    @classmethod
    def for_task(cls, task, operator_options=None, **fields) -> TeleopSettings:
        """The settings of ``task`` (a :class:`~bilateral_il.tasks.Task`): its geometry and its
        demonstrator, with the user's ``--operator-option`` values (``operator_options``) over
        the task's operator config; ``fields`` (duration, sim, link, ...) are passed on, the
        ``sim`` through the task's :meth:`~bilateral_il.tasks.Task.sim_config`."""
        from bilateral_il.tasks.base import replace_options

        operator = replace_options(task.operator_config(), operator_options or {})
        fields["sim"] = task.sim_config(fields.get("sim") or SimConfig())
        return cls(operator=operator, task=task.geometry(), **fields)


@dataclass(frozen=True)
class TeleopStart:
    """Start both devices of every env in motion, with the operator already drawing.

    For closed-loop data (a takeover from an autonomous run, :mod:`bilateral_il.teleop.
    dagger`): ``theta`` and ``qvel`` ``(B, 3)`` are the slave's true joint angles and
    velocities at the takeover; the master starts at the same pose and velocity (as 4ch
    control keeps them) and the operator goes on drawing from the pen's swing phase
    (:meth:`~bilateral_il.operator.virtual_operator.VirtualOperator.take_over`).
    """

    theta: np.ndarray
    qvel: np.ndarray


def _time_or_none(t_s: float) -> float | None:
    """A time for JSON metadata: None where it never happened (NaN)."""
    return float(t_s) if np.isfinite(t_s) else None


def _split(buf: dict[str, np.ndarray]) -> list[dict[str, np.ndarray]]:
    """Per-env records ``{column: (T, k)}`` from the loop's ``(T, B, ...)`` buffers.

    Each buffer is transposed to env-major order once (one large copy), so every column
    of every env is a C-contiguous ``(T, k)`` view into it.
    """

    def env_major(name: str, axes: tuple[int, ...]) -> np.ndarray:
        return np.ascontiguousarray(buf[name].transpose(axes))

    state = env_major("state", (3, 2, 0, 1, 4))  # (B, 2, T, 3, 3)
    st = state.reshape(state.shape[:3] + (9,))  # (B, 2, T, 9) = [θ, ω, τ_res]
    ref, dis = (env_major(n, (2, 1, 0, 3)) for n in ("tau_ref", "tau_dis"))  # (B, 2, T, 3)
    mot, th, tip = (env_major(n, (1, 2, 0, 3)) for n in ("tau_motor", "theta", "tip"))
    hand, paper = (env_major(n, (1, 0, 2)) for n in ("tau_hand", "tau_paper"))  # (B, T, 3)
    contact, height = (env_major(n, (1, 0))[..., None] for n in ("contact", "height"))
    records = []
    for i in range(len(st)):
        cols = {
            "observation.state": st[i, 1], "action": st[i, 0],
            "control.tau_ref_m": ref[i, 0], "control.tau_ref_s": ref[i, 1],
            "control.tau_motor_m": mot[i, 0], "control.tau_motor_s": mot[i, 1],
            "control.tau_dis_m": dis[i, 0], "control.tau_dis_s": dis[i, 1],
            "truth.theta_m": th[i, 0], "truth.theta_s": th[i, 1],
            "truth.tau_hand_m": hand[i], "truth.tau_paper_s": paper[i],
            "truth.contact_force_n": contact[i], "truth.pen_tip_m": tip[i, 1],
            "truth.paper_height_m": height[i], "truth.stylus_tip_m": tip[i, 0],
        }  # fmt: skip
        records.append({c: cols[c] for c in DEMO_COLUMNS})
    return records


def run_teleop(
    schedules: list[HeightSchedule],
    seeds: list[int],
    settings: TeleopSettings | None = None,
    progress: Callable[[int], None] | None = None,
    engine: str = "auto",
    threads: int | None = None,
    on_step: Callable[[TouchWorld, int], None] | None = None,
    start: TeleopStart | None = None,
) -> tuple[list[dict[str, np.ndarray]], list[dict]]:
    """Run ``len(seeds)`` demonstrations as one batch.

    Parameters
    ----------
    schedules : paper height over time, one per env.
    seeds : one per env; the operator's draw and the encoder noise depend only on it.
    settings : durations and configs.
    progress : called with a number of control steps done (a batch's total is the
        episode's steps): every 100 steps (Python path) or as each env finishes (C path).
    engine : "c" (the compiled loop, :mod:`bilateral_il.sim.fastloop`: each env alone on
        its own MuJoCo data, on ``threads`` threads), "python" (this module's loop: one
        MuJoCo model for the whole batch) or "auto" (C where it supports the settings and
        builds, else Python). Per env, "c" equals "python" run with that env alone, bit for
        bit; so with "c" (and "python" at B = 1) a trial's record does not depend on the
        batch it ran in (docs/performance.md).
    threads : threads of the C path (default: the CPUs this process may use).
    on_step : called with the world and the step index after every control step (the live
        viewer, :mod:`bilateral_il.render.viewer`); it must not change the world. It needs
        the Python loop: with ``on_step``, "auto" runs "python".
    start : start in motion with the operator already drawing (:class:`TeleopStart`);
        needs the Python loop: with ``start``, "auto" runs "python".

    Returns
    -------
    records : per env a dict of ``(T, k)`` arrays named as in ``signals.COLUMNS``.
    metas : per env the episode metadata (heights, seed, operator draw, configs).
    """
    s = settings or TeleopSettings()
    b = len(seeds)
    if len(schedules) != b:
        raise ValueError("one height schedule per seed")
    if any(sc.surface is not None for sc in schedules):  # a world per surface
        from bilateral_il.execution.runner import run_per_surface

        def one(_envs, scs, sds, st, prog):
            recs, metas = run_teleop(scs, sds, st, prog, engine, threads, on_step, start)
            return list(zip(recs, metas, strict=True))

        pairs = run_per_surface(one, schedules, seeds, s, progress)
        return [p[0] for p in pairs], [p[1] for p in pairs]
    steps = max(1, int(round(s.duration_s / CONTROL_PERIOD_S)))
    if engine not in ("auto", "c", "python"):
        raise ValueError(f"engine must be 'auto', 'c' or 'python', got {engine!r}")
    if (on_step is not None or start is not None) and engine == "c":
        raise ValueError("on_step and start need the Python loop (engine 'python' or 'auto')")
    if engine != "python" and on_step is None and start is None:
        from bilateral_il.sim import fastloop

        why = fastloop.unsupported_reason(s, schedules)
        if why is None:
            out, op, contact_time = fastloop.run_teleop_c(schedules, seeds, s, steps, progress, threads)
            return fastloop.records_from_c(out), episode_metas(schedules, seeds, s, op.trials, contact_time)
        if engine == "c":
            raise ValueError(f"the compiled loop cannot run these settings: {why}")
    world = TouchWorld(b, s.sim)
    ctrl = FourChannelBilateral(s.controller, b, s.link)
    trials = draw_trials(s.operator, seeds)
    heights0 = np.array([sc.height_m_at(0.0) for sc in schedules])
    op = operator_class(s.operator)(trials, heights0, s.operator, s.task, CONTROL_PERIOD_S)
    theta0 = op.start_theta() if start is None else np.asarray(start.theta, dtype=float)
    world.reset(theta0, heights0, seeds=seeds)
    ctrl.reset(theta0, theta0)
    if start is not None:
        qvel = np.asarray(start.qvel, dtype=float)
        world.set_velocity(np.stack([qvel, qvel], axis=1))
        pen = world.tip_positions()[:, 1]  # (B, 3), the slave's pen tip in its desk frame
        op.take_over(np.arctan2(pen[:, 1], pen[:, 0]), qvel[:, 0], pen[:, 2])
    changes = sorted({t for sc in schedules for t in sc.times_s if t > 0})
    # Recording: a few (T, B, ...) buffers, one copy each per step, split into the
    # signals.COLUMNS layout once at the end.
    buf = {
        "state": np.empty((steps, 3, 2, b, 3)),  # θ/ω/τ_res, master (0)/slave (1), env, joint
        "tau_ref": np.empty((steps, 2, b, 3)),
        "tau_dis": np.empty((steps, 2, b, 3)),
        "tau_motor": np.empty((steps, b, 2, 3)),  # as applied by the world
        "theta": np.empty((steps, b, 2, 3)),  # truth
        "tip": np.empty((steps, b, 2, 3)),  # truth: stylus (0), pen (1)
        "tau_hand": np.empty((steps, b, 3)),
        "tau_paper": np.empty((steps, b, 3)),
        "contact": np.empty((steps, b)),
        "height": np.empty((steps, b)),
    }
    tau_applied = ctrl.tau_rest  # (B, 2, 3)
    for k in range(steps):
        t = k * CONTROL_PERIOD_S
        if changes and t >= changes[0] - 1e-12:
            changes.pop(0)
            world.set_paper_height([sc.height_m_at(t) for sc in schedules])
        enc = world.read_encoders()
        motor = ctrl.advance(enc, tau_applied)  # (B, 2, 3) view, overwritten next period
        buf["state"][k] = ctrl.state
        buf["tau_ref"][k] = ctrl.tau_ref
        buf["tau_dis"][k] = ctrl.tau_dis
        buf["theta"][k] = world.qpos
        tips = buf["tip"][k]
        tips[...] = world.tip_positions()
        buf["tau_hand"][k] = world.hand_torque()  # −J^T F of the last period's hand force
        buf["tau_paper"][k] = world.contact_torque_slave()
        buf["contact"][k] = world.contact_normal_force()
        buf["height"][k] = world.paper_height_m
        bump = op.slave_disturbance()  # DART on the slave (None unless enabled)
        hand = op.hand_force(tips[:, 0], world.master_tip_velocity(), tips[:, 1])
        if bump is None:
            tau_applied = world.step(motor, hand)
        else:
            external = np.zeros((b, 2, 3))
            external[:, 1] = bump
            tau_applied = world.step(motor, hand, external)
        buf["tau_motor"][k] = tau_applied
        if on_step is not None:
            on_step(world, k)
        if progress is not None and (k + 1) % 100 == 0:
            progress(100)
    buf["tau_paper"] *= -1.0  # the torque the slave exerts on the paper
    return _split(buf), episode_metas(schedules, seeds, s, trials, op.contact_time_s)


def episode_metas(schedules: list[HeightSchedule], seeds: list[int], s: TeleopSettings, trials,
           contact_time_s: np.ndarray) -> list[dict]:  # fmt: skip
    """Per-env episode metadata (heights, seed, operator draw, configs)."""
    return [
        {
            "paper_height_mm": schedules[i].initial_mm,
            "height_schedule": schedules[i].label(),
            "duration_s": s.duration_s,
            "seed": int(seeds[i]),
            "operator": trials.episode(i),
            "operator_config": s.operator.to_dict(),
            "operator_contact_time_s": _time_or_none(contact_time_s[i]),
            "controller": s.controller.to_dict(),
            "sim": s.sim.to_dict(),
            "task": s.task.to_dict(),
            "link": s.link.to_dict(),
            "package_version": __version__,
        }
        for i in range(len(seeds))
    ]


def run_teleop_realtime(schedules, seeds: list[int], settings) -> tuple[list[dict], list[dict]]:
    """:func:`run_teleop` on sim-realtime: the trials one after
    another, each with the tick in C in real time; the same records and episode metadata as
    the batch (plus each trial's ``realtime`` timing). Call it from the main thread: a
    signal then ends the running trial at once (the C thread stops ticking), the trial it
    cut is dropped and KeyboardInterrupt raised. A trial the watchdog stopped is dropped
    with one printed line (it is not a whole demonstration); the others are returned."""
    from bilateral_il.runtime.servo import servo_teleop

    kept, records, contact, timing = [], [], [], []
    for i, (schedule, seed) in enumerate(zip(schedules, seeds, strict=True)):
        got = servo_teleop(settings, schedule, seed, settings.duration_s)
        if got is None:
            raise UserError("the compiled teleop loop cannot run these settings on sim-realtime; "
                            "use --device sim")  # fmt: skip
        result, tj = got
        if result.ended_by in ("SIGINT", "SIGTERM"):
            raise KeyboardInterrupt(result.ended_by)
        if result.ended_by != "completed":
            print(f"  seed {seed}: {result.ended_by} ({result.stop_reason}); not committed", flush=True)
            continue
        kept.append(i)
        records.append(result.record)
        contact.append(tj.contact_time[0])
        timing.append(result.realtime)
    if not kept:
        return [], []
    schedules, seeds = [schedules[i] for i in kept], [seeds[i] for i in kept]
    metas = episode_metas(
        schedules, seeds, settings, draw_trials(settings.operator, seeds), np.array(contact)
    )
    for meta, rt in zip(metas, timing, strict=True):
        meta.update(device="sim-realtime", realtime=rt)
    return records, metas
