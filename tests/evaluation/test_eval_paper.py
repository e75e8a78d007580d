"""The paper's numbers: transcription checks and cross-checks."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from bilateral_il.evaluation import paper

#: The repository's root; the paper's text lies beside it, in ``../shared/seed/`` (as in the
#: team's checkout), unless ``BILATERAL_IL_PAPER_TEXT`` names the file.
REPO = Path(__file__).resolve().parents[2]
_DEFAULT_SEED = REPO.parent / "shared" / "seed" / "000_02577cb3329aebc4.txt"
SEED = Path(os.environ.get("BILATERAL_IL_PAPER_TEXT", _DEFAULT_SEED))


def test_table_i():
    assert len(paper.TABLE_I) == 7
    row = {(r.model, r.n): r for r in paper.TABLE_I}
    assert row[("s2m", None)].time_s == 394 and row[("s2m", None)].epochs == 1000
    assert row[("s2sm", 10)].time_s == 26 * 60 + 25 and row[("s2sm", 10)].epochs == 4000
    assert [row[("sm2sm", n)].epochs for n in (1, 5, 10)] == [1000, 3000, 4000]


def test_table_ii_shape_and_marks():
    assert len(paper.TABLE_II_COLUMNS) == 13
    assert len(paper.TABLE_II) == 13 * 5
    assert paper.paper_cell(70, "sm2sm", 10, "fb") is False
    assert paper.paper_cell(45, "sm2sm", 10, "conv") is True
    assert paper.paper_cell(19, "sm2sm", 1, "conv") is False
    assert paper.paper_cell(31, "sm2sm", 5, "fb") is False
    assert paper.paper_cell(19, "s2m", 5, "conv") is True  # S2M has no N: any N maps to it
    assert paper.paper_cell(19, "s2m", None, "fb") is None  # S2M has no fb


def test_success_rates_against_table_ii():
    assert paper.table_ii_success_rate("s2m") == (5, 5)
    assert paper.table_ii_success_rate("s2sm") == (30, 30)
    assert paper.SUCCESS_RATE_TEXT["s2m"] == 1.0 and paper.SUCCESS_RATE_TEXT["s2sm"] == 1.0
    # The text's 76.7 % is 23 of 30 cells ...
    assert round(23 / 30, 3) == paper.SUCCESS_RATE_TEXT["sm2sm"]
    # ... but Table II as printed marks 22 of SM2SM's 30 cells ✓ (73.3 %): the paper is
    # inconsistent by one cell. Kept as printed; the report shows both numbers.
    assert paper.table_ii_success_rate("sm2sm") == (22, 30)


def test_table_iii_total_is_printed_mean():
    assert len(paper.TABLE_III) == 15
    for (n, h), r in paper.TABLE_III.items():
        # Printed V_total = mean of the three ratios (to the printed 2 decimals), not eq. 22's sum.
        assert r.mean == pytest.approx((r.theta + r.omega + r.tau) / 3, abs=0.011), (n, h)
    assert paper.TABLE_III[(1, 55.0)].theta == 10.86
    assert paper.TABLE_III[(5, 45.0)].mean == pytest.approx(0.83)


@pytest.mark.skipif(not SEED.exists(), reason="paper text not available")
def test_table_ii_matches_paper_text():
    lines = SEED.read_text().splitlines()
    start = next(i for i, s in enumerate(lines) if "label{tab:allresult}" in s)
    rows = {}
    for line in lines[:start]:
        cells = [c.strip() for c in line.replace("\\\\ \\hline", "").split("&")]
        if len(cells) == 14 and re.fullmatch(r"\d+", cells[0]):
            rows[float(cells[0])] = ["checkmark" in c for c in cells[1:]]
    rows = dict(list(rows.items())[-5:])
    assert tuple(rows) == paper.HEIGHTS_MM
    for h, marks in rows.items():
        for col, ok in zip(paper.TABLE_II_COLUMNS, marks, strict=True):
            assert paper.TABLE_II[(h, *col)] is ok, (h, col)
