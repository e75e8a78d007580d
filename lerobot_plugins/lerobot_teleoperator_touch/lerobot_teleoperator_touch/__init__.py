"""The master Touch as a LeRobot 0.4.4 teleoperator (``--teleop.type=touch_master``; docs/lerobot.md).

The other half of ``lerobot_robot_touch``'s pair (same ``pair`` name): ``get_action`` is the
master state M = [θ_m, ω_m, τ_res_m] of the latest 1 kHz tick, and the force the operator
feels, the master's motor torque of the 4ch law, is ``feedback_features``.
"""

from __future__ import annotations

from lerobot_teleoperator_touch.touch_master import TouchMaster, TouchMasterConfig

__all__ = ["TouchMaster", "TouchMasterConfig"]
