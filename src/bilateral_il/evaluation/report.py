"""The reproduction report: our numbers beside the paper's Tables I–III and amplitude figure.

:func:`write_report` writes ``report.md``, ``report.html`` (self-contained apart from
relative links to PNG files) and ``amplitude_difference.png`` into a folder, each
atomically. Both documents are rendered from one list of blocks, so they always say the
same thing. The "Agreement with the paper" section is generated from the numbers.

A Table II cell of ours (several seeds per cell) counts as a success when at least half of
its runs succeeded (:data:`CELL_SUCCESS_FRACTION`); that is what is compared with the
paper's single ✓ or −.
"""

from __future__ import annotations

import html
import json
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bilateral_il.evaluation import paper
from bilateral_il.evaluation.metrics import VarianceRatios
from bilateral_il.io import atomic_path, write_bytes_atomic

__all__ = [
    "AmplitudeRow",
    "CELL_SUCCESS_FRACTION",
    "ReproductionResults",
    "RunCell",
    "SuddenChangeRow",
    "TrainRow",
    "agreement_statements",
    "plot_amplitude_differences",
    "write_report",
]

#: A cell of ours counts as ✓ when at least this fraction of its runs succeeded.
CELL_SUCCESS_FRACTION = 0.5
MODEL_LABEL = {"s2m": "S2M", "s2sm": "S2SM", "sm2sm": "SM2SM"}
MARK = {True: "✓", False: "−", None: "n/a"}
#: At most this many failed runs are listed with their reasons.
MAX_FAILURES_LISTED = 60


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
            "settings": self.settings,
        }


# --------------------------------------------------------------------------- formatting


def _ok(x: Any) -> bool:
    return x is not None and not (isinstance(x, float) and not math.isfinite(x))


def _f(x: Any, digits: int = 2) -> str:
    return f"{x:.{digits}f}" if _ok(x) else "—"


def _g(x: Any) -> str:
    return f"{x:.3g}" if _ok(x) else "—"


def _time(seconds: float | None) -> str:
    if not _ok(seconds):
        return "—"
    m, s = divmod(round(float(seconds)), 60)
    return f"{m} min {s:02d} s" if m else f"{float(seconds):.1f} s"


def _col_label(model: str, n: int | None, command: str) -> str:
    return MODEL_LABEL.get(model, model) + ("" if n is None else f" N={n}") + f" {command}"


def _heights(hs: Iterable[float]) -> str:
    return ", ".join(f"{h:g}" for h in hs) + " mm"


def _pct(k: int, n: int) -> str:
    return f"{k}/{n} ({100 * k / n:.1f} %)" if n else "—"


# --------------------------------------------------------------------------- the document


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

    def table(self, header: Sequence[str], rows: Sequence[Sequence[str]]) -> None:
        self.blocks.append(("table", (list(header), [list(r) for r in rows])))

    def img(self, src: str, caption: str) -> None:
        self.blocks.append(("img", (src, caption)))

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
                header, rows = v

                def esc(c: str) -> str:
                    return c.replace("|", "\\|")

                lines = ["| " + " | ".join(map(esc, header)) + " |",
                         "|" + "|".join("---" for _ in header) + "|"]  # fmt: skip
                lines += ["| " + " | ".join(map(esc, r)) + " |" for r in rows]
                out.append("\n".join(lines))
            elif kind == "img":
                out.append(f"![{v[1]}]({v[0]})\n\n*{v[1]}*")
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
                header, rows = v
                head = "".join(f"<th>{e(c)}</th>" for c in header)
                trs = "".join("<tr>" + "".join(f"<td>{e(c)}</td>" for c in r) + "</tr>" for r in rows)
                body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{trs}</tbody></table>")
            elif kind == "img":
                body.append(
                    f'<figure><img src="{e(v[0], quote=True)}" alt="{e(v[1], quote=True)}">'
                    f"<figcaption>{e(v[1])}</figcaption></figure>"
                )
        css = (
            "body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;"
            "line-height:1.4}table{border-collapse:collapse;margin:1em 0;font-size:0.9em}"
            "th,td{border:1px solid #bbb;padding:3px 7px;text-align:left}"
            "th{background:#eee}img{max-width:100%}figcaption{font-style:italic}"
        )
        return (
            '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f"<title>{e(title)}</title><style>{css}</style></head><body>\n"
            + "\n".join(body)
            + "\n</body></html>\n"
        )


# --------------------------------------------------------------------------- aggregation


def _cells(results: ReproductionResults) -> dict[tuple[str, int | None, str, float], list[bool]]:
    """Run outcomes per (model, n, command, height)."""
    out: dict[tuple[str, int | None, str, float], list[bool]] = {}
    for c in results.run_cells:
        n = None if c.model == "s2m" else c.n
        out.setdefault((c.model, n, c.command, float(c.height_mm)), []).append(bool(c.success))
    return out


def _cell_ok(runs: list[bool]) -> bool:
    return sum(runs) >= CELL_SUCCESS_FRACTION * len(runs)


def _columns(results: ReproductionResults) -> list[tuple[str, int | None, str]]:
    """Table II's columns, then any extra columns we ran, in a stable order."""
    cols = list(paper.TABLE_II_COLUMNS)
    for model, n, cmd, _ in _cells(results):
        if (model, n, cmd) not in cols:
            cols.append((model, n, cmd))
    return cols


def _heights_run(results: ReproductionResults) -> list[float]:
    hs = {float(c.height_mm) for c in results.run_cells}
    ordered = [h for h in paper.HEIGHTS_MM if h in hs]
    return ordered + sorted(hs - set(ordered), reverse=True)


# --------------------------------------------------------------------------- agreement


def _table_ii_statements(results: ReproductionResults) -> list[str]:
    cells = _cells(results)
    out = []
    for model, n, cmd in _columns(results):
        ran = [h for h in _heights_run(results) if (model, n, cmd, h) in cells]
        if not ran:
            continue
        ours = {h: _cell_ok(cells[(model, n, cmd, h)]) for h in ran}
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


def _rates(results: ReproductionResults) -> dict[str, tuple[int, int]]:
    rates: dict[str, tuple[int, int]] = {}
    for c in results.run_cells:
        k, n = rates.get(c.model, (0, 0))
        rates[c.model] = (k + int(bool(c.success)), n + 1)
    return rates


def _rate_statements(results: ReproductionResults) -> list[str]:
    rates = _rates(results)
    out = []
    for model in paper.MODELS:
        if model not in rates:
            continue
        k, n = rates[model]
        pk, pn = paper.table_ii_success_rate(model)
        out.append(
            f"{MODEL_LABEL[model]} succeeded in {_pct(k, n)} of its runs (paper: "
            f"{100 * paper.SUCCESS_RATE_TEXT[model]:.1f} % in the text, {pk}/{pn} cells ✓ "
            "in Table II)."
        )
    if "s2sm" in rates and "sm2sm" in rates and rates["s2sm"][1] and rates["sm2sm"][1]:
        r_s2sm = rates["s2sm"][0] / rates["s2sm"][1]
        r_sm2sm = rates["sm2sm"][0] / rates["sm2sm"][1]
        if r_s2sm > r_sm2sm:
            verdict = "agrees"
        elif r_s2sm == r_sm2sm:
            verdict = "does not reproduce the difference"
        else:
            verdict = "disagrees"
        out.append(
            f"S2SM's success rate ({100 * r_s2sm:.1f} %) is "
            f"{'higher than' if r_s2sm > r_sm2sm else 'not higher than'} SM2SM's "
            f"({100 * r_sm2sm:.1f} %) (paper: S2SM higher, 100 % vs 76.7 %) — {verdict}."
        )
    return out


def _variance_statements(results: ReproductionResults) -> list[str]:
    out = []
    medians: dict[int, float] = {}
    for n in paper.N_VALUES:
        ours = {h: r for (nn, h), r in results.variance_ratios.items() if nn == n}
        if not ours:
            continue
        hs = [h for h in paper.HEIGHTS_MM if h in ours] + sorted(
            set(ours) - set(paper.HEIGHTS_MM), reverse=True
        )
        # Same test for both sides, at the paper's printed precision: V_total >= 1.00.
        ours_better = [h for h in hs if _ok(ours[h].mean) and round(ours[h].mean, 2) >= 1.0]
        known = [h for h in hs if (n, h) in paper.TABLE_III]
        paper_better = [h for h in known if round(paper.TABLE_III[(n, h)].mean, 2) >= 1.0]
        differ = [h for h in known if (h in ours_better) != (h in paper_better)]
        finite = [ours[h].mean for h in hs if _ok(ours[h].mean)]
        if finite:
            medians[n] = float(np.median(finite))
        verdict = "agrees" if not differ else f"disagrees at {_heights(differ)}"
        out.append(
            f"N={n}: command feedback reduced the Ŝ–S_res difference "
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
    by = {(r.model, r.n): r for r in results.train_rows}
    for model in ("sm2sm", "s2sm"):
        times = [by[(model, n)].wall_time_s for n in paper.N_VALUES if (model, n) in by]
        if len(times) < 2:
            continue
        grows = all(b > a for a, b in zip(times, times[1:], strict=False))
        out.append(
            f"{MODEL_LABEL[model]} training time {'grows' if grows else 'does not grow'} with N "
            f"({', '.join(_time(t) for t in times)}) (paper: grows, with 1000/3000/4000 epochs) "
            f"— {'agrees' if grows else 'disagrees'}."
        )
    learned = [r for r in results.train_rows if _ok(r.best_val_loss) and _ok(r.trivial_val_loss)]
    if learned:
        worse = [r for r in learned if r.best_val_loss >= r.trivial_val_loss]
        if worse:
            names = ", ".join(_col_label(r.model, r.n, "").strip() for r in worse)
            out.append(f"Not better than the trivial predictor on validation data: {names}.")
        else:
            out.append("Every trained model beats the trivial predictor on validation data.")
    return out


def agreement_statements(results: ReproductionResults) -> list[str]:
    """Sentences, computed from the numbers, saying where we agree with the paper and where not."""
    return (
        _table_ii_statements(results)
        + _rate_statements(results)
        + _variance_statements(results)
        + _amplitude_statements(results)
        + _train_statements(results)
    )


# --------------------------------------------------------------------------- figure


def plot_amplitude_differences(rows: Sequence[AmplitudeRow], path: str | os.PathLike[str]) -> Path:
    """Bar figure of |amplitude difference| of θ1 and τ1 at 45 mm, N = 5; PNG written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [_col_label(r.model, None, r.command) for r in rows]
    colors = ["tab:blue" if r.command == "conv" else "tab:orange" for r in rows]
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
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
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png", dpi=110)
    finally:
        plt.close(fig)
    return path


# --------------------------------------------------------------------------- report


def _build(results: ReproductionResults, out_dir: Path, amp_png: Path | None) -> _Doc:
    doc = _Doc()
    doc.h(1, "Reproduction of Hayashi et al., S2SM with command feedback")
    doc.p(
        "Our results beside the paper's Tables I–III and its amplitude-difference figure. "
        "Success is decided from the simulator's ground truth; a cell of ours counts as ✓ "
        f"when at least {CELL_SUCCESS_FRACTION:.0%} of its runs succeeded."
    )
    if results.settings:
        doc.h(2, "Settings")
        doc.table(
            ["setting", "value"],
            [[k, v if isinstance(v, str) else json.dumps(v, default=str)]
             for k, v in results.settings.items()],
        )  # fmt: skip

    doc.h(2, "Agreement with the paper")
    statements = agreement_statements(results)
    doc.ul(statements or ["No results to compare yet."])
    doc.p(
        "Two numbers inside the paper disagree with each other and are shown as printed: "
        "the text gives SM2SM 76.7 % (23/30) but Table II marks 22 of its 30 cells ✓ "
        "(73.3 %); eq. 22 defines V_total as the sum of the three ratios but Table III "
        "prints their mean, so the V_total compared below is the mean."
    )

    doc.h(2, "Table I: training time and epochs")
    paper_rows = {(r.model, r.n): r for r in paper.TABLE_I}
    rows = []
    for r in results.train_rows:
        pr = paper_rows.get((r.model, None if r.model == "s2m" else r.n))
        rows.append([
            MODEL_LABEL.get(r.model, r.model), "—" if r.n is None or r.model == "s2m" else str(r.n),
            str(r.epochs), _time(r.wall_time_s), _g(r.best_val_loss), _g(r.trivial_val_loss),
            _g(r.val_loss_teacher_forced), _g(r.trivial_val_loss_one_step),
            str(pr.epochs) if pr else "—", _time(pr.time_s) if pr else "—",
        ])  # fmt: skip
    if rows:
        doc.table(
            ["model", "N", "epochs", "time", "best val loss (N)", "trivial (N)",
             "val loss (1 step)", "trivial (1 step)", "paper epochs", "paper time"], rows,
        )  # fmt: skip
        doc.p("Validation losses are weighted normalised MSE on held-out episodes. \"(N)\": "
              "free-running windows of N steps, against holding each window's first state; "
              "\"(1 step)\": teacher forced, against \"next = current\".")  # fmt: skip
    else:
        doc.p("No training runs.")
    if results.settings.get("machine"):
        doc.p(f"Our machine: {results.settings['machine']}. Paper: Ryzen 7 3700X, RTX 2080.")

    doc.h(2, "Table II: success per model, N, command and paper height")
    cells = _cells(results)
    heights = _heights_run(results) or list(paper.HEIGHTS_MM)
    rows = []
    for model, n, cmd in _columns(results):
        runs_row = [cells.get((model, n, cmd, h)) for h in heights]
        if not any(runs_row):
            continue
        row = [_col_label(model, n, cmd)]
        for h, runs in zip(heights, runs_row, strict=True):
            mark = MARK[paper.paper_cell(h, model, n, cmd)]
            row.append(f"{sum(runs)}/{len(runs)} (paper {mark})" if runs else f"— (paper {mark})")
        rows.append(row)
    if rows:
        doc.table(["model / N / command"] + [f"{h:g} mm" for h in heights], rows)
    else:
        doc.p("No autonomous runs.")
    rates = _rates(results)
    rate_rows = []
    for model in paper.MODELS:
        if model in rates:
            pk, pn = paper.table_ii_success_rate(model)
            rate_rows.append([
                MODEL_LABEL[model], _pct(*rates[model]),
                f"{100 * paper.SUCCESS_RATE_TEXT[model]:.1f} %", _pct(pk, pn),
            ])  # fmt: skip
    if rate_rows:
        doc.p("Success rate per model (all runs of all cells):")
        doc.table(["model", "ours", "paper (text)", "paper (Table II cells)"], rate_rows)

    failed = [c for c in results.run_cells if not c.success]
    if failed:
        doc.p(f"Failed runs ({len(failed)}), with the reason each was judged a failure:")
        shown = failed[:MAX_FAILURES_LISTED]
        items = [
            f"{_col_label(c.model, None if c.model == 's2m' else c.n, c.command)}, "
            f"{c.height_mm:g} mm, seed {c.seed}: {c.reason}"
            for c in shown
        ]
        if len(failed) > len(shown):
            items.append(f"… and {len(failed) - len(shown)} more")
        doc.ul(items)

    doc.h(2, "Table III: variance ratios conv/fb, S2SM")
    if results.variance_ratios:
        rows = []
        keys = sorted(results.variance_ratios, key=lambda k: (k[0], -k[1]))
        for n, h in keys:
            r = results.variance_ratios[(n, h)]
            pr = paper.TABLE_III.get((n, h))
            row = [str(n), f"{h:g}"]
            for attr in ("theta", "omega", "tau", "mean"):
                row += [_f(getattr(r, attr)), _f(getattr(pr, attr)) if pr else "—"]
            rows.append(row)
        doc.table(
            ["N", "height (mm)", "V_θ ours", "V_θ paper", "V_ω ours", "V_ω paper",
             "V_τ ours", "V_τ paper", "V_total ours", "V_total paper"], rows,
        )  # fmt: skip
        doc.p("V_total is the mean of the three ratios, as Table III prints it (eq. 22's sum / 3).")
    else:
        doc.p("No variance ratios (needs S2SM runs with both conv and fb).")

    doc.h(2, "Amplitude difference of θ1 and τ1 at 45 mm, N = 5")
    if results.amplitude_differences:
        doc.table(
            ["model / command", "|Δ amplitude θ1| (rad)", "|Δ amplitude τ1| (N m)"],
            [[_col_label(r.model, None, r.command), _g(r.theta1_rad), _g(r.tau1_nm)]
             for r in results.amplitude_differences],
        )  # fmt: skip
        if amp_png is not None:
            doc.img(
                os.path.relpath(amp_png, out_dir),
                "Absolute amplitude difference between autonomous and training data "
                "(paper's figure fig:integ); amplitude = (P95 − P5) / 2.",
            )
    else:
        doc.p("No amplitude data.")

    if results.sudden_changes:
        doc.h(2, "Sudden change of the paper height")
        doc.p("Not a table of the paper, which motivates S2SM by stability under sudden "
              "environmental changes: the paper height changes during the run (schedule "
              "`H0,H1@t`: H0 mm, then H1 mm from t s). Success as in Table II.")  # fmt: skip
        schedules = sorted({r.schedule for r in results.sudden_changes})
        by_key = {(r.model, r.n, r.command, r.schedule): r for r in results.sudden_changes}
        keys = sorted({(r.model, r.n, r.command) for r in results.sudden_changes},
                      key=lambda k: (k[0] != "s2m", k[0], k[1] or 0, k[2]))  # fmt: skip
        rows = []
        for model, n, cmd in keys:
            row = [_col_label(model, n, cmd)]
            for sc in schedules:
                r = by_key.get((model, n, cmd, sc))
                row.append(f"{r.successes}/{r.runs}" if r else "—")
            rows.append(row)
        doc.table(["model / N / command"] + [f"{sc} mm@s" for sc in schedules], rows)

    if results.figure_paths:
        doc.h(2, "Trajectories")
        for caption, p in results.figure_paths.items():
            p = Path(p)
            rel = os.path.relpath(p if p.is_absolute() else out_dir / p, out_dir)
            doc.img(Path(rel).as_posix(), caption)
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
