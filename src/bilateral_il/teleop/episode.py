"""Summaries and outputs of teleoperated episodes, shared by ``teleop`` and ``collect``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bilateral_il.evaluation.demonstrations import (  # noqa: F401 (re-exported)
    GOALS,
    closest_approach_mm,
    summarize,
)
from bilateral_il.task import DrawingTask


def write_plots(record: dict[str, np.ndarray], out_dir: Path, label: str, task: DrawingTask) -> list[Path]:
    """θ1/τ1 of master and slave, all joints, and the pen trace with A and B."""
    from bilateral_il.plots import plot_joints, plot_pen_trace, plot_theta1_tau1

    return [
        plot_theta1_tau1([record], [label], out_dir / "theta1_tau1.png", title=label),
        plot_joints([record], [label], out_dir / "joints.png", title=label),
        plot_pen_trace([record], [label], out_dir / "pen_trace.png", task=task, title=label),
    ]
