"""Tallies of the reproduction's runs: grouping, rates, Table III, and number formatting.

Shared by the agreement sentences (:mod:`.agreement`) and the report's sections
(:mod:`.report`). A group of runs is a :class:`_Tally` of strict and loose outcomes; a cell
of ours is ✓ when at least :data:`CELL_SUCCESS_RATE` of its runs succeeded. :func:`table_iii`
is the one computation of the S2SM conv/fb variance ratios (Table III).
"""

from __future__ import annotations

import math
import warnings
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bilateral_il.evaluation import paper
from bilateral_il.evaluation.metrics import VarianceRatios, variance_ratios
from bilateral_il.evaluation.stats import CELL_SUCCESS_RATE, wilson_interval
from bilateral_il.experiments.results import ReproductionResults, RunCell, TrainRow, table_n

MODEL_LABEL = {"s2m": "S2M", "s2sm": "S2SM", "sm2sm": "SM2SM", "act": "ACT", "lerobot_act": "LeRobot ACT"}
MARK = {True: "✓", False: "−", None: "n/a"}


def _ok(x: Any) -> bool:
    return (
        x is not None
        and not isinstance(x, bool)
        and isinstance(x, int | float | np.integer | np.floating)
        and math.isfinite(float(x))
    )


def _f(x: Any, digits: int = 2) -> str:
    return f"{x:.{digits}f}" if _ok(x) else "—"


def _g(x: Any) -> str:
    return f"{x:.3g}" if _ok(x) else "—"


def _time(seconds: float | None) -> str:
    if not _ok(seconds):
        return "—"
    m, s = divmod(round(float(seconds)), 60)
    h, m = divmod(m, 60)
    if h:
        return f"{h} h {m:02d} min"
    return f"{m} min {s:02d} s" if m else f"{float(seconds):.1f} s"


def _n_label(model: str, n: int | None) -> str:
    """ "N=5"; ACT's number is its chunk size: "k=10"."""
    return "" if n is None else f"{'k' if model in ('act', 'lerobot_act') else 'N'}={n}"


def _col_label(model: str, n: int | None, command: str) -> str:
    return (
        MODEL_LABEL.get(model, model) + ("" if n is None else f" {_n_label(model, n)}") + f" {command}"
    ).strip()


def _heights(hs: Iterable[float]) -> str:
    return ", ".join(f"{h:g}" for h in hs) + " mm"


def _interval(k: int, n: int) -> str:
    lo, hi = wilson_interval(k, n)
    return f"[{lo:.2f}–{hi:.2f}]"


def _rate(k: int, n: int) -> str:
    """``"9/10 [0.60–0.98]"``: successes, runs and the 95 % Wilson interval."""
    return f"{k}/{n} {_interval(k, n)}" if n else "—"


def _rate_pct(k: int, n: int) -> str:
    """``"9/10 (90 %, 95 % CI 60–98 %)"``, for sentences."""
    if not n:
        return "no runs"
    lo, hi = wilson_interval(k, n)
    return f"{k}/{n} ({100 * k / n:.0f} %, 95 % CI {100 * lo:.0f}–{100 * hi:.0f} %)"


def _is_ok_rate(k: int, n: int) -> bool:
    """A cell of ours is ✓ when at least CELL_SUCCESS_RATE of its runs succeeded."""
    return n > 0 and k / n >= CELL_SUCCESS_RATE - 1e-12


def _rate_class(k: int, n: int) -> str:
    """CSS class of a rate cell: ``rate r0`` (0 %) … ``rate r10`` (100 %), ``rate rnone``."""
    return f"rate r{int(math.floor(10 * k / n + 1e-9))}" if n else "rate rnone"


def _num(x: float) -> str:
    """A number for people: integers as such, else 4 significant digits."""
    x = float(x)
    if not math.isfinite(x):
        return "—"
    if x == round(x) and abs(x) < 1e9:
        return f"{x:.0f}" if abs(x) >= 1 or x == 0 else f"{x:g}"
    return f"{x:.4g}"


# --------------------------------------------------------------------------- aggregation


def _loose_of(c: RunCell) -> bool | None:
    if c.loose is not None:
        return bool(c.loose)
    loose = c.metrics.get("loose") if isinstance(c.metrics, Mapping) else None
    if isinstance(loose, Mapping) and loose.get("success") is not None:
        return bool(loose["success"])
    return None


def _protocol_cells(results: ReproductionResults, protocol: str) -> list[RunCell]:
    return [c for c in results.run_cells if (c.protocol or "test") == protocol]


@dataclass
class _Tally:
    """Strict and loose outcomes of a group of runs."""

    strict: list[bool] = field(default_factory=list)
    loose: list[bool] = field(default_factory=list)
    """Only runs whose loose verdict is known."""
    cells: list[RunCell] = field(default_factory=list)

    def add(self, c: RunCell) -> None:
        self.cells.append(c)
        self.strict.append(bool(c.success))
        lo = _loose_of(c)
        if lo is not None:
            self.loose.append(lo)

    @property
    def k(self) -> int:
        return sum(self.strict)

    @property
    def n(self) -> int:
        return len(self.strict)

    @property
    def k_loose(self) -> int:
        return sum(self.loose)

    @property
    def n_loose(self) -> int:
        return len(self.loose)

    @property
    def ok(self) -> bool:
        return _is_ok_rate(self.k, self.n)

    @property
    def ok_loose(self) -> bool | None:
        return _is_ok_rate(self.k_loose, self.n_loose) if self.n_loose else None


def _tally(cells: Iterable[RunCell], key) -> dict[Any, _Tally]:
    out: dict[Any, _Tally] = {}
    for c in cells:
        out.setdefault(key(c), _Tally()).add(c)
    return out


def _model_rates(cells: Iterable[RunCell]) -> dict[str, _Tally]:
    return _tally(cells, lambda c: c.model)


def _cell_key(c: RunCell) -> tuple[str, int | None, str, float]:
    return (c.model, table_n(c.model, c.n), c.command, float(c.height_mm))


def _col_key(c: RunCell) -> tuple[str, int | None, str]:
    return (c.model, table_n(c.model, c.n), c.command)


def _columns(cells: Iterable[RunCell]) -> list[tuple[str, int | None, str]]:
    """Table II's columns that we ran, then any extra columns, in a stable order."""
    ran = {_col_key(c) for c in cells}
    cols = [c for c in paper.TABLE_II_COLUMNS if c in ran]
    extra = sorted(ran - set(cols), key=lambda k: (k[0], k[1] or 0, k[2]))
    return cols + extra


def _heights_of(cells: Iterable[RunCell]) -> list[float]:
    hs = {float(c.height_mm) for c in cells}
    ordered = [h for h in paper.HEIGHTS_MM if h in hs]
    return ordered + sorted(hs - set(ordered), reverse=True)


def table_iii(cells: Iterable[RunCell]) -> dict[tuple[int, float], VarianceRatios]:
    """S2SM conv/fb variance ratios per (N, height) on the test protocol (Table III).

    For each (N, height) and command, the per-channel variances of eqs. 16–18 (aligned pairs
    Ŝ[t]–S_res[t], up to a stop; ``metrics["variances"]``) are averaged over every run of
    the cell (all run and training seeds) that has them; the ratios conv/fb of eqs. 19–22
    are taken of those means. A channel's mean skips the runs where it is NaN (no finite
    pair), as :func:`~bilateral_il.evaluation.metrics.variances` skips such frames within a
    run: one run without a prediction does not erase the cell. It is NaN only where no run
    of the cell has it. Ordered by N, then height from high to low (as the paper's table).
    """
    groups: dict[tuple[int, float, str], list[np.ndarray]] = {}
    for c in cells:
        if (c.protocol or "test") != "test" or c.model != "s2sm" or c.n is None:
            continue
        v = c.metrics.get("variances") if isinstance(c.metrics, Mapping) else None
        if v is None:
            continue
        arr = np.asarray(v, dtype=np.float64).reshape(-1)
        if arr.size == 9:
            groups.setdefault((c.n, float(c.height_mm), c.command), []).append(arr)
    out = {}
    for n, h in sorted({(n, h) for n, h, _ in groups}, key=lambda k: (k[0], -k[1])):
        conv, fb = groups.get((n, h, "conv")), groups.get((n, h, "fb"))
        if conv and fb:
            with warnings.catch_warnings():  # an all-NaN channel stays NaN, without a warning
                warnings.simplefilter("ignore", RuntimeWarning)
                out[(n, h)] = variance_ratios(np.nanmean(conv, axis=0), np.nanmean(fb, axis=0))
    return out


def _table_iii(results: ReproductionResults) -> dict[tuple[int, float], VarianceRatios]:
    """The report's Table III: ``results.variance_ratios`` when given (minus dev heights),
    otherwise :func:`table_iii` of the test runs."""
    dev_h = {float(c.height_mm) for c in _protocol_cells(results, "dev")} - {
        float(c.height_mm) for c in _protocol_cells(results, "test")
    }
    if results.variance_ratios:
        return {k: v for k, v in results.variance_ratios.items() if float(k[1]) not in dev_h}
    return table_iii(results.run_cells)


def _pair_signs(results: ReproductionResults) -> dict[tuple[int, float], tuple[int, int]]:
    """Per (N, height): of the conv/fb pairs run with the same training seed and seed, how many
    had V_total (mean of the three ratios) ≥ 1, and how many pairs there were."""
    runs: dict[tuple[int, float, int, int, str], np.ndarray] = {}
    for c in _protocol_cells(results, "test"):
        v = c.metrics.get("variances") if isinstance(c.metrics, Mapping) else None
        if c.model == "s2sm" and v is not None and c.n is not None and len(v) == 9:
            runs[(c.n, float(c.height_mm), c.train_seed, c.seed, c.command)] = np.asarray(v, float)
    out: dict[tuple[int, float], tuple[int, int]] = {}
    for (n, h, ts, s, cmd), v_conv in runs.items():
        if cmd != "conv" or (n, h, ts, s, "fb") not in runs:
            continue
        with np.errstate(divide="ignore", invalid="ignore"):
            r = variance_ratios(v_conv, runs[(n, h, ts, s, "fb")]).mean
        if not _ok(r):
            continue
        k, m = out.get((n, h), (0, 0))
        out[(n, h)] = (k + int(round(r, 2) >= 1.0), m + 1)
    return out


def _paper_better(n: int, h: float) -> bool | None:
    pr = paper.TABLE_III.get((n, h))
    return None if pr is None else round(pr.mean, 2) >= 1.0


def _ours_better(r: VarianceRatios) -> bool | None:
    return round(r.mean, 2) >= 1.0 if _ok(r.mean) else None


def _train_groups(results: ReproductionResults) -> dict[tuple[str, int | None], list[TrainRow]]:
    out: dict[tuple[str, int | None], list[TrainRow]] = {}
    for r in results.train_rows:
        out.setdefault((r.model, table_n(r.model, r.n)), []).append(r)
    order = {(r.model, r.n): i for i, r in enumerate(paper.TABLE_I)}
    return dict(sorted(out.items(), key=lambda kv: (order.get(kv[0], 99), kv[0][0], kv[0][1] or 0)))


def _mean_range(values: Sequence[Any], fmt=_g) -> str:
    vals = [float(v) for v in values if _ok(v)]
    if not vals:
        return "—"
    if len(vals) == 1 or min(vals) == max(vals):
        return fmt(vals[0])
    return f"{fmt(float(np.mean(vals)))} ({fmt(min(vals))}–{fmt(max(vals))})"


def _fid_values(cells: Iterable[RunCell], key: str) -> list[float]:
    out = []
    for c in cells:
        fid = c.metrics.get("fidelity") if isinstance(c.metrics, Mapping) else None
        if isinstance(fid, Mapping) and _ok(fid.get(key)):
            out.append(float(fid[key]))
    return out


def _failed_criteria(cells: Iterable[RunCell]) -> Counter:
    """How many runs failed each strict criterion."""
    count: Counter = Counter()
    for c in cells:
        strict = c.metrics.get("strict") if isinstance(c.metrics, Mapping) else None
        if isinstance(strict, Mapping) and not strict.get("success", True):
            count.update(set(strict.get("failed") or ()))
    return count


def _top_failure(cells: Sequence[RunCell]) -> str:
    count = _failed_criteria(cells)
    if not count:
        return "none" if any(isinstance(c.metrics.get("strict"), Mapping) for c in cells) else "—"
    name, k = max(count.items(), key=lambda kv: (kv[1], kv[0]))
    return f"{name} ({k}/{len(cells)})"
