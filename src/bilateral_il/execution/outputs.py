"""Per-episode metrics and files of autonomous runs (shared by ``run`` and ``reproduce``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bilateral_il.evaluation.runs import (  # noqa: F401 (re-exported: the runs' metrics)
    METRICS_VERSION,
    policy_ticks,
    run_metrics,
    stop_index,
)
from bilateral_il.execution.runner import RunResult
from bilateral_il.task import DrawingTask


def write_run_outputs(result: RunResult, metrics: dict, out_dir: Path, label: str,
                      task: DrawingTask, plots: bool = True) -> None:  # fmt: skip
    """record.npz, meta.json, summary.json and (optionally) the PNGs, into ``out_dir``."""
    from bilateral_il.io import write_json_atomic

    out_dir.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out_dir / "record.npz", **result.record)
    write_json_atomic(out_dir / "meta.json", result.meta)
    write_json_atomic(out_dir / "summary.json", {"label": label, **metrics})
    if plots:
        from bilateral_il.plots import plot_joints, plot_pen_trace, plot_theta1_tau1

        plot_theta1_tau1([result.record], [label], out_dir / "theta1_tau1.png", title=label)
        plot_joints([result.record], [label], out_dir / "joints.png", title=label)
        plot_pen_trace([result.record], [label], out_dir / "pen_trace.png", task=task, title=label)
