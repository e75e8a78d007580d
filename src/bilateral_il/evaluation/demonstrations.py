"""What a demonstration did: its 4ch figures against the goals, success and closest approaches.

Pure functions of a record (below the loops' layer, so that a task's summary can build on
them: docs/tasks.md); re-exported by :mod:`bilateral_il.teleop.episode`.
"""

from __future__ import annotations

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
