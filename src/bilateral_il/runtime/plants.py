"""What the runtime drives: two Touch devices (or one), or the MuJoCo world in real time.

A plant reads joint angles ``(R, 3)`` of its R robots (2: master then slave; 1: the
slave) and applies motor torques ``(R, 3)``, returning what was applied. Force output is
off until :meth:`enable_force`; :attr:`force_scale` (0 → 1) is the ramp-in. For the
simulator, "force off" means zero motor torque and :meth:`idle` does not step physics
(the sim's clock starts with the first controlled tick, as in the batch runners).
"""

from __future__ import annotations

import numpy as np

from bilateral_il.devices import hdapi
from bilateral_il.devices.touch import TouchDevice, calibration_problem
from bilateral_il.runtime.clocks import PacedLoop, ServoLoop
from bilateral_il.signals import COLUMNS, CONTROL_PERIOD_S
from bilateral_il.task import HeightSchedule


class TouchPlant:
    """Touch devices opened by name, driven by OpenHaptics' servo loop."""

    has_truth = False

    def __init__(self, names: list[str], lib: hdapi.HDLibrary | None = None,
                 torque_limit_nm: float = 0.35, device_limit_mnm: float = 350.0) -> None:  # fmt: skip
        self.lib = lib
        self.names = names
        self.torque_limit_nm = torque_limit_nm
        self.devices: list[TouchDevice] = []
        self.device_limit_mnm = device_limit_mnm

    def connect(self) -> None:
        if self.lib is None:
            self.lib = hdapi.HDLibrary()
        for name in self.names:
            d = TouchDevice(name, self.lib, self.torque_limit_nm, self.device_limit_mnm)
            d.connect()  # UserError when not found
            self.devices.append(d)

    def make_loop(self) -> ServoLoop:
        return ServoLoop(self.lib, self.devices)

    def calibration_problems(self) -> list[str]:
        problems = (calibration_problem(d.name, d.calibration_code()) for d in self.devices)
        return [p for p in problems if p]

    def read(self) -> np.ndarray:
        return np.concatenate([d.get_observation() for d in self.devices])

    def write(self, tau_nm: np.ndarray) -> np.ndarray:
        return np.concatenate([d.send_action(tau_nm[i : i + 1]) for i, d in enumerate(self.devices)])

    def idle(self) -> None:
        for d in self.devices:
            d.send_zero()

    def set_force_scale(self, scale: float) -> None:
        for d in self.devices:
            d.force_scale = scale

    def enable_force(self) -> None:
        for d in self.devices:
            d.enable_force()

    def force_off(self) -> None:
        """Zero torque, force output off (``hdDisable(HD_FORCE_OUTPUT)``), on every device."""
        for d in self.devices:
            try:
                d.disable_force()
            except Exception:  # noqa: S110 (switch the others off regardless)
                pass

    def disconnect(self) -> None:
        for d in self.devices:
            try:
                d.disconnect()
            except Exception:  # noqa: S110
                pass
        self.devices = []

    def record_truth(self, j: int) -> None:
        pass


class _SimPlant:
    has_truth = True

    def __init__(self, schedule: HeightSchedule, steps: int) -> None:
        self.schedule = schedule
        self.changes = sorted(t for t in schedule.times_s if t > 0)
        self.truth = {c: np.full((steps,) + COLUMNS[c].shape, np.nan) for c in self.truth_columns}
        self.force = False
        self.force_scale = 1.0
        self.k = 0

    def connect(self) -> None:
        pass

    def make_loop(self) -> PacedLoop:
        return PacedLoop(CONTROL_PERIOD_S)

    def calibration_problems(self) -> list[str]:
        return []

    def idle(self) -> None:
        pass

    def set_force_scale(self, scale: float) -> None:
        self.force_scale = scale

    def enable_force(self) -> None:
        self.force = True

    def force_off(self) -> None:
        self.force = False

    def disconnect(self) -> None:
        self.force = False

    def _paper(self) -> None:
        t = self.k * CONTROL_PERIOD_S
        if self.changes and t >= self.changes[0] - 1e-12:
            self.changes.pop(0)
            self.world.set_paper_height([self.schedule.height_m_at(t)])

    def _gate(self, tau_nm: np.ndarray) -> np.ndarray:
        return tau_nm * self.force_scale if self.force else np.zeros_like(tau_nm)


class SimTeleopPlant(_SimPlant):
    """One simulated master/slave pair with the virtual operator's hand on the master."""

    truth_columns = ("truth.theta_m", "truth.theta_s", "truth.tau_hand_m", "truth.tau_paper_s",
                     "truth.contact_force_n", "truth.pen_tip_m", "truth.paper_height_m",
                     "truth.stylus_tip_m")  # fmt: skip

    def __init__(self, schedule: HeightSchedule, seed: int, settings, steps: int) -> None:
        from bilateral_il.operator.virtual_operator import draw_trials, operator_class
        from bilateral_il.sim.world import TouchWorld

        super().__init__(schedule, steps)
        self.world = TouchWorld(1, settings.sim)
        trials = draw_trials(settings.operator, [seed])
        h0 = np.array([schedule.height_m_at(0.0)])
        self.operator = operator_class(settings.operator)(
            trials, h0, settings.operator, settings.task, CONTROL_PERIOD_S
        )
        self.trial = trials.episode(0)
        theta0 = self.operator.start_theta()
        self.world.reset(theta0, h0, seeds=[seed])

    def read(self) -> np.ndarray:
        self._paper()
        return self.world.read_encoders()[0]  # (2, 3)

    def record_truth(self, j: int) -> None:
        for name, v in self.world.truth().items():
            self.truth[name][j] = v[0]

    def write(self, tau_nm: np.ndarray) -> np.ndarray:
        w = self.world
        hand = self.operator.hand_force(w.tip_positions()[:, 0], w.master_tip_velocity())
        applied = w.step(self._gate(np.asarray(tau_nm).reshape(1, 2, 3)), hand)
        self.k += 1
        return applied[0]


class SimSlavePlant(_SimPlant):
    """One simulated slave for autonomous execution (start pose drawn as the batch runner's)."""

    truth_columns = ("truth.theta_s", "truth.tau_paper_s", "truth.contact_force_n", "truth.pen_tip_m",
                     "truth.paper_height_m")  # fmt: skip

    def __init__(self, schedule: HeightSchedule, seed: int, settings, steps: int) -> None:
        from bilateral_il.execution.runner import start_theta
        from bilateral_il.sim.device import SimSlaveDevice
        from bilateral_il.sim.world import TouchWorld

        super().__init__(schedule, steps)
        self.world = TouchWorld(1, settings.sim)
        self.device = SimSlaveDevice(self.world)
        theta0 = start_theta([schedule], [seed], settings.start, settings.task)
        self.world.reset(theta0, [schedule.height_m_at(0.0)], seeds=[seed])

    def read(self) -> np.ndarray:
        self._paper()
        return self.device.get_observation()  # (1, 3)

    def record_truth(self, j: int) -> None:
        for name, v in self.world.truth().items():
            if name in self.truth:
                self.truth[name][j] = v[0]

    def write(self, tau_nm: np.ndarray) -> np.ndarray:
        applied = self.device.send_action(self._gate(np.asarray(tau_nm).reshape(1, 3)))
        self.k += 1
        return applied
