"""reproduce never stores a loose verdict as strict (issue 20: no silent fallback)."""

from __future__ import annotations

import pytest

from bilateral_il.errors import UserError
from bilateral_il.experiments.reproduce import require_strict


def _row(strict: bool | None) -> dict:
    loose = {"success": True, "reason": "passed A and B"}
    return {"success": True, "reason": "ok", "loose": loose,
            "strict": None if strict is None else {"success": strict, "failed": []}}  # fmt: skip


def test_runs_with_a_strict_verdict_pass():
    require_strict([_row(True), _row(False)], "runs/s2sm-n5-s0-fb")


def test_a_run_judged_by_the_loose_rule_is_refused_naming_the_batch():
    """run_metrics without references puts the loose verdict in "success" and None in "strict"."""
    with pytest.raises(UserError, match=r"runs/s2sm-n5-s0-fb: 1 of 2 runs have no strict verdict"):
        require_strict([_row(True), _row(None)], "runs/s2sm-n5-s0-fb")
