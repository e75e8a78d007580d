"""The paper's reported numbers as data (Tables I, II, III and the success rates of Sec. IV-D).

Transcribed from ``seed/000_02577cb3329aebc4.txt`` (Hayashi et al.). Model names are the
package's policy kinds (``"s2m"``, ``"sm2sm"``, ``"s2sm"``); ``n`` is the autoregression
number (None for S2M, which has none); heights are in mm.

Two inconsistencies inside the paper are kept as printed, not corrected:

- Sec. IV-D says the SM2SM success rate was 76.7 % (23 of 30), but Table II marks only
  22 of SM2SM's 30 cells ✓ (73.3 %). :data:`SUCCESS_RATE_TEXT` holds the text's number,
  :func:`table_ii_success_rate` counts the table.
- Eq. 22 defines ``V_total^ratio`` as the *sum* of the three ratios, but every row of
  Table III prints their *mean* (see :attr:`VarianceRatios.mean`).
"""

from __future__ import annotations

from dataclasses import dataclass

from bilateral_il.evaluation.metrics import VarianceRatios

__all__ = [
    "COMMANDS",
    "HEIGHTS_MM",
    "MODELS",
    "N_VALUES",
    "SUCCESS_RATE_TEXT",
    "TABLE_I",
    "TABLE_II",
    "TABLE_II_COLUMNS",
    "TABLE_III",
    "TrainTimeRow",
    "paper_cell",
    "table_ii_success_rate",
]

MODELS = ("s2m", "s2sm", "sm2sm")
N_VALUES = (1, 5, 10)
COMMANDS = ("conv", "fb")
#: Test heights of Table II and III, in the table's row order (mm).
HEIGHTS_MM = (70.0, 55.0, 45.0, 31.0, 19.0)


@dataclass(frozen=True)
class TrainTimeRow:
    """One row of Table I."""

    model: str
    n: int | None
    epochs: int
    time_s: float
    time_text: str
    """As printed, e.g. ``"6min34seconds"``."""


#: Table I (``tab:traintime``): training time and epochs (Ryzen 7 3700X, RTX 2080).
TABLE_I: tuple[TrainTimeRow, ...] = (
    TrainTimeRow("s2m", None, 1000, 6 * 60 + 34, "6min34seconds"),
    TrainTimeRow("sm2sm", 1, 1000, 6 * 60 + 45, "6min45seconds"),
    TrainTimeRow("sm2sm", 5, 3000, 19 * 60 + 53, "19min53seconds"),
    TrainTimeRow("sm2sm", 10, 4000, 26 * 60 + 30, "26min30seconds"),
    TrainTimeRow("s2sm", 1, 1000, 7 * 60 + 1, "7min1seconds"),
    TrainTimeRow("s2sm", 5, 3000, 20 * 60 + 9, "20min9seconds"),
    TrainTimeRow("s2sm", 10, 4000, 26 * 60 + 25, "26min25seconds"),
)

#: Table II's 13 columns in print order: (model, n, command).
TABLE_II_COLUMNS: tuple[tuple[str, int | None, str], ...] = (("s2m", None, "conv"),) + tuple(
    (model, n, cmd) for model in ("s2sm", "sm2sm") for n in N_VALUES for cmd in COMMANDS
)

# Table II (``tab:allresult``) as printed, one string per height, one mark per column of
# TABLE_II_COLUMNS: "Y" = ✓ (success), "-" = failure.
_TABLE_II_ROWS: dict[float, str] = {
    70.0: "YYYYYYY" "YYYY--",
    55.0: "YYYYYYY" "YYYY--",
    45.0: "YYYYYYY" "YYYYY-",
    31.0: "YYYYYYY" "YYY-YY",
    19.0: "YYYYYYY" "-YY-YY",
}  # fmt: skip

#: Table II: success (True = ✓) per (height_mm, model, n, command).
TABLE_II: dict[tuple[float, str, int | None, str], bool] = {
    (h, *col): mark == "Y"
    for h, row in _TABLE_II_ROWS.items()
    for col, mark in zip(TABLE_II_COLUMNS, row, strict=True)
}

#: Success rates per model as stated in the text of Sec. IV-D.
SUCCESS_RATE_TEXT: dict[str, float] = {"s2m": 1.0, "s2sm": 1.0, "sm2sm": 0.767}


def paper_cell(height_mm: float, model: str, n: int | None, command: str) -> bool | None:
    """Table II's mark for a cell: True (✓), False (−) or None if the paper has no such cell."""
    return TABLE_II.get((float(height_mm), model, None if model == "s2m" else n, command))


def table_ii_success_rate(model: str) -> tuple[int, int]:
    """(successes, cells) of ``model`` counted in Table II."""
    marks = [ok for (_, m, _, _), ok in TABLE_II.items() if m == model]
    return sum(marks), len(marks)


#: Table III (``tab:var``): variance ratios of S2SM per (n, height_mm). ``total`` here is the
#: printed V_total column, i.e. the mean of the three ratios (see the module docstring).
TABLE_III: dict[tuple[int, float], VarianceRatios] = {
    (n, h): VarianceRatios(theta=t, omega=o, tau=q, total=3.0 * tot)
    for (n, h), (t, o, q, tot) in {
        (1, 70.0): (2.03, 1.20, 2.08, 1.77),
        (1, 55.0): (10.86, 1.32, 7.53, 6.57),
        (1, 45.0): (2.05, 1.07, 3.32, 2.15),
        (1, 31.0): (1.40, 1.07, 2.94, 1.80),
        (1, 19.0): (2.91, 1.99, 6.03, 3.64),
        (5, 70.0): (1.46, 0.71, 0.83, 1.00),
        (5, 55.0): (1.11, 0.71, 0.65, 0.82),
        (5, 45.0): (0.93, 0.70, 0.86, 0.83),
        (5, 31.0): (1.77, 0.80, 1.32, 1.30),
        (5, 19.0): (1.36, 1.06, 1.33, 1.25),
        (10, 70.0): (1.49, 1.12, 1.51, 1.37),
        (10, 55.0): (1.04, 1.07, 1.00, 1.04),
        (10, 45.0): (1.09, 1.09, 0.98, 1.05),
        (10, 31.0): (0.95, 1.31, 0.98, 1.08),
        (10, 19.0): (0.93, 0.95, 2.41, 1.43),
    }.items()
}
"""``TABLE_III[(n, h)].mean`` is the printed V_total; ``.total`` is 3× it (eq. 22's sum)."""
