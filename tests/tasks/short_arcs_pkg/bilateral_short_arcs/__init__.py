"""Short arcs through C and D (yaw ±0.2 rad) on paper at other heights: a task of one's own.

The whole task is the class below: the geometry (where C and D are), the operator's swing
(an amplitude a little beyond ±0.2 rad, as the arcs' 0.36-0.40 rad go beyond A and B at
±0.30 rad), and the heights of the demonstrations and of the dev and test protocols. The
judge, the references and the world are the arcs' (inherited), so ``run`` and ``evaluate``
judge passes through C and D with the arcs' strict rule.
"""

from __future__ import annotations

import dataclasses

from bilateral_il.operator.virtual_operator import OperatorConfig
from bilateral_il.task import DrawingTask
from bilateral_il.tasks import Task


class ShortArcsTask(Task):
    name = "short-arcs"
    description = "draw short arcs through C and D"
    train_heights_mm = (60.0, 30.0)
    dev_heights_mm = (50.0,)
    test_heights_mm = (40.0,)

    def geometry(self) -> DrawingTask:
        return DrawingTask(yaw_a_rad=0.20, yaw_b_rad=-0.20)

    def operator_config(self) -> OperatorConfig:
        return dataclasses.replace(OperatorConfig(), amplitude_rad=(0.25, 0.28))
