"""How far inside the strict rule a run drew: the margin of each criterion, and of the run.

The strict rule (:class:`~bilateral_il.evaluation.fidelity.StrictCriteria`) is a set of
thresholds; a run passes or fails. Checkpoint selection with a dozen runs cannot tell, from
pass/fail alone, a candidate whose closed loop settles at 1.14× the demonstrated θ1 amplitude
(it passes, but the next height may take it over +15 %) from one at 1.02×. The margin reads the
same figures continuously: for every criterion, the distance from the threshold in units of the
distance between the demonstrations' own value and the threshold, so

* 1: the run is where the demonstrations are (amplitude and period ratio 1, the demonstrated
  stroke rate, in contact all the time, a pass every half period, force at the top of the
  demonstrations' range or below);
* 0: on the threshold; < 0: beyond it (the criterion fails).

A run's margin is the smallest of its criteria, clipped to [−1, 1]; a safety stop, no touchdown
or a ratio that could not be measured gives −1. ``run_margin(row) >= 0`` exactly when every
criterion below passes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from bilateral_il.evaluation.fidelity import StrictCriteria

#: The longest pause of a steady swing: a pass through A or B every half period.
STEADY_GAP_PERIODS = 0.5


def _finite(x: Any) -> bool:
    return x is not None and isinstance(x, (int, float)) and math.isfinite(x)


def criterion_margins(
    fidelity: Mapping[str, Any], criteria: StrictCriteria | None = None
) -> dict[str, float]:
    """The margin of each measured criterion of one run (``fidelity``: a judge row's
    ``"fidelity"``); a criterion whose figure is missing or not finite gets −1."""
    c = criteria or StrictCriteria()

    def two_sided(key: str, tol: float) -> float:
        r = fidelity.get(key)
        return 1.0 - abs(r - 1.0) / tol if _finite(r) else -1.0

    def at_least(key: str, threshold: float) -> float:  # 1 at a ratio of 1 (or above), 0 at the threshold
        r = fidelity.get(key)
        return min(1.0, (r - threshold) / (1.0 - threshold)) if _finite(r) else -1.0

    def at_most(key: str, threshold: float, nominal: float) -> float:  # 1 at nominal or below, 0 at threshold
        r = fidelity.get(key)
        return min(1.0, (threshold - r) / (threshold - nominal)) if _finite(r) else -1.0

    return {
        "amplitude": two_sided("theta1_amplitude_ratio", c.amplitude_tolerance),
        "period": two_sided("theta1_period_ratio", c.period_tolerance),
        "strokes": at_least("stroke_ratio", c.min_stroke_ratio),
        "contact": at_least("contact_fraction", c.min_contact_fraction),
        "gap": at_most("max_gap_periods", c.max_gap_periods, STEADY_GAP_PERIODS),
        "force": at_most("force_p99_ratio", c.max_force_ratio, 1.0),
    }


def run_margin(row: Mapping[str, Any], criteria: StrictCriteria | None = None) -> float:
    """The margin of one run (a judge row with ``"fidelity"`` and ``"strict"``), in [−1, 1]."""
    failed = set((row.get("strict") or {}).get("failed") or ())
    fid = row.get("fidelity")
    if not fid or failed & {"safety_stop", "no_touchdown"}:
        return -1.0
    m = min(criterion_margins(fid, criteria).values())
    return float(max(-1.0, min(1.0, m)))
