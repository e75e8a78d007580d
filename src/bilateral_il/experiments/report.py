"""The reproduction report: our numbers beside the paper's Tables I–III and amplitude figure.

:func:`write_report` writes ``report.md``, ``report.html`` (self-contained apart from
relative links to PNG files) and ``amplitude_difference.png`` into a folder, each
atomically. Both documents are rendered from one list of blocks, so they always say the
same thing; the HTML adds a colour scale to the success tables and a small script that
marks images that did not load (``data-broken-images`` on ``<body>``).

It opens with headline findings and the "Agreement with the paper" section, both generated
from the numbers. Success is the strict rule (the run drew like the demonstrations,
:mod:`bilateral_il.evaluation.fidelity`); the paper's looser reading (passes A and B) is
shown beside it. A Table II cell of ours (several seeds and training seeds) counts as ✓
when at least :data:`CELL_SUCCESS_RATE` (80 %) of its runs succeeded; rates carry 95 %
Wilson intervals. Table II and III use the test protocol only (``RunCell.protocol ==
"test"``); the dev protocol, where every choice was made, has its own section.
"""

from __future__ import annotations

import html
import math
import os
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bilateral_il.evaluation import paper
from bilateral_il.evaluation.metrics import VarianceRatios, variance_ratios
from bilateral_il.evaluation.stats import CELL_SUCCESS_RATE, wilson_interval
from bilateral_il.io import atomic_path, write_bytes_atomic

__all__ = [
    "AmplitudeRow",
    "CELL_SUCCESS_RATE",
    "ReproductionResults",
    "RunCell",
    "SuddenChangeRow",
    "TrainRow",
    "agreement_statements",
    "headline_findings",
    "plot_amplitude_differences",
    "write_report",
]

MODEL_LABEL = {"s2m": "S2M", "s2sm": "S2SM", "sm2sm": "SM2SM"}
MARK = {True: "✓", False: "−", None: "n/a"}
#: At most this many failed runs are listed with their reasons.
MAX_FAILURES_LISTED = 60
#: Fidelity figures shown per cell: (key of ``Fidelity.to_dict()``, header, digits).
FIDELITY_COLUMNS = (
    ("theta1_amplitude_ratio", "θ1 amplitude ratio", 2),
    ("theta1_period_ratio", "θ1 period ratio", 2),
    ("stroke_ratio", "stroke ratio", 2),
    ("force_mean_n", "mean force (N)", 2),
    ("cycle_rms_rad", "cycle RMS (rad)", 3),
)


# --------------------------------------------------------------------------- results


@dataclass(frozen=True)
class TrainRow:
    """One trained policy (Table I)."""

    model: str
    n: int | None
    """Autoregression number; None for S2M."""
    epochs: int
    wall_time_s: float
    best_val_loss: float
    trivial_val_loss: float
    """Validation loss of the trivial predictor matched to N (hold the window's first state)."""
    val_loss_teacher_forced: float | None = None
    """Teacher-forced (one-step) validation loss of the best checkpoint."""
    trivial_val_loss_one_step: float | None = None
    """"next = current" on the same targets (compare with the teacher-forced loss)."""
    train_seed: int = 0
    """Training seed (weights, split, input noise); a configuration has several."""


@dataclass(frozen=True)
class RunCell:
    """One autonomous episode (a run of a Table II cell)."""

    model: str
    n: int | None
    command: str
    height_mm: float
    seed: int
    success: bool
    """Strict success (:func:`bilateral_il.evaluation.fidelity.strict_success`)."""
    reason: str
    metrics: dict[str, Any] = field(default_factory=dict)
    """Everything :func:`bilateral_il.execution.outputs.run_metrics` returns: ``loose``,
    ``strict``, ``fidelity`` (dicts), ``variances`` (9 floats, aligned Ŝ[t]–S_res[t]), ..."""
    train_seed: int = 0
    """Training seed of the policy that ran."""
    protocol: str = "test"
    """"test" (Table II heights, fresh seeds) or "dev" (dev heights and seeds)."""
    loose: bool | None = None
    """The paper's looser reading: passes A and B alternately (metrics.success)."""


@dataclass(frozen=True)
class AmplitudeRow:
    """|amplitude difference| autonomous − training at 45 mm, N = 5 (figure ``fig:integ``)."""

    model: str
    command: str
    theta1_rad: float
    tau1_nm: float


@dataclass(frozen=True)
class SuddenChangeRow:
    """Runs with the paper height changed during the run (the paper's motivation for S2SM)."""

    model: str
    n: int | None
    command: str
    schedule: str
    """E.g. ``"45,31@6"``: 45 mm, then 31 mm from t = 6 s."""
    successes: int
    """Strict successes."""
    runs: int
    reasons: tuple[str, ...] = ()
    """Failure reasons, one per failed run."""
    loose_successes: int | None = None
    """Successes by the loose rule."""


@dataclass(frozen=True)
class RobustnessRow:
    """One (configuration, command) under one robustness condition (``reproduce --robustness``)."""

    model: str
    n: int | None
    command: str
    condition: str
    """Key of :data:`bilateral_il.experiments.reproduce.ROBUSTNESS_CONDITIONS`."""
    label: str
    successes: int
    """Strict successes (all training seeds, heights and run seeds)."""
    runs: int
    loose_successes: int | None = None
    amplitude_ratio: float | None = None
    """Median θ1 amplitude ratio against the demonstrations (1 = as demonstrated)."""
    period_ratio: float | None = None
    cycle_rms_rad: float | None = None


@dataclass
class ReproductionResults:
    """Everything the report shows. Heights in mm, times in s."""

    train_rows: list[TrainRow] = field(default_factory=list)
    run_cells: list[RunCell] = field(default_factory=list)
    variance_ratios: dict[tuple[int, float], VarianceRatios] = field(default_factory=dict)
    """S2SM variance ratios conv/fb per (N, height_mm) (Table III)."""
    amplitude_differences: list[AmplitudeRow] = field(default_factory=list)
    figure_paths: dict[str, str | os.PathLike[str]] = field(default_factory=dict)
    """Caption → PNG path of trajectory figures to embed."""
    sudden_changes: list[SuddenChangeRow] = field(default_factory=list)
    """Success under a sudden change of the paper height (no table in the paper)."""
    robustness: list[RobustnessRow] = field(default_factory=list)
    """Success and fidelity under model error, link delay, softer and stiffer paper."""
    clips: list[Any] = field(default_factory=list)
    """:class:`~bilateral_il.render.report_clips.ClipRow` s: videos linked from Table II
    (45 mm) and the sudden-change table, paths relative to the report folder."""
    settings: dict[str, Any] = field(default_factory=dict)
    """Preset, seeds, machine, ..."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (tuple keys become ``"N=5,h=45"`` strings)."""
        return {
            "train_rows": [asdict(r) for r in self.train_rows],
            "run_cells": [asdict(r) for r in self.run_cells],
            "variance_ratios": {f"N={n},h={h:g}": r.to_dict() for (n, h), r in self.variance_ratios.items()},
            "amplitude_differences": [asdict(r) for r in self.amplitude_differences],
            "figure_paths": {k: str(v) for k, v in self.figure_paths.items()},
            "sudden_changes": [asdict(r) for r in self.sudden_changes],
            "robustness": [asdict(r) for r in self.robustness],
            "clips": [asdict(c) for c in self.clips],
            "settings": self.settings,
        }


# --------------------------------------------------------------------------- formatting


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


def _col_label(model: str, n: int | None, command: str) -> str:
    return (MODEL_LABEL.get(model, model) + ("" if n is None else f" N={n}") + f" {command}").strip()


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


# --------------------------------------------------------------------------- the document


@dataclass(frozen=True)
class _Cell:
    """A table cell with an HTML class (colour) and tooltip; Markdown shows the text only."""

    text: str
    cls: str = ""
    title: str = ""
    lines: tuple[str, ...] = ()
    """HTML only: the cell as these lines (shorter than ``text`` on one line)."""
    href: str = ""
    """A link (relative to the report), e.g. a clip."""


def _text(c: str | _Cell) -> str:
    return c.text if isinstance(c, _Cell) else c


class _Doc:
    """Blocks rendered to Markdown and to HTML."""

    def __init__(self) -> None:
        self.blocks: list[tuple[str, Any]] = []

    def h(self, level: int, text: str) -> None:
        self.blocks.append(("h", (level, text)))

    def p(self, text: str) -> None:
        self.blocks.append(("p", text))

    def ul(self, items: Sequence[str]) -> None:
        self.blocks.append(("ul", list(items)))

    def table(self, header: Sequence[str], rows: Sequence[Sequence[str | _Cell]], cls: str = "") -> None:
        self.blocks.append(("table", (list(header), [list(r) for r in rows], cls)))

    def img(self, src: str, caption: str) -> None:
        self.blocks.append(("img", (src, caption)))

    def video(self, src: str, caption: str) -> None:
        """A clip: HTML ``<video>`` (loaded when played), Markdown a link."""
        self.blocks.append(("video", (src, caption)))

    def legend(self) -> None:
        """The colour scale of rate cells (HTML only; Markdown cells carry ✓/− and k/n)."""
        self.blocks.append(("legend", None))

    def details(self, summary: str) -> None:
        """Start a collapsible part (HTML ``<details>``; Markdown: a bold line); end with :meth:`end`."""
        self.blocks.append(("details", summary))

    def end(self) -> None:
        self.blocks.append(("end", None))

    def markdown(self) -> str:
        out: list[str] = []
        for kind, v in self.blocks:
            if kind == "h":
                out.append("#" * v[0] + " " + v[1])
            elif kind == "p":
                out.append(v)
            elif kind == "ul":
                out.append("\n".join(f"- {item}" for item in v))
            elif kind == "table":
                header, rows, _ = v

                def esc(c: str | _Cell) -> str:
                    text = _text(c).replace("|", "\\|")
                    return f"[{text}]({c.href})" if isinstance(c, _Cell) and c.href else text

                lines = ["| " + " | ".join(map(esc, header)) + " |",
                         "|" + "|".join("---" for _ in header) + "|"]  # fmt: skip
                lines += ["| " + " | ".join(map(esc, r)) + " |" for r in rows]
                out.append("\n".join(lines))
            elif kind == "img":
                out.append(f"![{v[1]}]({v[0]})\n\n*{v[1]}*")
            elif kind == "video":
                out.append(f"[▶ {v[1]}]({v[0]})")
            elif kind == "details":
                out.append(f"**{v}**")
        return "\n\n".join(out) + "\n"

    def html(self, title: str) -> str:
        e = html.escape
        body: list[str] = []
        for kind, v in self.blocks:
            if kind == "h":
                body.append(f"<h{v[0]}>{e(v[1])}</h{v[0]}>")
            elif kind == "p":
                body.append(f"<p>{e(v)}</p>")
            elif kind == "ul":
                body.append("<ul>" + "".join(f"<li>{e(i)}</li>" for i in v) + "</ul>")
            elif kind == "table":
                header, rows, cls = v
                head = "".join(f"<th>{e(c)}</th>" for c in header)

                def td(c: str | _Cell) -> str:
                    if not isinstance(c, _Cell):
                        return f"<td>{e(c)}</td>"
                    attrs = f' class="{e(c.cls, quote=True)}"' if c.cls else ""
                    attrs += f' title="{e(c.title, quote=True)}"' if c.title else ""
                    inner = "<br>".join(map(e, c.lines)) if c.lines else e(c.text)
                    if c.href:
                        inner = f'<a href="{e(c.href, quote=True)}">{inner}</a>'
                    return f"<td{attrs}>{inner}</td>"

                trs = "".join("<tr>" + "".join(td(c) for c in r) + "</tr>" for r in rows)
                tcls = f' class="{e(cls, quote=True)}"' if cls else ""
                body.append(
                    f'<div class="scroll"><table{tcls}><thead><tr>{head}</tr></thead>'
                    f"<tbody>{trs}</tbody></table></div>"
                )
            elif kind == "img":
                body.append(
                    f'<figure><img src="{e(v[0], quote=True)}" alt="{e(v[1], quote=True)}">'
                    f"<figcaption>{e(v[1])}</figcaption></figure>"
                )
            elif kind == "video":
                body.append(
                    f'<figure><video controls preload="none" width="320" src="{e(v[0], quote=True)}">'
                    f'<a href="{e(v[0], quote=True)}">{e(v[1])}</a></video>'
                    f"<figcaption>{e(v[1])}</figcaption></figure>"
                )
            elif kind == "legend":
                swatches = (
                    "".join(f'<span class="rate r{i}">{10 * i} %</span>' for i in range(0, 11, 2))
                    + '<span class="rate rnone">no runs</span>'
                )
                body.append(
                    f'<p class="legend">Share of runs that succeeded: {swatches} '
                    f"(✓ at ≥ {100 * CELL_SUCCESS_RATE:.0f} %; a thick border marks a cell where our mark "
                    "differs from the paper's)</p>"
                )
            elif kind == "details":
                body.append(f"<details><summary>{e(v)}</summary>")
            elif kind == "end":
                body.append("</details>")
        # rate cells: red (0 %) → orange → yellow (70 %) below the ✓ threshold, greens from 80 %
        hues = [0, 8, 16, 24, 32, 40, 48, 56, 100, 112, 125]
        scale = "".join(f".r{i}{{background:hsl({hue},75%,80%)}}" for i, hue in enumerate(hues))
        css = (
            "body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;"
            "line-height:1.4}table{border-collapse:collapse;margin:1em 0;font-size:0.85em}"
            "th,td{border:1px solid #bbb;padding:3px 7px;text-align:left;vertical-align:top}"
            "th{background:#eee}img{max-width:100%}figcaption{font-style:italic}"
            ".scroll{overflow-x:auto}td:first-child{white-space:nowrap}"
            ".rate{white-space:nowrap}.rnone{background:#f4f4f4;color:#888}"
            "td.differs{outline:3px solid #333;outline-offset:-3px}"
            ".legend span{display:inline-block;padding:1px 8px;margin:0 2px;border:1px solid #bbb}"
            "details{margin:1em 0}summary{cursor:pointer;font-weight:bold}"
            "img.broken{outline:3px dashed red;min-width:60px;min-height:20px}" + scale
        )
        # Marks images that did not load (also read by the headless-browser test).
        script = (
            "<script>window.addEventListener('load',function(){var bad=[];"
            "Array.prototype.forEach.call(document.images,function(i){"
            "if(!(i.complete&&i.naturalWidth>0)){bad.push(i);i.classList.add('broken');"
            "i.insertAdjacentText('afterend',' [image did not load: '+i.getAttribute('src')+']');}});"
            "document.body.setAttribute('data-images',String(document.images.length));"
            "document.body.setAttribute('data-broken-images',String(bad.length));});</script>"
        )
        return (
            '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f"<title>{e(title)}</title><style>{css}</style>{script}</head><body>\n"
            + "\n".join(body)
            + "\n</body></html>\n"
        )


# --------------------------------------------------------------------------- aggregation


def _n_of(model: str, n: int | None) -> int | None:
    return None if model == "s2m" else n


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


def _cell_key(c: RunCell) -> tuple[str, int | None, str, float]:
    return (c.model, _n_of(c.model, c.n), c.command, float(c.height_mm))


def _col_key(c: RunCell) -> tuple[str, int | None, str]:
    return (c.model, _n_of(c.model, c.n), c.command)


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


def _table_iii(results: ReproductionResults) -> dict[tuple[int, float], VarianceRatios]:
    """S2SM conv/fb ratios per (N, height) from the aligned Ŝ[t]–S_res[t] variances.

    ``results.variance_ratios`` when given (minus dev heights); otherwise computed here from
    the test runs' ``metrics["variances"]``: mean variances over all runs of a cell (seeds and
    training seeds), then the ratios of eqs. 19–22.
    """
    dev_h = {float(c.height_mm) for c in _protocol_cells(results, "dev")} - {
        float(c.height_mm) for c in _protocol_cells(results, "test")
    }
    if results.variance_ratios:
        return {k: v for k, v in results.variance_ratios.items() if float(k[1]) not in dev_h}
    groups: dict[tuple[int, float, str], list[np.ndarray]] = {}
    for c in _protocol_cells(results, "test"):
        v = c.metrics.get("variances") if isinstance(c.metrics, Mapping) else None
        if c.model != "s2sm" or v is None or c.n is None:
            continue
        arr = np.asarray(v, dtype=np.float64).reshape(-1)
        if arr.size == 9:
            groups.setdefault((c.n, float(c.height_mm), c.command), []).append(arr)
    out = {}
    for n, h in sorted({(n, h) for n, h, _ in groups}, key=lambda k: (k[0], -k[1])):
        conv, fb = groups.get((n, h, "conv")), groups.get((n, h, "fb"))
        if conv and fb:
            out[(n, h)] = variance_ratios(np.nanmean(conv, axis=0), np.nanmean(fb, axis=0))
    return out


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
        out.setdefault((r.model, _n_of(r.model, r.n)), []).append(r)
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


# --------------------------------------------------------------------------- agreement


def _table_ii_statements(results: ReproductionResults) -> list[str]:
    test = _protocol_cells(results, "test")
    cells = _tally(test, _cell_key)
    out = []
    for model, n, cmd in _columns(test):
        ran = [h for h in _heights_of(test) if (model, n, cmd, h) in cells]
        ours = {h: cells[(model, n, cmd, h)].ok for h in ran}
        theirs = {h: paper.paper_cell(h, model, n, cmd) for h in ran}
        label = _col_label(model, n, cmd)
        ok_h = [h for h in ran if ours[h]]
        bad_h = [h for h in ran if not ours[h]]
        every = "all five heights" if len(ran) == 5 else f"all {len(ran)} heights run"
        if not bad_h:
            ours_txt = f"succeeded at {every}"
        elif not ok_h:
            ours_txt = f"failed at {every}"
        else:
            ours_txt = f"succeeded at {_heights(ok_h)} and failed at {_heights(bad_h)}"
        known = [h for h in ran if theirs[h] is not None]
        if not known:
            out.append(f"{label} {ours_txt} (the paper has no such cell).")
            continue
        if all(theirs[h] for h in known):
            paper_txt = "all ✓"
        elif not any(theirs[h] for h in known):
            paper_txt = "all −"
        else:
            yes = [h for h in known if theirs[h]]
            no = [h for h in known if not theirs[h]]
            paper_txt = f"{MARK[True]} at {_heights(yes)}, {MARK[False]} at {_heights(no)}"
        diff = [h for h in known if ours[h] != theirs[h]]
        verdict = "agrees" if not diff else f"disagrees at {_heights(diff)}"
        out.append(f"{label} {ours_txt} (paper: {paper_txt}) — {verdict}.")
    return out


def _model_rates(cells: Iterable[RunCell]) -> dict[str, _Tally]:
    return _tally(cells, lambda c: c.model)


def _rate_statements(results: ReproductionResults) -> list[str]:
    rates = _model_rates(_protocol_cells(results, "test"))
    out = []
    for model in paper.MODELS:
        if model not in rates:
            continue
        t = rates[model]
        pk, pn = paper.table_ii_success_rate(model)
        loose = f"; loose rule {_rate_pct(t.k_loose, t.n_loose)}" if t.n_loose else ""
        out.append(
            f"{MODEL_LABEL[model]} succeeded (strict) in {_rate_pct(t.k, t.n)} of its test runs"
            f"{loose} (paper: {100 * paper.SUCCESS_RATE_TEXT[model]:.1f} % in the text, "
            f"{pk}/{pn} cells ✓ in Table II, one trial per cell)."
        )
    if "s2sm" in rates and "sm2sm" in rates and rates["s2sm"].n and rates["sm2sm"].n:
        a, b = rates["s2sm"], rates["sm2sm"]
        r_a, r_b = a.k / a.n, b.k / b.n
        lo_a, hi_a = wilson_interval(a.k, a.n)
        lo_b, hi_b = wilson_interval(b.k, b.n)
        separated = lo_a > hi_b or lo_b > hi_a
        if r_a > r_b:
            verdict = "agrees" + ("" if separated else " in direction, but the 95 % intervals overlap")
        elif r_a == r_b:
            verdict = "does not reproduce the difference"
        else:
            verdict = "disagrees" + ("" if separated else " (the 95 % intervals overlap)")
        out.append(
            f"S2SM's strict success rate ({100 * r_a:.1f} %) is "
            f"{'higher than' if r_a > r_b else 'not higher than'} SM2SM's "
            f"({100 * r_b:.1f} %) (paper: S2SM higher, 100 % vs 76.7 %) — {verdict}."
        )
    return out


def _variance_statements(results: ReproductionResults) -> list[str]:
    table = _table_iii(results)
    out = []
    medians: dict[int, float] = {}
    for n in paper.N_VALUES:
        ours = {h: r for (nn, h), r in table.items() if nn == n}
        if not ours:
            continue
        hs = [h for h in paper.HEIGHTS_MM if h in ours] + sorted(
            set(ours) - set(paper.HEIGHTS_MM), reverse=True
        )
        # Same test for both sides, at the paper's printed precision: V_total >= 1.00.
        ours_better = [h for h in hs if _ours_better(ours[h])]
        known = [h for h in hs if (n, h) in paper.TABLE_III]
        paper_better = [h for h in known if _paper_better(n, h)]
        differ = [h for h in known if (h in ours_better) != (h in paper_better)]
        finite = [ours[h].mean for h in hs if _ok(ours[h].mean)]
        if finite:
            medians[n] = float(np.median(finite))
        verdict = "agrees" if not differ else f"disagrees at {_heights(differ)}"
        out.append(
            f"N={n}: command feedback reduced the aligned Ŝ–S_res difference "
            f"(V_total ≥ 1.00) at {len(ours_better)} of {len(hs)} heights (paper: "
            f"{len(paper_better)} of {len(known)}) — {verdict}."
        )
    if len(medians) >= 2:
        weakest = min(medians, key=medians.__getitem__)
        verdict = "agrees" if weakest == 5 else "disagrees"
        out.append(
            f"The feedback effect was weakest at N={weakest} (median V_total "
            f"{medians[weakest]:.2f}; paper: weakest at N=5) — {verdict}."
        )
    return out


def _amplitude_statements(results: ReproductionResults) -> list[str]:
    rows = results.amplitude_differences
    out: list[str] = []
    if not rows:
        return out
    finite = [r for r in rows if _ok(r.theta1_rad)]
    if finite:
        best = min(finite, key=lambda r: r.theta1_rad)
        verdict = "agrees" if best.model == "s2sm" else "disagrees"
        out.append(
            f"The smallest θ1 amplitude difference at 45 mm, N=5 was "
            f"{_col_label(best.model, None, best.command)} ({best.theta1_rad:.3g} rad) "
            f"(paper: S2SM smallest) — {verdict}."
        )
    by = {(r.model, r.command): r for r in rows}
    for model in ("s2sm", "sm2sm"):
        conv, fb = by.get((model, "conv")), by.get((model, "fb"))
        if conv is None or fb is None or not (_ok(conv.tau1_nm) and _ok(fb.tau1_nm)):
            continue
        smaller = fb.tau1_nm < conv.tau1_nm
        out.append(
            f"{MODEL_LABEL[model]}: command feedback {'reduced' if smaller else 'did not reduce'} "
            f"the τ1 amplitude difference ({conv.tau1_nm:.3g} → {fb.tau1_nm:.3g} N m) "
            f"(paper: reduced) — {'agrees' if smaller else 'disagrees'}."
        )
    return out


def _train_statements(results: ReproductionResults) -> list[str]:
    out = []
    groups = _train_groups(results)

    def mean_time(key: tuple[str, int | None]) -> float:
        return float(np.mean([r.wall_time_s for r in groups[key] if _ok(r.wall_time_s)] or [np.nan]))

    for model in ("sm2sm", "s2sm"):
        times = [mean_time((model, n)) for n in paper.N_VALUES if (model, n) in groups]
        times = [t for t in times if _ok(t)]
        if len(times) < 2:
            continue
        grows = all(b > a for a, b in zip(times, times[1:], strict=False))
        out.append(
            f"{MODEL_LABEL[model]} training time {'grows' if grows else 'does not grow'} with N "
            f"({', '.join(_time(t) for t in times)}, mean over training seeds) (paper: grows, "
            f"with 1000/3000/4000 epochs) — {'agrees' if grows else 'disagrees'}."
        )
    worse = []
    learned = 0
    for (model, n), rows in groups.items():
        pairs = [(r.best_val_loss, r.trivial_val_loss) for r in rows
                 if _ok(r.best_val_loss) and _ok(r.trivial_val_loss)]  # fmt: skip
        if not pairs:
            continue
        learned += 1
        bad = sum(b >= t for b, t in pairs)
        if bad:
            worse.append(f"{_col_label(model, n, '')} ({bad} of {len(pairs)} training seeds)")
    if worse:
        out.append(f"Not better than the trivial predictor on validation data: {', '.join(worse)}.")
    elif learned:
        out.append("Every trained model beats the trivial predictor on validation data.")
    return out


def agreement_statements(results: ReproductionResults) -> list[str]:
    """Sentences, computed from the numbers, saying where we agree with the paper and where not.

    Table II and III use the test protocol only; a cell of ours is ✓ at a strict success rate
    of at least :data:`CELL_SUCCESS_RATE`.
    """
    return (
        _table_ii_statements(results)
        + _rate_statements(results)
        + _variance_statements(results)
        + _amplitude_statements(results)
        + _train_statements(results)
    )


def _cell_agreement(results: ReproductionResults, loose: bool) -> tuple[int, int]:
    """(cells whose mark equals the paper's, cells the paper has) over the test protocol."""
    agree = total = 0
    for (model, n, cmd, h), t in _tally(_protocol_cells(results, "test"), _cell_key).items():
        theirs = paper.paper_cell(h, model, n, cmd)
        ours = t.ok_loose if loose else t.ok
        if theirs is None or ours is None:
            continue
        total += 1
        agree += int(ours == theirs)
    return agree, total


def headline_findings(results: ReproductionResults) -> list[str]:
    """The few numbers a reader needs first, each generated from the results."""
    out = []
    test = _protocol_cells(results, "test")
    rates = _model_rates(test)
    if rates:
        parts = [f"{MODEL_LABEL.get(m, m)} {_rate_pct(rates[m].k, rates[m].n)}"
                 for m in ("s2sm", "sm2sm", "s2m") if m in rates]  # fmt: skip
        text = ", ".join(f"{100 * paper.SUCCESS_RATE_TEXT[m]:.1f} %" for m in ("s2sm", "sm2sm", "s2m"))
        out.append(
            f"Strict success on the test protocol: {'; '.join(parts)} (paper, S2SM/SM2SM/S2M: {text})."
        )
        ranking = [s for s in _rate_statements(results) if s.startswith("S2SM's strict")]
        out += ranking
    else:
        out.append("No test-protocol runs.")
    table = _table_iii(results)
    if table:
        better = [k for k, r in table.items() if _ours_better(r)]
        known = [k for k in table if k in paper.TABLE_III and _ours_better(table[k]) is not None]
        same = sum(_ours_better(table[k]) == _paper_better(*k) for k in known)
        p_better = sum(bool(_paper_better(*k)) for k in known)
        out.append(
            f"Command feedback lowered the aligned Ŝ–S_res variances (Table III, V_total ≥ 1.00) in "
            f"{len(better)} of {len(table)} S2SM (N, height) cells (paper: {p_better} of {len(known)} "
            f"of the same cells); the sign agrees with the paper in {same} of {len(known)}."
        )
    else:
        out.append("Table III: no S2SM conv/fb pairs with aligned variances.")
    agree, total = _cell_agreement(results, loose=False)
    if total:
        la, lt = _cell_agreement(results, loose=True)
        loose_txt = f"; under the loose rule {la} of {lt}" if lt else ""
        out.append(
            f"{agree} of {total} Table II cells agree with the paper's ✓/− under the strict rule "
            f"(✓ at ≥ {100 * CELL_SUCCESS_RATE:.0f} % of runs){loose_txt}."
        )
    all_t = _tally(test, lambda c: 0).get(0)
    if all_t is not None and all_t.n_loose:
        gap = sum(1 for c in test if _loose_of(c) and not c.success)
        crit = _failed_criteria(c for c in test if _loose_of(c) and not c.success)
        why = ""
        if crit:
            name, k = crit.most_common(1)[0]
            why = f", most often for {name} ({k} runs)"
        out.append(
            f"Strict vs loose: {_rate_pct(all_t.k, all_t.n)} of all test runs drew like the "
            f"demonstrations, {_rate_pct(all_t.k_loose, all_t.n_loose)} passed A and B; {gap} runs "
            f"passed A and B without drawing like the demonstrations{why}."
        )
    dev = _protocol_cells(results, "dev")
    if dev:
        d = _model_rates(dev)
        parts = [
            f"{MODEL_LABEL.get(m, m)} {_rate_pct(d[m].k, d[m].n)}" for m in ("s2sm", "sm2sm", "s2m") if m in d
        ]
        out.append(f"Dev protocol ({_heights(_heights_of(dev))}), strict: {'; '.join(parts)}.")
    else:
        out.append("No dev-protocol runs in these results.")
    return out


# --------------------------------------------------------------------------- figure


def plot_amplitude_differences(rows: Sequence[AmplitudeRow], path: str | os.PathLike[str]) -> Path:
    """Bar figure of |amplitude difference| of θ1 and τ1 at 45 mm, N = 5; PNG written atomically."""
    from matplotlib.figure import Figure

    labels = [_col_label(r.model, None, r.command) for r in rows]
    colors = ["tab:blue" if r.command == "conv" else "tab:orange" for r in rows]
    fig = Figure(figsize=(10, 3.8), layout="constrained")
    axes = fig.subplots(1, 2)
    for ax, attr, title, unit in (
        (axes[0], "theta1_rad", "θ1", "rad"),
        (axes[1], "tau1_nm", "τ1", "N m"),
    ):
        vals = [getattr(r, attr) if _ok(getattr(r, attr)) else 0.0 for r in rows]
        ax.bar(range(len(rows)), vals, color=colors)
        for i, r in enumerate(rows):
            if not _ok(getattr(r, attr)):  # a missing value is marked, not drawn as zero
                ax.annotate("n/a", (i, 0), ha="center", va="bottom")
        ax.set_xticks(range(len(rows)), labels, rotation=30, ha="right")
        ax.set_ylabel(f"|amplitude difference| ({unit})")
        ax.set_title(f"{title}: autonomous vs. training, 45 mm, N = 5")
        ax.grid(axis="y", alpha=0.3)
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110)
    return path


# --------------------------------------------------------------------------- settings


def _compress_ints(values: Sequence[int]) -> str:
    """``[1000, 1001, 1002, 1003, 1005]`` → ``"1000–1003, 1005"``."""
    parts, i = [], 0
    while i < len(values):
        j = i
        while j + 1 < len(values) and values[j + 1] == values[j] + 1:
            j += 1
        parts.append(f"{values[i]}–{values[j]}" if j - i >= 3 else ", ".join(map(str, values[i : j + 1])))
        i = j + 1
    return ", ".join(parts)


def _setting_value(v: Any, unit: str = "") -> str:
    """A setting for people: numbers rounded, lists joined, times as minutes and seconds."""
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int | float | np.integer | np.floating):
        if unit == "s":
            return _time(float(v))
        return _num(float(v)) + (f" {unit}" if unit else "")
    if isinstance(v, str):
        return v
    if isinstance(v, Mapping):
        return ", ".join(f"{k}: {_setting_value(x, unit)}" for k, x in v.items()) or "—"
    if isinstance(v, Sequence | set | frozenset | np.ndarray):
        items = list(v)
        if not items:
            return "—"
        if all(isinstance(x, int | np.integer) and not isinstance(x, bool) for x in items):
            return _compress_ints([int(x) for x in items]) + (f" {unit}" if unit else "")
        if all(isinstance(x, int | float | np.integer | np.floating) for x in items):
            return ", ".join(_num(float(x)) for x in items) + (f" {unit}" if unit and unit != "s" else "")
        nested = any(isinstance(x, Sequence | Mapping) and not isinstance(x, str) for x in items)
        if nested:
            return "; ".join(
                " ".join(map(str, x)) if isinstance(x, Sequence) and not isinstance(x, str)
                else _setting_value(x, unit)
                for x in items
            )  # fmt: skip
        return ", ".join(_setting_value(x, unit) for x in items)
    return str(v)


def _unit_of(key: str, parent: str = "") -> str:
    key = key.lower()
    if key.endswith("_mm"):
        return "mm"
    if key.endswith("_s") or "seconds" in key:
        return "s"
    return parent


def _setting_rows(settings: Mapping[str, Any]) -> list[list[str]]:
    """Nested settings flattened to ``name | value`` rows (``preset.run_seeds | 3``)."""
    rows: list[list[str]] = []

    def walk(prefix: str, v: Any, unit: str) -> None:
        if isinstance(v, Mapping) and v:
            for k, x in v.items():
                walk(f"{prefix}.{k}" if prefix else str(k), x, _unit_of(str(k), unit))
        else:
            rows.append([prefix, _setting_value(v, unit)])

    for k, v in settings.items():
        walk(str(k), v, _unit_of(str(k)))
    return rows


# --------------------------------------------------------------------------- report


def _rate_cell(k: int, n: int, paper_mark: bool | None) -> _Cell:
    if not n:
        return _Cell(f"— (paper {MARK[paper_mark]})", "rate rnone")
    ok = _is_ok_rate(k, n)
    cls = _rate_class(k, n) + (" differs" if paper_mark is not None and ok != paper_mark else "")
    marks = f"{MARK[ok]} · paper {MARK[paper_mark]}"
    return _Cell(f"{_rate(k, n)} {marks}", cls, f"{100 * k / n:.0f} %", (f"{k}/{n} {marks}", _interval(k, n)))


def _clip_links(results: ReproductionResults, protocol: str) -> dict[tuple, str]:
    """Clip path by (model, N, command, schedule) for one protocol ("test" or "sudden")."""
    return {(c.model, _n_of(c.model, c.n), c.command, c.schedule): c.path
            for c in results.clips if c.protocol == protocol}  # fmt: skip


def _rate_table(doc: _Doc, cells: list[RunCell], loose: bool, with_paper: bool = True,
                clips: Mapping[tuple, str] | None = None) -> None:  # fmt: skip
    """Columns (model, N, command) × heights; each cell k/n [interval], our mark, the paper's.

    ``clips`` (by (model, N, command, "45")) adds a last column linking each row's clip.
    """
    tallies = _tally(cells, _cell_key)
    heights = _heights_of(cells)
    rows = []
    for model, n, cmd in _columns(cells):
        row: list[str | _Cell] = [_col_label(model, n, cmd)]
        tot_k = tot_n = 0
        for h in heights:
            t = tallies.get((model, n, cmd, h))
            mark = paper.paper_cell(h, model, n, cmd) if with_paper else None
            k, m = (0, 0) if t is None else ((t.k_loose, t.n_loose) if loose else (t.k, t.n))
            tot_k, tot_n = tot_k + k, tot_n + m
            cell = _rate_cell(k, m, mark)
            if not with_paper:
                strip = lambda t: t.replace(" · paper n/a", "").replace(" (paper n/a)", "")  # noqa: E731
                cell = _Cell(strip(cell.text), cell.cls, cell.title, tuple(map(strip, cell.lines)))
            row.append(cell)
        row.append(_Cell(_rate(tot_k, tot_n), _rate_class(tot_k, tot_n)))
        if clips:
            path = clips.get((model, _n_of(model, n), cmd, "45"))
            row.append(_Cell("▶ 45 mm", href=path) if path else "—")
        rows.append(row)
    header = ["model / N / command"] + [f"{h:g} mm" for h in heights] + ["all heights"]
    doc.table(header + (["clip"] if clips else []), rows, "rates")


def _model_totals(doc: _Doc, cells: list[RunCell], with_paper: bool = True) -> None:
    rates = _model_rates(cells)
    tallies = _tally(cells, _cell_key)
    rows = []
    for model in [m for m in paper.MODELS if m in rates] + sorted(set(rates) - set(paper.MODELS)):
        t = rates[model]
        mine = [v for k, v in tallies.items() if k[0] == model]
        row: list[str | _Cell] = [
            MODEL_LABEL.get(model, model),
            _Cell(_rate(t.k, t.n), _rate_class(t.k, t.n)),
            _Cell(_rate(t.k_loose, t.n_loose), _rate_class(t.k_loose, t.n_loose)),
            f"{sum(v.ok for v in mine)}/{len(mine)}",
            f"{sum(bool(v.ok_loose) for v in mine)}/{sum(v.ok_loose is not None for v in mine)}",
        ]
        if with_paper:
            pk, pn = paper.table_ii_success_rate(model) if model in paper.MODELS else (0, 0)
            text = paper.SUCCESS_RATE_TEXT.get(model)
            row += [f"{100 * text:.1f} %" if text is not None else "—", f"{pk}/{pn}" if pn else "—"]
        rows.append(row)
    header = ["model", "strict runs", "loose runs", "cells ✓ (strict)", "cells ✓ (loose)"]
    if with_paper:
        header += ["paper (text)", "paper cells ✓"]
    if rows:
        doc.table(header, rows, "rates")


def _fidelity_rows(groups: Mapping[Any, _Tally], label) -> list[list[str]]:
    rows = []
    for key, t in groups.items():
        row = [*label(key), str(t.n)]
        for name, _, digits in FIDELITY_COLUMNS:
            vals = _fid_values(t.cells, name)
            row.append(_f(float(np.median(vals)), digits) if vals else "—")
        row.append(_top_failure(t.cells))
        rows.append(row)
    return rows


def _section_fidelity(doc: _Doc, test: list[RunCell]) -> None:
    doc.h(2, "Fidelity to the demonstrations (test protocol)")
    if not any(isinstance(c.metrics.get("fidelity"), Mapping) for c in test):
        doc.p("No fidelity figures in these results (they need the demonstrations' references).")
        return
    doc.p(
        "Medians over each cell's test runs, against the demonstrations at the nearest training "
        "height (1.00 = as demonstrated; the strict rule asks amplitude ±15 %, period ±10 %, "
        "stroke ratio ≥ 0.80). Cycle RMS: distance of the run's (θ1, θ2, θ3) cycles from the "
        "demonstrations' mean cycle. Last column: the strict criterion failed most often "
        "(runs failing it / runs)."
    )
    header = [h for _, h, _ in FIDELITY_COLUMNS]
    cols = _columns(test)
    by_col = _tally(test, _col_key)
    groups = {k: by_col[k] for k in cols if k in by_col}
    doc.table(
        ["model / N / command", "runs", *header, "most common failure"],
        _fidelity_rows(groups, lambda k: [_col_label(*k)]),
    )
    by_cell = _tally(test, _cell_key)
    order = {c: i for i, c in enumerate(cols)}
    heights = _heights_of(test)
    keys = sorted(by_cell, key=lambda k: (order.get(k[:3], 99), heights.index(k[3])))
    doc.details("Per height")
    doc.table(
        ["model / N / command", "height", "runs", *header, "most common failure"],
        _fidelity_rows({k: by_cell[k] for k in keys}, lambda k: [_col_label(*k[:3]), f"{k[3]:g} mm"]),
    )
    doc.end()


def _section_table_iii(doc: _Doc, results: ReproductionResults) -> None:
    doc.h(2, "Table III: variance ratios conv/fb, S2SM (test protocol)")
    table = _table_iii(results)
    if not table:
        doc.p("No variance ratios (needs S2SM test runs with both conv and fb).")
        return
    doc.p(
        "V of eqs. 16–18 pairs each prediction Ŝ[t], made one policy step earlier, with the "
        "response S_res[t] at the same instant t (aligned pairs), up to the end of the run or "
        "its safety stop; per cell the variances are averaged over all runs (seeds and "
        "training seeds) before the ratios conv/fb are taken. A ratio above 1 means command "
        "feedback brought Ŝ and S_res closer. V_total is the mean of the three ratios, as "
        'Table III prints it (eq. 22\'s sum / 3). "pairs fb better": conv and fb runs with the '
        "same training seed and seed whose own V_total ≥ 1.00."
    )
    pairs = _pair_signs(results)
    rows = []
    for n, h in sorted(table, key=lambda k: (k[0], -k[1])):
        r = table[(n, h)]
        pr = paper.TABLE_III.get((n, h))
        row: list[str | _Cell] = [str(n), f"{h:g}"]
        for attr in ("theta", "omega", "tau", "mean"):
            row += [_f(getattr(r, attr)), _f(getattr(pr, attr)) if pr else "—"]
        ours, theirs = _ours_better(r), _paper_better(n, h)
        same = "—" if ours is None or theirs is None else ("yes" if ours == theirs else "no")
        row.append(_Cell(same, "" if same != "no" else "differs"))
        k, m = pairs.get((n, h), (0, 0))
        row.append(f"{k}/{m}" if m else "—")
        rows.append(row)
    doc.table(
        ["N", "height (mm)", "V_θ ours", "V_θ paper", "V_ω ours", "V_ω paper", "V_τ ours",
         "V_τ paper", "V_total ours", "V_total paper", "same sign as paper", "pairs fb better"],
        rows,
    )  # fmt: skip
    known = [k for k in table if k in paper.TABLE_III and _ours_better(table[k]) is not None]
    same = sum(_ours_better(table[k]) == _paper_better(*k) for k in known)
    if known:
        helped = sum(bool(_ours_better(table[k])) for k in known)
        doc.p(
            f"The sign of V_total − 1 (does feedback help?) agrees with the paper in {same} of "
            f"{len(known)} cells; ours: feedback helped in {helped}, paper: in "
            f"{sum(bool(_paper_better(*k)) for k in known)}."
        )


def _section_dev(doc: _Doc, results: ReproductionResults) -> None:
    doc.h(2, "Dev protocol")
    dev = _protocol_cells(results, "dev")
    proto = results.settings.get("protocol") if isinstance(results.settings, Mapping) else None
    proto = proto if isinstance(proto, Mapping) else {}
    hs = proto.get("dev_heights_mm") or _heights_of(dev)
    seeds = proto.get("dev_seeds")
    test_seeds = proto.get("test_seeds")
    where = f"dev heights {_heights(hs)}" if hs else "the dev heights"
    if seeds:
        where += f", dev seeds {_setting_value(list(seeds))}"
    test_txt = f" (test seeds {_setting_value(list(test_seeds))})" if test_seeds else ""
    doc.p(
        f"Every choice (recipe, hyperparameters, readings of the paper) was made on the dev "
        f"protocol: {where}, validation demonstrations. Table II and III above use the paper's "
        f"test heights with fresh seeds{test_txt} that no choice looked at."
    )
    if not dev:
        doc.p("No dev-protocol runs in these results.")
        return
    doc.p("Strict success k/n [95 % Wilson interval] and our mark (the paper has no dev runs):")
    _rate_table(doc, dev, loose=False, with_paper=False)
    if any(_loose_of(c) is not None for c in dev):
        doc.p("Loose rule (passes A and B):")
        _rate_table(doc, dev, loose=True, with_paper=False)
    doc.p("Per model, all dev runs:")
    _model_totals(doc, dev, with_paper=False)


def _section_seeds(doc: _Doc, results: ReproductionResults) -> None:
    """Strict success per training seed, dev beside test: how much the seed decides."""
    seeds = sorted({c.train_seed for c in results.run_cells})
    if len(seeds) < 2:
        return
    doc.h(2, "Per training seed")
    doc.p(
        "Strict successes of each trained policy (configuration × training seed) on the dev "
        "protocol beside the test protocol (all heights). A large spread between seeds means "
        "a cell's rate says as much about the seeds drawn as about the configuration; the dev "
        "column shows whether the dev protocol would have picked the seed that does well on test."
    )
    header = ["model / N / command"] + [f"seed {s}: dev · test" for s in seeds]
    rows = []
    for key in _columns(results.run_cells):
        mine = [c for c in results.run_cells if _col_key(c) == key]
        model, n, cmd = key
        if not mine:
            continue
        row = [_col_label(model, n, cmd)]
        for s in seeds:
            parts = []
            for proto in ("dev", "test"):
                runs = [bool(c.success) for c in mine
                        if c.train_seed == s and (c.protocol or "test") == proto]  # fmt: skip
                parts.append(f"{sum(runs)}/{len(runs)}" if runs else "—")
            row.append(" · ".join(parts))
        rows.append(row)
    doc.table(header, rows)


def _section_table_i(doc: _Doc, results: ReproductionResults) -> None:
    doc.h(2, "Table I: training time and epochs")
    groups = _train_groups(results)
    paper_rows = {(r.model, r.n): r for r in paper.TABLE_I}
    rows = []
    for (model, n), trs in groups.items():
        pr = paper_rows.get((model, n))
        seeds = sorted({r.train_seed for r in trs})
        rows.append([
            MODEL_LABEL.get(model, model), "—" if n is None else str(n),
            f"{len(trs)} ({_setting_value(seeds)})",
            _mean_range([r.epochs for r in trs], _num), _mean_range([r.wall_time_s for r in trs], _time),
            _mean_range([r.best_val_loss for r in trs]), _mean_range([r.trivial_val_loss for r in trs]),
            _mean_range([r.val_loss_teacher_forced for r in trs]),
            _mean_range([r.trivial_val_loss_one_step for r in trs]),
            str(pr.epochs) if pr else "—", _time(pr.time_s) if pr else "—",
        ])  # fmt: skip
    if not rows:
        doc.p("No training runs.")
        return
    doc.table(
        ["model", "N", "training seeds", "epochs", "time", "best val loss (N)", "trivial (N)",
         "val loss (1 step)", "trivial (1 step)", "paper epochs", "paper time"], rows,
    )  # fmt: skip
    doc.p("Per configuration: mean over training seeds, (min–max) when they differ. Validation "
          "losses are weighted normalised MSE on held-out episodes. \"(N)\": free-running windows "
          "of N steps, against holding each window's first state; \"(1 step)\": teacher forced, "
          "against \"next = current\".")  # fmt: skip
    machine = results.settings.get("machine")
    if machine:
        doc.p(f"Our machine: {machine}. Paper: Ryzen 7 3700X, RTX 2080.")


def _section_sudden(doc: _Doc, results: ReproductionResults) -> None:
    if not results.sudden_changes:
        return
    doc.h(2, "Sudden change of the paper height")
    doc.p("Not a table of the paper, which motivates S2SM by stability under sudden "
          "environmental changes: the paper height changes during the run (schedule "
          "`H0,H1@t`: H0 mm, then H1 mm from t s). Each cell: strict successes k/n [95 % Wilson "
          "interval]; loose successes k/n.")  # fmt: skip
    schedules = sorted({r.schedule for r in results.sudden_changes})
    by_key: dict[tuple, list[SuddenChangeRow]] = {}
    for r in results.sudden_changes:
        by_key.setdefault((r.model, _n_of(r.model, r.n), r.command, r.schedule), []).append(r)
    keys = sorted({k[:3] for k in by_key}, key=lambda k: (k[0] != "s2m", k[0], k[1] or 0, k[2]))
    clips = _clip_links(results, "sudden")
    rows = []
    for model, n, cmd in keys:
        row: list[str | _Cell] = [_col_label(model, n, cmd)]
        for sc in schedules:
            rs = by_key.get((model, n, cmd, sc), [])
            if not rs:
                row.append(_Cell("—", "rate rnone"))
                continue
            k, m = sum(r.successes for r in rs), sum(r.runs for r in rs)
            lk = [r.loose_successes for r in rs]
            loose = f" · loose {sum(lk)}/{m}" if all(x is not None for x in lk) else ""
            row.append(_Cell(f"{_rate(k, m)}{loose}", _rate_class(k, m)))
        for sc in schedules if clips else ():
            path = clips.get((model, n, cmd, sc))
            row.append(_Cell(f"▶ {sc}", href=path) if path else "—")
        rows.append(row)
    header = ["model / N / command"] + [f"{sc} mm@s" for sc in schedules]
    doc.table(header + ([f"clip {sc}" for sc in schedules] if clips else []), rows, "rates")


def _section_robustness(doc: _Doc, results: ReproductionResults) -> None:
    if not results.robustness:
        return
    doc.h(2, "Robustness")
    doc.p("Not a table of the paper. The policies, trained on the default world, run under "
          "other worlds (docs/simulation.md): model error of the simulated devices (mismatch, "
          "in units of a typical identification error), a policy-slave link delay, a softer and "
          "a stiffer paper; the last columns are the sudden height changes above. Each cell: "
          "strict successes k/n [95 % Wilson interval], then the median θ1 amplitude and "
          "period ratios against the demonstrations (1.00 = as demonstrated).")  # fmt: skip
    conditions: dict[str, str] = {}
    for r in results.robustness:
        conditions.setdefault(r.condition, r.label)
    by_key = {(r.model, _n_of(r.model, r.n), r.command, r.condition): r for r in results.robustness}
    sudden: dict[tuple, list[SuddenChangeRow]] = {}
    for r in results.sudden_changes:
        sudden.setdefault((r.model, _n_of(r.model, r.n), r.command, r.schedule), []).append(r)
    schedules = sorted({r.schedule for r in results.sudden_changes})
    keys = sorted({k[:3] for k in by_key}, key=lambda k: (k[0] != "s2m", k[0], k[1] or 0, k[2]))
    rows = []
    for model, n, cmd in keys:
        row: list[str | _Cell] = [_col_label(model, n, cmd)]
        for cond in conditions:
            r = by_key.get((model, n, cmd, cond))
            if r is None:
                row.append(_Cell("—", "rate rnone"))
                continue
            fid = f" · amp {_f(r.amplitude_ratio)} · period {_f(r.period_ratio)}"
            row.append(_Cell(f"{_rate(r.successes, r.runs)}{fid}", _rate_class(r.successes, r.runs)))
        for sc in schedules:
            rs = sudden.get((model, n, cmd, sc), [])
            k, m = sum(r.successes for r in rs), sum(r.runs for r in rs)
            row.append(_Cell(_rate(k, m), _rate_class(k, m)) if m else _Cell("—", "rate rnone"))
        rows.append(row)
    header = ["model / N / command", *conditions.values(), *[f"sudden {sc} mm@s" for sc in schedules]]
    doc.table(header, rows, "rates")


def _build(results: ReproductionResults, out_dir: Path, amp_png: Path | None) -> _Doc:
    doc = _Doc()
    test = _protocol_cells(results, "test")
    doc.h(1, "Reproduction of Hayashi et al., S2SM with command feedback")
    doc.p(
        "Our results beside the paper's Tables I–III and its amplitude-difference figure. "
        "Success is decided from the simulator's ground truth. Strict success: the run drew "
        "like the demonstrations (strokes ≥ 80 % of the demonstrated rate, θ1 amplitude "
        "±15 %, period ±10 %, in contact ≥ 90 % of the time, force ≤ 1.5× the demonstrations' "
        "range, no safety stop). Loose success, the paper's reading: the pen passed A and B "
        f"alternately. A cell of ours counts as ✓ when at least {100 * CELL_SUCCESS_RATE:.0f} % of its "
        "runs succeeded; rates are shown as k/n [95 % Wilson interval]. The paper ran one "
        "trial per cell."
    )
    doc.h(2, "Headline findings")
    doc.ul(headline_findings(results))

    doc.h(2, "Table II: success per model, N, command and paper height (test protocol)")
    if test:
        doc.p(
            "Strict success k/n [95 % Wilson interval], our mark (✓ at ≥ "
            f"{100 * CELL_SUCCESS_RATE:.0f} %), and the paper's mark from its single trial."
        )
        doc.legend()
        clips = _clip_links(results, "test")
        if clips:
            doc.p("clip: a video of the first run of the row at 45 mm (training seed 0), the pen's "
                  "ink on the paper, time, paper height and command overlaid.")  # fmt: skip
        _rate_table(doc, test, loose=False, clips=clips)
        if any(_loose_of(c) is not None for c in test):
            doc.p("The same cells under the loose rule (passes A and B), closest to the paper's ✓:")
            _rate_table(doc, test, loose=True)
        doc.p("Per model, all test runs of all cells:")
        _model_totals(doc, test)
    else:
        doc.p("No autonomous runs.")

    _section_fidelity(doc, test)
    _section_table_iii(doc, results)

    doc.h(2, "Amplitude difference of θ1 and τ1 at 45 mm, N = 5")
    if results.amplitude_differences:
        doc.table(
            ["model / command", "|Δ amplitude θ1| (rad)", "|Δ amplitude τ1| (N m)"],
            [[_col_label(r.model, None, r.command), _g(r.theta1_rad), _g(r.tau1_nm)]
             for r in results.amplitude_differences],
        )  # fmt: skip
        if amp_png is not None:
            doc.img(
                Path(os.path.relpath(amp_png, out_dir)).as_posix(),
                "Absolute amplitude difference between autonomous and training data "
                "(paper's figure fig:integ); amplitude = (P95 − P5) / 2.",
            )
    else:
        doc.p("No amplitude data.")

    _section_dev(doc, results)
    _section_seeds(doc, results)
    _section_table_i(doc, results)
    _section_sudden(doc, results)
    _section_robustness(doc, results)

    doc.h(2, "Agreement with the paper")
    doc.p(
        f"Generated from the numbers above (test protocol; a cell of ours is ✓ at a strict "
        f"success rate ≥ {100 * CELL_SUCCESS_RATE:.0f} %)."
    )
    doc.ul(agreement_statements(results) or ["No results to compare yet."])
    doc.p(
        "Two numbers inside the paper disagree with each other and are shown as printed: "
        "the text gives SM2SM 76.7 % (23/30) but Table II marks 22 of its 30 cells ✓ "
        "(73.3 %); eq. 22 defines V_total as the sum of the three ratios but Table III "
        "prints their mean, so the V_total compared here is the mean."
    )

    if results.clips:
        doc.h(2, "Clips")
        doc.p("One run per Table II row at 45 mm and per sudden-change row (training seed 0, the "
              "first run seed), replayed from its 1 kHz record at 30 fps: the pen inks the paper "
              "while it touches it; A is red, B blue. `bilateral-il render RUN --out clip.mp4` "
              "renders any run in full (docs/videos.md).")  # fmt: skip
        for c in results.clips:
            where = f"{c.schedule} mm" if c.protocol == "test" else f"sudden change {c.schedule} mm@s"
            doc.video(c.path, f"{_col_label(c.model, _n_of(c.model, c.n), c.command)}, {where}, "
                              f"{c.start_s:g}-{c.end_s:g} s ({c.run})")  # fmt: skip

    if results.figure_paths:
        doc.h(2, "Figures")
        for caption, p in results.figure_paths.items():
            p = Path(p)
            rel = os.path.relpath(p if p.is_absolute() else out_dir / p, out_dir)
            doc.img(Path(rel).as_posix(), caption)

    failed = [c for c in test if not c.success]
    if failed:
        doc.h(2, "Failed runs (test protocol)")
        doc.p(f"{len(failed)} runs failed the strict rule; the reason each was judged a failure:")
        shown = failed[:MAX_FAILURES_LISTED]
        items = [
            f"{_col_label(c.model, _n_of(c.model, c.n), c.command)}, {c.height_mm:g} mm, "
            f"training seed {c.train_seed}, seed {c.seed}: {c.reason}"
            for c in shown
        ]
        if len(failed) > len(shown):
            items.append(f"… and {len(failed) - len(shown)} more")
        doc.ul(items)

    if results.settings:
        doc.h(2, "Settings")
        doc.table(["setting", "value"], _setting_rows(results.settings))
    return doc


def write_report(out_dir: str | os.PathLike[str], results: ReproductionResults) -> tuple[Path, Path]:
    """Write ``report.md``, ``report.html`` and ``amplitude_difference.png`` into ``out_dir``.

    Parameters
    ----------
    out_dir : path
        Folder of the report (created if needed). Figure paths in ``results`` that are
        relative are taken relative to it; links in the report are relative.
    results : ReproductionResults

    Returns
    -------
    (Path, Path)
        The Markdown and the HTML file.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    amp_png = None
    if results.amplitude_differences:
        amp_png = plot_amplitude_differences(
            results.amplitude_differences, out_dir / "amplitude_difference.png"
        )
    doc = _build(results, out_dir, amp_png)
    md_path, html_path = out_dir / "report.md", out_dir / "report.html"
    write_bytes_atomic(md_path, doc.markdown().encode())
    write_bytes_atomic(html_path, doc.html("bilateral-il reproduction report").encode())
    return md_path, html_path
