"""``TouchSlaveConfig`` (registered as ``touch_slave``) and the robot ``TouchSlave``."""

from __future__ import annotations

import logging
from dataclasses import dataclass

from lerobot.robots import Robot, RobotConfig

from bilateral_il.errors import UserError
from bilateral_il.signals import STATE_NAMES
from bilateral_il.teleop import pair


@RobotConfig.register_subclass("touch_slave")
@dataclass
class TouchSlaveConfig(RobotConfig):
    """The pair's settings (the robot brings them; the teleoperator names the same ``pair``)."""

    device: str = "sim-realtime"
    """sim-realtime (the MuJoCo pair paced by the wall clock) or touch (two Touch devices)."""
    pair: str = "touch"
    """Name that joins this robot with its teleoperator (``--teleop.pair``)."""
    duration_s: float = 60.0
    """Longest session (s): the 1 kHz tick stops there, motors off (records are preallocated)."""
    height_mm: str = "45"
    """sim-realtime: the paper's height in mm, or a schedule such as 45,31@6."""
    seed: int = 0
    """sim-realtime: the virtual operator's draw and the sensor noise."""
    slave: str | None = None
    """touch: the slave device's name (Touch_Setup; default "slave")."""
    master: str | None = None
    """touch: the master device's name (``--teleop.master`` wins; default "master")."""
    libhd: str | None = None
    """touch: path of libHD.so (default: the dynamic linker's, or $BILATERAL_IL_LIBHD)."""
    record_dir: str | None = None
    """Where the session's 1 kHz record, meta.json and summary.json (4ch figures) go at disconnect."""

    def __post_init__(self) -> None:
        super().__post_init__()
        with pair.one_line_exit():
            self.settings()  # a bad value: one line naming the field, exit 2

    def settings(self) -> pair.PairSettings:
        """The :class:`~bilateral_il.teleop.pair.PairSettings` of this config."""
        return pair.PairSettings(device=self.device, duration_s=float(self.duration_s),
                                 height_mm=str(self.height_mm), seed=int(self.seed),
                                 master=self.master or "master",
                                 slave=self.slave or "slave", libhd=self.libhd,
                                 record_dir=self.record_dir)  # fmt: skip


class TouchSlave(Robot):
    """The slave of a 4ch bilateral pair: observation S = [θ_s, ω_s, τ_res_s], action M."""

    config_class = TouchSlaveConfig
    name = "touch_slave"

    def __init__(self, config: TouchSlaveConfig) -> None:
        super().__init__(config)
        self.config = config
        self.cameras: dict = {}  # none: lerobot-record sizes its image writers by this
        self._connected = False
        self._signals = pair.ExitSignals()
        self._warned = False

    @property
    def observation_features(self) -> dict:
        return dict.fromkeys(STATE_NAMES, float)

    @property
    def action_features(self) -> dict:
        return dict.fromkeys(STATE_NAMES, float)

    @property
    def is_connected(self) -> bool:
        return self._connected

    @property
    def is_calibrated(self) -> bool:
        # the simulator needs none; a Touch is checked (hdCheckCalibration) before force is on
        return True

    def connect(self, calibrate: bool = True) -> None:
        if self._connected:
            raise RuntimeError(f"{self} is already connected")
        self._signals.install()
        try:
            with pair.one_line_exit():  # a device not found, not calibrated, not at rest: one line, exit 2
                pair.attach(self.config.pair, "robot", self.config.device, self.config.settings())
        except BaseException:
            self._signals.release()
            raise
        self._connected = True

    def calibrate(self) -> None:
        logging.info(
            "touch_slave: nothing to calibrate here; calibrate a Touch in Touch_Diagnostic (inkwell)"
        )

    def configure(self) -> None:
        pass  # gains, observers and limits are bilateral-il's ControllerConfig, stored in every record

    def _session(self) -> pair.PairSession:
        if not self._connected:
            raise RuntimeError(f"{self} is not connected")
        session = pair.session_of(self.config.pair)
        if session is None:
            raise UserError(
                f"touch_slave runs under 4ch bilateral control with a touch_master teleoperator of pair "
                f"{self.config.pair!r}; autonomous runs go through bilateral-il run (docs/lerobot.md)"
            )
        if not session.running and not self._warned:
            self._warned = True
            logging.warning("touch_slave: the pair's duration_s (%g s) is over: motors off, the state "
                            "stays the last one", self.config.duration_s)  # fmt: skip
        return session

    def get_observation(self) -> dict[str, float]:
        return pair.state_dict(self._session().latest()["observation.state"])

    def send_action(self, action: dict[str, float]) -> dict[str, float]:
        """The slave follows the master in the 1 kHz tick (4ch law), not this frame-rate action:
        returns the master state the tick used last, which is what the slave was driven with."""
        missing = [n for n in STATE_NAMES if n not in action]
        if missing:
            raise ValueError(f"touch_slave action lacks {missing}")
        return pair.state_dict(self._session().latest()["action"])

    def disconnect(self) -> None:
        if not self._connected:
            return
        try:
            pair.detach(self.config.pair, "robot")
        finally:
            self._connected = False
            self._signals.release()
