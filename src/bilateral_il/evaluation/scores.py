"""Closed-loop dev scores of runs: how sweeps and checkpoint selection rank policies.

Pure functions over :func:`~bilateral_il.execution.outputs.run_metrics` rows (strict success
and fidelity), shared by ``bilateral-il sweep`` (:mod:`bilateral_il.scaling.sweep`) and the
closed-loop checkpoint selection (:mod:`bilateral_il.experiments.selection`).
"""

from __future__ import annotations

import math

import numpy as np


def closeness(row: dict) -> float:
    """Fidelity of one run (a ``run_metrics`` row) in [0, 1]: the mean of ``exp(−|ln r|)`` over
    the θ1 amplitude, θ1 period and stroke ratios ``r`` to the demonstrations.

    1 for a run that swings like the demonstrations; a missing ratio (no drawing, no
    period) counts 0, and a run that ended in a safety stop scores 0.
    """
    fid = row.get("fidelity")
    if not fid or "safety_stop" in ((row.get("strict") or {}).get("failed") or ()):
        return 0.0
    parts = []
    for key in ("theta1_amplitude_ratio", "theta1_period_ratio", "stroke_ratio"):
        v = fid.get(key)
        parts.append(math.exp(-abs(math.log(v))) if v is not None and np.isfinite(v) and v > 0 else 0.0)
    return float(np.mean(parts))


def dev_score(rows: list[dict]) -> dict[str, float]:
    """The closed-loop dev score of one trial's runs (each a ``run_metrics`` row).

    ``score = k / n + c̄ / (n + 1)``: ``k`` strictly successful runs of ``n``, ``c̄`` the mean
    :func:`closeness` (in [0, 1]). One more strict success always outweighs any fidelity
    difference, and among trials with equal success the more faithful one wins.
    """
    n = len(rows)
    k = sum(bool(r["success"]) for r in rows)
    c = float(np.mean([closeness(r) for r in rows])) if rows else 0.0
    return {"score": k / n + c / (n + 1) if n else 0.0, "strict_successes": k, "runs": n, "closeness": c}
