"""The paper's task (Sec. IV-A): draw arcs through the marked points A and B at a paper height.

Everything here is what the pipeline did before the task interface, unchanged: the
geometry of :class:`~bilateral_il.task.DrawingTask`, the operator's default ranges, the
training heights 70, 45, 19 mm, the dev heights 62, 38, 25 mm and the paper's test heights
70, 55, 45, 31, 19 mm, the strict rule of :mod:`bilateral_il.evaluation.fidelity`.
"""

from __future__ import annotations

from bilateral_il.evaluation.protocols import DEV_HEIGHTS_MM
from bilateral_il.task import TEST_HEIGHTS_MM, TRAIN_HEIGHTS_MM
from bilateral_il.tasks.base import Task, register_task


@register_task
class ArcsTask(Task):
    """Arcs through A and B on paper at an unknown height (the paper's experiment)."""

    name = "arcs"
    description = "draw arcs through A and B"
    train_heights_mm = TRAIN_HEIGHTS_MM
    dev_heights_mm = DEV_HEIGHTS_MM
    test_heights_mm = TEST_HEIGHTS_MM
    sudden_schedules = ("45,31@6", "70,45@6")
