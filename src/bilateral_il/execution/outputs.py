"""Per-episode metrics and files of autonomous runs (shared by ``run`` and ``reproduce``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bilateral_il.evaluation.metrics import amplitude_and_mean, success, variances
from bilateral_il.execution.runner import RunResult
from bilateral_il.signals import CONTROL_PERIOD_S, STEPS_PER_POLICY
from bilateral_il.task import DrawingTask


def policy_ticks(record: dict[str, np.ndarray]) -> np.ndarray:
    """Frame indices of the policy steps where both S_res and Ŝ exist (for eqs. 16–18)."""
    s_hat = record["prediction.slave"]
    idx = np.arange(0, len(s_hat), STEPS_PER_POLICY)
    return idx[np.all(np.isfinite(s_hat[idx]), axis=1)]


#: Bumped when :func:`run_metrics` changes; reproduce recomputes older results from records.
METRICS_VERSION = 2


def run_metrics(result: RunResult, task: DrawingTask) -> dict:
    """Success (from ground truth), variances between Ŝ and S_res, θ1/τ1 amplitude and mean."""
    rec = result.record
    ok = success(rec, task, result.stop_reason)
    out = {"success": ok.success, "reason": ok.reason, **{k: v for k, v in ok.to_dict().items()
                                                         if k not in ("success", "reason")}}  # fmt: skip
    ticks = policy_ticks(rec)
    stop_s = result.meta.get("stop_time_s")
    if result.stop_reason and stop_s is not None:
        # paper eqs. 16-18: T is the step at which the autonomous operation ended
        ticks = ticks[ticks < round(stop_s / CONTROL_PERIOD_S)]
    if len(ticks):
        out["variances"] = variances(rec["observation.state"][ticks], rec["prediction.slave"][ticks]).tolist()
    else:
        out["variances"] = None
    s = rec["observation.state"]
    for name, col in (("theta1", 0), ("tau1", 6)):
        x = s[:, col]
        x = x[np.isfinite(x)]
        amp, mean = amplitude_and_mean(x) if x.size else (None, None)
        out[f"{name}_amplitude"], out[f"{name}_mean"] = amp, mean
    return out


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
