"""The slave Touch as a LeRobot 0.4.4 robot (``--robot.type=touch_slave``; docs/lerobot.md).

A thin layer over :mod:`bilateral_il.teleop.pair`: the slave and the master
(``lerobot_teleoperator_touch``) are one pair under 4ch bilateral control, and the law runs in
bilateral-il's C tick at 1 kHz (on a C thread for ``sim-realtime``, in OpenHaptics' servo loop
for ``touch``); LeRobot's loop, at the dataset's fps, only reads the latest state. The pair
starts when both the robot and the teleoperator are connected, and the first disconnect ends
it with the motors off.
"""

from __future__ import annotations

from lerobot_robot_touch.touch_slave import TouchSlave, TouchSlaveConfig

__all__ = ["TouchSlave", "TouchSlaveConfig"]
