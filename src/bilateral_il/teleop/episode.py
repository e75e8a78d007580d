"""Summaries and outputs of teleoperated episodes, shared by ``teleop`` and ``collect``."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bilateral_il.evaluation.metrics import bilateral_metrics, first_touchdown_index, success
from bilateral_il.task import DrawingTask

#: The 4ch figures a demonstration must reach (the foundation issue, 45 mm, 13 s).
GOALS = {
    "sync_position_rms_rad": ("<", 0.01),
    "force_sum_ratio": ("<", 0.2),
    "rfob_rel_error": ("<", 0.15),
    "contact_fraction": (">", 0.9),
}


def closest_approach_mm(record: dict[str, np.ndarray], task: DrawingTask) -> dict[str, float]:
    """Closest in-contact distance (mm) of the pen tip to A and to B over the episode."""
    tip = record["truth.pen_tip_m"][:, :2]
    touching = record["truth.contact_force_n"][:, 0] > task.contact_force_min_n
    out = {}
    for name, point in (("a", task.point_a_m), ("b", task.point_b_m)):
        d = np.linalg.norm(tip - point, axis=1)
        d = d[touching]
        out[f"closest_{name}_mm"] = float(d.min() * 1e3) if d.size else None
    return out


def summarize(record: dict[str, np.ndarray], task: DrawingTask) -> dict:
    """The metrics of one demonstration: 4ch figures, success, goals met."""
    td = first_touchdown_index(record, task)
    metrics = bilateral_metrics(record, td, task)
    result = success(record, task)
    metrics.update(closest_approach_mm(record, task))
    goals = {}
    for name, (op, limit) in GOALS.items():
        v = metrics.get(name)
        goals[name] = bool(v is not None and (v < limit if op == "<" else v > limit))
    return {
        "metrics": metrics,
        "success": result.success,
        "reason": result.reason,
        "passes_a": result.passes_a,
        "passes_b": result.passes_b,
        "strokes": result.strokes,
        "goals_met": goals,
        "all_goals_met": bool(all(goals.values()) and result.success),
    }


def write_plots(record: dict[str, np.ndarray], out_dir: Path, label: str, task: DrawingTask) -> list[Path]:
    """θ1/τ1 of master and slave, all joints, and the pen trace with A and B."""
    from bilateral_il.plots import plot_joints, plot_pen_trace, plot_theta1_tau1

    return [
        plot_theta1_tau1([record], [label], out_dir / "theta1_tau1.png", title=label),
        plot_joints([record], [label], out_dir / "joints.png", title=label),
        plot_pen_trace([record], [label], out_dir / "pen_trace.png", task=task, title=label),
    ]
