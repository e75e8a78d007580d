"""Per-run metrics from ground truth: loose and strict success, fidelity, variances, amplitudes.

Pure functions of a run's record and metadata (:func:`run_metrics`), below the runner's
layer so that every task's judge can build on them (docs/tasks.md); re-exported by
:mod:`bilateral_il.execution.outputs`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from bilateral_il.evaluation.fidelity import Reference, nearest_reference, strict_success
from bilateral_il.evaluation.metrics import amplitude_and_mean, first_touchdown_index, success, variances
from bilateral_il.signals import CONTROL_PERIOD_S, STEPS_PER_POLICY
from bilateral_il.task import DrawingTask


def policy_ticks(record: dict[str, np.ndarray], period_steps: int = STEPS_PER_POLICY) -> np.ndarray:
    """Frames at which a prediction Ŝ applies and both S_res and Ŝ exist (for eqs. 16–18).

    The policy step at frame ``k`` (a multiple of the policy period P, default 20) reads
    S_res of frame ``k − 1`` and predicts the state P ms later, frame ``k + P − 1``; the
    runner records that prediction in ``prediction.slave`` from frame ``k + P − 1`` on.
    These are the frames ``P j + P − 1``: each
    pairs S_res[t] with the Ŝ made one policy step earlier for the same instant t, which
    is also the pair the fb command compares (eqs. 12–14).
    """
    s_hat = np.asarray(record["prediction.slave"])
    idx = np.arange(period_steps - 1, len(s_hat), period_steps)
    return idx[np.all(np.isfinite(s_hat[idx]), axis=1)]


#: Bumped when :func:`run_metrics` changes; reproduce recomputes older results from records.
#: 3: Ŝ[t] paired with S_res[t] (was Ŝ[t + 20 ms]); strict success and fidelity.
#: 4: ``variances_hold``: the same V for "S_res 20 ms earlier" as the prediction.
METRICS_VERSION = 4


def stop_index(result: Any) -> int | None:
    """Frame at which a stopped run ended (eqs. 16–18's T), None if it ran to the end."""
    stop_s = result.meta.get("stop_time_s")
    if result.stop_reason and stop_s is not None:
        return int(round(stop_s / CONTROL_PERIOD_S))
    return None


def run_metrics(result: Any, task: DrawingTask, references: Mapping[float, Reference] | None = None) -> dict:
    """Loose and strict success (from ground truth), fidelity, variances Ŝ–S_res, θ1/τ1 amplitude.

    ``success`` / ``reason`` are the strict rule when ``references`` (the demonstrations'
    :class:`~bilateral_il.evaluation.fidelity.Reference` per training height) are given,
    else the loose one; ``loose`` and ``strict`` hold both verdicts, ``fidelity`` the figures
    against the nearest training height.
    """
    rec = result.record
    ok = success(rec, task, result.stop_reason)
    loose = ok.to_dict()
    out: dict = {"success": ok.success, "reason": ok.reason, "loose": loose,
                 **{k: v for k, v in loose.items() if k not in ("success", "reason")}}  # fmt: skip
    end = stop_index(result)
    if references:
        height = float(result.meta.get("paper_height_mm", np.nan))
        ref = nearest_reference(references, height)
        strict = strict_success(rec, ref, task, result.stop_reason, end)
        out["strict"] = strict.to_dict()
        out["fidelity"] = strict.fidelity.to_dict()
        out["success"], out["reason"] = strict.success, strict.reason
    else:
        out["strict"] = out["fidelity"] = None
    ticks = policy_ticks(rec, int(result.meta.get("policy_period_steps", STEPS_PER_POLICY)))
    if end is not None:
        ticks = ticks[ticks < end]  # paper eqs. 16-18: T is the step the operation ended
    if len(ticks):
        out["variances"] = variances(rec["observation.state"][ticks], rec["prediction.slave"][ticks]).tolist()
        # the V of "repeat the state one policy step earlier": near V, the model predicts the
        # channel no better than holding its current value (docs/evaluation.md, Table III)
        held = ticks[ticks >= STEPS_PER_POLICY]
        out["variances_hold"] = (
            variances(
                rec["observation.state"][held], rec["observation.state"][held - STEPS_PER_POLICY]
            ).tolist()
            if len(held)
            else None
        )
    else:
        out["variances"] = out["variances_hold"] = None
    s = rec["observation.state"]
    td = first_touchdown_index(rec, task) or 0
    for name, col in (("theta1", 0), ("tau1", 6)):
        x = s[:, col]
        x = x[np.isfinite(x)]
        amp, mean = amplitude_and_mean(x) if x.size else (None, None)
        out[f"{name}_amplitude"], out[f"{name}_mean"] = amp, mean
        # from the first touchdown on, as amplitude_difference reads the training data
        x = s[td:, col]
        x = x[np.isfinite(x)]
        amp, mean = amplitude_and_mean(x) if x.size else (None, None)
        out[f"{name}_amplitude_drawing"], out[f"{name}_mean_drawing"] = amp, mean
    return out
