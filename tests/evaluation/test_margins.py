"""Margins to the strict rule (issue 24): 1 where the demonstrations are, 0 on a threshold,
negative exactly when a criterion fails; the race can rank by them."""

from __future__ import annotations

import numpy as np
import pytest

from bilateral_il.evaluation.fidelity import StrictCriteria
from bilateral_il.evaluation.margins import criterion_margins, run_margin
from bilateral_il.experiments import selection as sel
from bilateral_il.experiments.selection import Selection, race
from bilateral_il.tasks import get_task

DEMO_LIKE = {"theta1_amplitude_ratio": 1.0, "theta1_period_ratio": 1.0, "stroke_ratio": 1.0,
             "contact_fraction": 1.0, "max_gap_periods": 0.5, "force_p99_ratio": 0.8}  # fmt: skip


def _row(**fid):
    return {"fidelity": {**DEMO_LIKE, **fid}, "strict": {"failed": []}}


def test_a_run_like_the_demonstrations_has_margin_one_and_each_threshold_margin_zero() -> None:
    c = StrictCriteria()
    assert run_margin(_row()) == 1.0
    on_threshold = {
        "amplitude": {"theta1_amplitude_ratio": 1 + c.amplitude_tolerance},
        "period": {"theta1_period_ratio": 1 - c.period_tolerance},
        "strokes": {"stroke_ratio": c.min_stroke_ratio},
        "contact": {"contact_fraction": c.min_contact_fraction},
        "gap": {"max_gap_periods": c.max_gap_periods},
        "force": {"force_p99_ratio": c.max_force_ratio},
    }
    for name, fid in on_threshold.items():
        m = criterion_margins({**DEMO_LIKE, **fid})
        assert m[name] == pytest.approx(0.0, abs=1e-12), name
        assert all(v == 1.0 for k, v in m.items() if k != name), name
    # halfway to the amplitude threshold: margin one half; a stop or no figure: -1
    assert run_margin(_row(theta1_amplitude_ratio=1 - c.amplitude_tolerance / 2)) == pytest.approx(0.5)
    assert run_margin({"fidelity": DEMO_LIKE, "strict": {"failed": ["safety_stop"]}}) == -1.0
    assert run_margin(_row(theta1_period_ratio=None)) == -1.0
    assert run_margin(_row(theta1_amplitude_ratio=3.0)) == -1.0  # clipped


def test_the_margins_sign_is_the_strict_verdict_of_every_criterion() -> None:
    c = StrictCriteria()
    rng = np.random.default_rng(0)
    for _ in range(2000):
        u = rng.uniform
        fid = {"theta1_amplitude_ratio": u(0.7, 1.3), "theta1_period_ratio": u(0.8, 1.2),
               "stroke_ratio": u(0.6, 1.3), "contact_fraction": u(0.8, 1.0),
               "max_gap_periods": u(0.4, 1.0), "force_p99_ratio": u(0.5, 2.0)}  # fmt: skip
        passes = (abs(fid["theta1_amplitude_ratio"] - 1) <= c.amplitude_tolerance
                  and abs(fid["theta1_period_ratio"] - 1) <= c.period_tolerance
                  and fid["stroke_ratio"] >= c.min_stroke_ratio
                  and fid["contact_fraction"] >= c.min_contact_fraction
                  and fid["max_gap_periods"] <= c.max_gap_periods
                  and fid["force_p99_ratio"] <= c.max_force_ratio)  # fmt: skip
        assert (run_margin({"fidelity": fid, "strict": {"failed": []}}) >= 0) == passes, fid


def test_tasks_with_their_own_judge_have_no_margin_unless_they_define_one() -> None:
    assert get_task("arcs").margin(_row()) == 1.0
    assert get_task("wipe").margin(_row()) is None
    assert get_task("letter").margin(_row()) is None


class _Swing:
    """A candidate whose closed loop settles at amplitude ``amp``; ``miss``: it stalls in the
    first run of the first height (a gap) for each command."""

    kind = "act"

    def __init__(self, amp: float, miss: bool) -> None:
        self.amp, self.miss = amp, miss


def _rows(policy, selection, references, seeds):
    rows = []
    for c in ("conv", "fb"):
        for h in selection.heights_mm:
            for s in seeds:
                fail = policy.miss and h == selection.heights_mm[0] and s == seeds[0]
                rows.append({"success": not fail, "command": c,
                             "fidelity": {**DEMO_LIKE, "theta1_amplitude_ratio": policy.amp,
                                          **({"max_gap_periods": 1.2} if fail else {})},
                             "strict": {"failed": ["gap"] if fail else []}})  # fmt: skip
    return rows


def test_the_margin_rule_prefers_the_candidate_drawing_like_the_demonstrations(monkeypatch) -> None:
    """A candidate at 1.14x passes every selection run on the edge of the +15 % amplitude
    threshold; one at 1.00x misses a run now and then. Counting picks the first, the margin the
    second; both records carry the mean margin."""
    monkeypatch.setattr(sel, "closed_loop_rows_many", lambda pols, *a: [_rows(p, *a) for p in pols])
    cands = [("edge", _Swing(1.14, False)), ("centre", _Swing(1.0, True))]
    best, records = race(cands, Selection(runs_per_height=2), references=None)
    assert best == 0 and records[0]["strict_successes"] > records[1]["strict_successes"]
    best, records = race(cands, Selection(runs_per_height=2, rule="margin"), references=None)
    assert best == 1, records
    assert records[1]["score"] == records[1]["margin"] > records[0]["margin"] > 0
    with pytest.raises(Exception, match="rule"):
        Selection(rule="votes")
