"""One vocabulary for signals (DESIGN.md §2).

A robot state is the 9-vector ``[θ1 θ2 θ3, ω1 ω2 ω3, τ1 τ2 τ3]`` in rad, rad/s, N m.
Arrays are batch-first: ``(B, T, 9)`` for sequences, ``(B, 3)`` per control step.

An *episode record* is a ``dict[str, np.ndarray]`` whose keys are the column names in
:data:`COLUMNS`; every array has the episode's length ``T`` as its first axis and is
float64 (ints for the index columns). The dataset, the teleop and autonomous
runners and the metrics all use these names.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np

N_JOINTS = 3
STATE_DIM = 9
JOINT_NAMES = ("j1_base_yaw", "j2_shoulder_pitch", "j3_elbow_pitch")
STATE_NAMES = (
    "theta1_rad", "theta2_rad", "theta3_rad",
    "omega1_rad_s", "omega2_rad_s", "omega3_rad_s",
    "tau1_nm", "tau2_nm", "tau3_nm",
)  # fmt: skip
THETA = slice(0, 3)
OMEGA = slice(3, 6)
TAU = slice(6, 9)

CONTROL_PERIOD_S = 0.001  # 1 kHz control and recording (paper Sec. II)
POLICY_PERIOD_S = 0.020  # 20 ms model step (paper Sec. III-B)
STEPS_PER_POLICY = 20
#: The policy periods (1 ms steps) a runner accepts from a policy or a checkpoint.
MAX_PERIOD_STEPS = 1000


@dataclass(frozen=True)
class Column:
    """A recorded channel: its shape per frame, channel names, unit and meaning."""

    name: str
    shape: tuple[int, ...]
    names: tuple[str, ...]
    description: str


def _j(prefix: str, unit: str) -> tuple[str, ...]:
    return tuple(f"{prefix}{i}_{unit}" for i in (1, 2, 3))


#: Every column an episode record may hold, in storage order.
COLUMNS: dict[str, Column] = {
    c.name: c
    for c in [
        Column("observation.state", (9,), STATE_NAMES, "slave state S_res = [θ_s, ω_s, τ_res_s]"),
        Column("action", (9,), STATE_NAMES, "master state M_res = [θ_m, ω_m, τ_res_m]"),
        Column("control.tau_ref_m", (3,), _j("tau_ref", "nm"), "master torque reference (4ch law)"),
        Column("control.tau_ref_s", (3,), _j("tau_ref", "nm"), "slave torque reference"),
        Column("control.tau_motor_m", (3,), _j("tau_motor", "nm"), "master motor torque applied"),
        Column("control.tau_motor_s", (3,), _j("tau_motor", "nm"), "slave motor torque applied"),
        Column("control.tau_dis_m", (3,), _j("tau_dis", "nm"), "master DOB estimate"),
        Column("control.tau_dis_s", (3,), _j("tau_dis", "nm"), "slave DOB estimate"),
        Column("command.state", (9,), STATE_NAMES, "slave command [θ_cmd, ω_cmd, τ_cmd]"),
        Column("prediction.slave", (9,), STATE_NAMES, "model prediction Ŝ for this time"),
        Column("prediction.master", (9,), STATE_NAMES, "model prediction M̂ for this time"),
        Column("truth.theta_m", (3,), _j("theta", "rad"), "simulator master joint angles"),
        Column("truth.theta_s", (3,), _j("theta", "rad"), "simulator slave joint angles"),
        Column("truth.tau_hand_m", (3,), _j("tau", "nm"),
               "joint torque the master exerts on the operator's hand (= −J^T F_hand)"),
        Column("truth.tau_paper_s", (3,), _j("tau", "nm"),
               "joint torque the slave exerts on the paper (= −J^T F_contact)"),
        Column("truth.contact_force_n", (1,), ("normal_force_n",),
               "normal force of the paper on the pen tip (0 when not touching)"),
        Column("truth.pen_tip_m", (3,), ("x_m", "y_m", "z_m"),
               "pen tip position in the desk frame (z = 0 on the desk)"),
        Column("truth.paper_height_m", (1,), ("paper_height_m",), "paper top above the desk"),
        Column("truth.stylus_tip_m", (3,), ("x_m", "y_m", "z_m"),
               "master stylus tip position in the master's desk frame"),
    ]
}  # fmt: skip

#: Columns every teleoperated demonstration holds.
DEMO_COLUMNS = (
    "observation.state", "action",
    "control.tau_ref_m", "control.tau_ref_s", "control.tau_motor_m", "control.tau_motor_s",
    "control.tau_dis_m", "control.tau_dis_s",
    "truth.theta_m", "truth.theta_s", "truth.tau_hand_m", "truth.tau_paper_s",
    "truth.contact_force_n", "truth.pen_tip_m", "truth.paper_height_m", "truth.stylus_tip_m",
)  # fmt: skip


def allocate(columns: tuple[str, ...], steps: int, batch_size: int | None = None) -> dict[str, np.ndarray]:
    """Preallocated, NaN-filled record arrays for the named columns.

    ``(steps, k)`` per column, or ``(batch_size, steps, k)`` when ``batch_size`` is given.
    """
    lead = (steps,) if batch_size is None else (batch_size, steps)
    return {c: np.full(lead + COLUMNS[c].shape, np.nan) for c in columns}


class StopCode(IntEnum):
    """Why the watchdog stopped an environment, as a code: the compiled loops' ``WD_*``
    (sim/fastloop.c, checked by name when it loads); ``execution.watchdog.stop_text`` words
    each as the :class:`~bilateral_il.execution.watchdog.Watchdog` reports it."""

    NONE = 0
    COMMAND = 1
    PREDICTION = 2
    STATE = 3
    TORQUE = 4
    OVER = 5
    UNDER = 6
    SATURATION = 7
