"""``TouchMasterConfig`` (registered as ``touch_master``) and the teleoperator ``TouchMaster``."""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from lerobot.teleoperators import Teleoperator, TeleoperatorConfig

from bilateral_il.errors import UserError
from bilateral_il.signals import STATE_NAMES
from bilateral_il.teleop import pair

FEEDBACK_NAMES = ("tau_motor1_nm", "tau_motor2_nm", "tau_motor3_nm")


@TeleoperatorConfig.register_subclass("touch_master")
@dataclass
class TouchMasterConfig(TeleoperatorConfig):
    """The master of the pair named ``pair`` (its settings come with the robot, touch_slave)."""

    device: str = "sim-realtime"
    """sim-realtime or touch; must be the robot's."""
    pair: str = "touch"
    """Name that joins this teleoperator with its robot (``--robot.pair``)."""
    master: str | None = None
    """touch: the master device's name (Touch_Setup)."""

    def __post_init__(self) -> None:
        with pair.one_line_exit():
            if self.device not in pair.PAIR_DEVICES:
                raise UserError(
                    f"teleop.device must be one of {', '.join(pair.PAIR_DEVICES)}, got {self.device!r}"
                )


class TouchMaster(Teleoperator):
    """The master of a 4ch bilateral pair: action M, feedback the master's motor torque."""

    config_class = TouchMasterConfig
    name = "touch_master"

    def __init__(self, config: TouchMasterConfig) -> None:
        super().__init__(config)
        self.config = config
        self._connected = False
        self._signals = pair.ExitSignals()
        self._warned = False

    @property
    def action_features(self) -> dict:
        return dict.fromkeys(STATE_NAMES, float)

    @property
    def feedback_features(self) -> dict:
        """The torque the operator feels (N m per joint): the master's motor torque of the 4ch law,
        applied in the 1 kHz tick; :meth:`feedback` reads it."""
        return dict.fromkeys(FEEDBACK_NAMES, float)

    @property
    def is_connected(self) -> bool:
        return self._connected

    @property
    def is_calibrated(self) -> bool:
        return True

    def connect(self, calibrate: bool = True) -> None:
        if self._connected:
            raise RuntimeError(f"{self} is already connected")
        self._signals.install()
        try:
            with pair.one_line_exit():  # a device not found, not calibrated, not at rest: one line, exit 2
                pair.attach(self.config.pair, "teleop", self.config.device, master=self.config.master)
        except BaseException:
            self._signals.release()
            raise
        self._connected = True

    def calibrate(self) -> None:
        logging.info(
            "touch_master: nothing to calibrate here; calibrate a Touch in Touch_Diagnostic (inkwell)"
        )

    def configure(self) -> None:
        pass

    def _session(self) -> pair.PairSession:
        if not self._connected:
            raise RuntimeError(f"{self} is not connected")
        session = pair.session_of(self.config.pair)
        if session is None:
            raise RuntimeError(
                f"touch_master: no touch_slave robot of pair {self.config.pair!r} is connected"
            )
        return session

    def get_action(self) -> dict[str, float]:
        return pair.state_dict(self._session().latest()["action"])

    def feedback(self) -> dict[str, float]:
        """The force feedback the 4ch law applied to the master at the latest tick."""
        tau = self._session().latest()["control.tau_motor_m"]
        return {n: float(v) for n, v in zip(FEEDBACK_NAMES, tau, strict=True)}

    def send_feedback(self, feedback: dict[str, float]) -> None:
        """Refused: the reaction force is rendered by the 4ch law in the 1 kHz tick (DESIGN.md §3);
        a force sent at the dataset's fps would arrive 20 ms late and fight it."""
        bad = sorted(set(feedback) - set(FEEDBACK_NAMES))
        if bad or not all(np.isfinite(float(v)) for v in feedback.values()):
            raise ValueError(
                f"touch_master feedback must be finite values of {FEEDBACK_NAMES}, got {sorted(feedback)}"
            )
        raise NotImplementedError(
            "touch_master renders the force feedback in its 1 kHz tick (4ch bilateral law); "
            "read it with feedback(), it cannot be sent at frame rate"
        )

    def disconnect(self) -> None:
        if not self._connected:
            return
        try:
            pair.detach(self.config.pair, "teleop")
        finally:
            self._connected = False
            self._signals.release()
