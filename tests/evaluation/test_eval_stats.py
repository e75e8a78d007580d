"""Wilson score intervals for success rates."""

from __future__ import annotations

import pytest

from bilateral_il.evaluation.stats import wilson_interval


@pytest.mark.parametrize(
    ("k", "n", "lo", "hi"),
    [(10, 10, 0.7225, 1.0), (0, 10, 0.0, 0.2775), (8, 10, 0.4902, 0.9433), (15, 30, 0.3315, 0.6685)],
)
def test_wilson_matches_the_textbook_values(k, n, lo, hi):
    got = wilson_interval(k, n)
    assert got == pytest.approx((lo, hi), abs=5e-4)


def test_wilson_narrows_with_more_runs_and_rejects_bad_counts():
    a, b = wilson_interval(8, 10), wilson_interval(80, 100)
    assert b[1] - b[0] < a[1] - a[0]
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson_interval(11, 10)
