"""The 1 kHz bilateral teleoperation loop: B simulated operators demonstrate at once.

dm_control's three layers: the *world* (:class:`~bilateral_il.sim.world.TouchWorld`) holds
the physics, the *controller* (:class:`~bilateral_il.control.FourChannelBilateral`) sees only
encoder angles, and this loop owns time: every 1 ms it reads the encoders, runs the 4ch
law, lets the virtual operator's hand act on the master, steps the physics and records.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from bilateral_il import __version__, kinematics
from bilateral_il.control import ControllerConfig, FourChannelBilateral
from bilateral_il.operator.virtual_operator import OperatorConfig, VirtualOperator, draw_trials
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


def allocate(columns: tuple[str, ...], batch_size: int, steps: int) -> dict[str, np.ndarray]:
    """Preallocated ``(B, T, k)`` arrays for the named columns (NaN filled)."""
    from bilateral_il.signals import COLUMNS

    return {c: np.full((batch_size, steps) + COLUMNS[c].shape, np.nan) for c in columns}


def run_teleop(
    schedules: list[HeightSchedule],
    seeds: list[int],
    settings: TeleopSettings | None = None,
    progress: Callable[[int], None] | None = None,
) -> tuple[list[dict[str, np.ndarray]], list[dict]]:
    """Run ``len(seeds)`` demonstrations as one batch.

    Parameters
    ----------
    schedules : paper height over time, one per env.
    seeds : one per env; the operator's draw and the encoder noise depend only on it.
    settings : durations and configs.
    progress : called with the number of control steps done, every 100 steps.

    Returns
    -------
    records : per env a dict of ``(T, k)`` arrays named as in ``signals.COLUMNS``.
    metas : per env the episode metadata (heights, seed, operator draw, configs).
    """
    s = settings or TeleopSettings()
    b = len(seeds)
    if len(schedules) != b:
        raise ValueError("one height schedule per seed")
    steps = int(round(s.duration_s / CONTROL_PERIOD_S))
    world = TouchWorld(b, s.sim)
    ctrl = FourChannelBilateral(s.controller, b)
    trials = draw_trials(s.operator, seeds)
    heights0 = np.array([sc.height_m_at(0.0) for sc in schedules])
    op = VirtualOperator(trials, heights0, s.operator, s.task, CONTROL_PERIOD_S)
    theta0 = op.start_theta()
    world.reset(theta0, heights0, seeds=seeds)
    ctrl.reset(theta0, theta0)
    rec = allocate(DEMO_COLUMNS, b, steps)
    changes = sorted({t for sc in schedules for t in sc.times_s if t > 0})
    tau_applied = np.zeros((b, 2, 3))
    tau_applied[:, 0] = ctrl.estimator.dob.tau_dis[:b]
    tau_applied[:, 1] = ctrl.estimator.dob.tau_dis[b:]
    motor = np.zeros((b, 2, 3))
    for k in range(steps):
        t = k * CONTROL_PERIOD_S
        if changes and t >= changes[0] - 1e-12:
            changes.pop(0)
            world.set_paper_height([sc.height_m_at(t) for sc in schedules])
        enc = world.read_encoders()
        out = ctrl.step(enc[:, 0], enc[:, 1], tau_applied[:, 0], tau_applied[:, 1])
        truth = world.truth()
        q, v = world.qpos[:, 0], world.qvel[:, 0]
        tip_vel = np.einsum("bij,bj->bi", kinematics.jacobian(q), v)
        hand = op.hand_force(truth["truth.stylus_tip_m"], tip_vel)
        motor[:, 0], motor[:, 1] = out.tau_motor_m, out.tau_motor_s
        tau_applied = world.step(motor, hand)
        rec["observation.state"][:, k] = np.concatenate([out.theta_s, out.omega_s, out.tau_res_s], 1)
        rec["action"][:, k] = np.concatenate([out.theta_m, out.omega_m, out.tau_res_m], 1)
        rec["control.tau_ref_m"][:, k] = out.tau_ref_m
        rec["control.tau_ref_s"][:, k] = out.tau_ref_s
        rec["control.tau_motor_m"][:, k] = tau_applied[:, 0]
        rec["control.tau_motor_s"][:, k] = tau_applied[:, 1]
        rec["control.tau_dis_m"][:, k] = out.tau_dis_m
        rec["control.tau_dis_s"][:, k] = out.tau_dis_s
        for name, value in truth.items():
            rec[name][:, k] = value
        if progress is not None and (k + 1) % 100 == 0:
            progress(100)
    records = [{c: rec[c][i] for c in DEMO_COLUMNS} for i in range(b)]
    metas = [
        {
            "paper_height_mm": schedules[i].initial_mm,
            "height_schedule": schedules[i].label(),
            "duration_s": s.duration_s,
            "seed": int(seeds[i]),
            "operator": trials.episode(i),
            "operator_config": s.operator.to_dict(),
            "operator_contact_time_s": float(op.contact_time_s[i]),
            "controller": s.controller.to_dict(),
            "sim": s.sim.to_dict(),
            "task": s.task.to_dict(),
            "package_version": __version__,
        }
        for i in range(b)
    ]
    return records, metas
