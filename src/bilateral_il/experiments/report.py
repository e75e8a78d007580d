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

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bilateral_il.evaluation import paper
from bilateral_il.evaluation.stats import CELL_SUCCESS_RATE
from bilateral_il.experiments.agreement import agreement_statements, headline_findings
from bilateral_il.experiments.document import _Cell, _Doc
from bilateral_il.experiments.report_diagnostics import hold_note, section_diagnostics
from bilateral_il.experiments.results import (
    AmplitudeRow,
    ReproductionResults,
    RobustnessRow,
    RunCell,
    SuddenChangeRow,
    TrainRow,
    table_n,
)
from bilateral_il.experiments.tallies import (
    MARK,
    MODEL_LABEL,
    _cell_key,
    _col_key,
    _col_label,
    _columns,
    _f,
    _fid_values,
    _g,
    _heights,
    _heights_of,
    _interval,
    _is_ok_rate,
    _loose_of,
    _mean_range,
    _model_rates,
    _num,
    _ok,
    _ours_better,
    _pair_signs,
    _paper_better,
    _protocol_cells,
    _rate,
    _rate_class,
    _table_iii,
    _Tally,
    _tally,
    _time,
    _top_failure,
    _train_groups,
)
from bilateral_il.io import atomic_path, write_bytes_atomic

# The result types and the agreement sentences are re-exported: callers import them from here.
__all__ = [
    "AmplitudeRow",
    "CELL_SUCCESS_RATE",
    "ReproductionResults",
    "RobustnessRow",
    "RunCell",
    "SuddenChangeRow",
    "TrainRow",
    "agreement_statements",
    "headline_findings",
    "plot_amplitude_differences",
    "write_report",
]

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
    return {(c.model, table_n(c.model, c.n), c.command, c.schedule): c.path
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
            path = clips.get((model, table_n(model, n), cmd, "45"))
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


def _fidelity_rows(groups: Mapping[Any, _Tally], label, columns=FIDELITY_COLUMNS) -> list[list[str]]:
    rows = []
    for key, t in groups.items():
        row = [*label(key), str(t.n)]
        for name, _, digits in columns:
            vals = _fid_values(t.cells, name)
            row.append(_f(float(np.median(vals)), digits) if vals else "—")
        row.append(_top_failure(t.cells))
        rows.append(row)
    return rows


def _section_fidelity(
    doc: _Doc, test: list[RunCell], columns=FIDELITY_COLUMNS, intro: str | None = None
) -> None:
    doc.h(2, "Fidelity to the demonstrations (test protocol)")
    if not any(isinstance(c.metrics.get("fidelity"), Mapping) for c in test):
        doc.p("No fidelity figures in these results (they need the demonstrations' references).")
        return
    doc.p(intro or (
        "Medians over each cell's test runs, against the demonstrations at the nearest training "
        "height (1.00 = as demonstrated; the strict rule asks amplitude ±15 %, period ±10 %, "
        "stroke ratio ≥ 0.80). Cycle RMS: distance of the run's (θ1, θ2, θ3) cycles from the "
        "demonstrations' mean cycle. Last column: the strict criterion failed most often "
        "(runs failing it / runs)."
    ))  # fmt: skip
    header = [h for _, h, _ in columns]
    cols = _columns(test)
    by_col = _tally(test, _col_key)
    groups = {k: by_col[k] for k in cols if k in by_col}
    doc.table(
        ["model / N / command", "runs", *header, "most common failure"],
        _fidelity_rows(groups, lambda k: [_col_label(*k)], columns),
    )
    by_cell = _tally(test, _cell_key)
    order = {c: i for i, c in enumerate(cols)}
    heights = _heights_of(test)
    keys = sorted(by_cell, key=lambda k: (order.get(k[:3], 99), heights.index(k[3])))
    doc.details("Per height")
    doc.table(
        ["model / N / command", "height", "runs", *header, "most common failure"],
        _fidelity_rows(
            {k: by_cell[k] for k in keys}, lambda k: [_col_label(*k[:3]), f"{k[3]:g} mm"], columns
        ),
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
    note = hold_note(results.run_cells)
    if note:
        doc.p(note)


def _section_dev(doc: _Doc, results: ReproductionResults, loose_text: str = "passes A and B") -> None:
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
        doc.p(f"Loose rule ({loose_text}):")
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


def _n_cell(model: str, n: int | None) -> str:
    """Table I's N column: "—" for S2M, "k=10" for the ACT families (their chunk size)."""
    return "—" if n is None else (f"k={n}" if model in ("act", "lerobot_act") else str(n))


def _section_table_i(doc: _Doc, results: ReproductionResults) -> None:
    doc.h(2, "Table I: training time and epochs")
    groups = _train_groups(results)
    paper_rows = {(r.model, r.n): r for r in paper.TABLE_I}
    rows = []
    for (model, n), trs in groups.items():
        pr = paper_rows.get((model, n))
        seeds = sorted({r.train_seed for r in trs})
        rows.append([
            MODEL_LABEL.get(model, model), _n_cell(model, n),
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
          "against \"next = current\". ACT (k = its chunk size): L1 over the chunk of k steps "
          "(weighted, normalised units) against holding the current state; \"(1 step)\": the "
          "chunk's first step.")  # fmt: skip
    machine = results.settings.get("machine")
    if machine:
        doc.p(f"Our machine: {machine}. Paper: Ryzen 7 3700X, RTX 2080.")
    prov = results.settings.get("provenance")
    if prov:
        commit = prov.get("commit") or "unknown"
        dirty = " (with uncommitted changes)" if prov.get("dirty") else ""
        stages = ", ".join(f"{k} {v:.0f} s" for k, v in (prov.get("stages_s") or {}).items())
        doc.p(f"Provenance: commit {commit}{dirty}; command `{prov.get('command')}`; finished "
              f"{prov.get('finished_utc')} on {prov.get('machine')}; stages: {stages or '—'}.")  # fmt: skip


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
        by_key.setdefault((r.model, table_n(r.model, r.n), r.command, r.schedule), []).append(r)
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
    by_key = {(r.model, table_n(r.model, r.n), r.command, r.condition): r for r in results.robustness}
    sudden: dict[tuple, list[SuddenChangeRow]] = {}
    for r in results.sudden_changes:
        sudden.setdefault((r.model, table_n(r.model, r.n), r.command, r.schedule), []).append(r)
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


def _task_of(results: ReproductionResults) -> str:
    preset = results.settings.get("preset") if isinstance(results.settings, Mapping) else None
    return (preset.get("task") if isinstance(preset, Mapping) else None) or "arcs"


def task_findings(results: ReproductionResults) -> list[str]:
    """A task's headline numbers: strict and loose per family, and fb against conv."""
    out = []
    for proto in ("test", "dev"):
        cells = _protocol_cells(results, proto)
        rates = _model_rates(cells)
        if not rates:
            continue
        parts = [f"{MODEL_LABEL.get(m, m)} {_rate(r.k, r.n)} (loose {_rate(r.k_loose, r.n_loose)})"
                 for m, r in sorted(rates.items(), key=lambda kv: -kv[1].k / max(1, kv[1].n))]  # fmt: skip
        out.append(f"Strict success on the {proto} protocol, best first: {'; '.join(parts)}.")
        if proto != "test":
            continue
        for model in sorted({c.model for c in cells}):
            by = {cmd: [c for c in cells if c.model == model and c.command == cmd] for cmd in ("conv", "fb")}
            if not (by["conv"] and by["fb"]):
                continue
            k = {cmd: sum(bool(c.success) for c in v) for cmd, v in by.items()}
            kl = {cmd: sum(bool(_loose_of(c)) for c in v) for cmd, v in by.items()}
            n = {cmd: len(v) for cmd, v in by.items()}
            out.append(
                f"{MODEL_LABEL.get(model, model)}, force feedback (fb) against the conventional command "
                f"(conv): strict {_rate(k['fb'], n['fb'])} against {_rate(k['conv'], n['conv'])}; "
                f"loose {_rate(kl['fb'], n['fb'])} against {_rate(kl['conv'], n['conv'])}."
            )
    return out


def _build(results: ReproductionResults, out_dir: Path, amp_png: Path | None) -> _Doc:
    if _task_of(results) != "arcs":
        return _build_task(results, out_dir)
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
    section_diagnostics(doc, results)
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
    _tail(doc, results, test, out_dir)
    return doc


def _build_task(results: ReproductionResults, out_dir: Path) -> _Doc:
    """The report of a task other than the paper's arcs: no paper columns (docs/tasks.md)."""
    from bilateral_il.tasks import get_task

    task = get_task(_task_of(results))
    doc = _Doc()
    test = _protocol_cells(results, "test")
    doc.h(1, f"bilateral-il on the {task.name} task: {task.description}")
    doc.p(
        f"{task.rule_text} Success is decided from the simulator's ground truth. A cell counts as ✓ "
        f"when at least {100 * CELL_SUCCESS_RATE:.0f} % of its runs succeeded; rates are k/n [95 % "
        "Wilson interval]. The paper did not run this task, so there is no paper column."
    )
    doc.h(2, "Headline findings")
    doc.ul(task_findings(results) or ["No autonomous runs."])
    doc.h(2, "Success per model, N, command and paper height (test protocol)")
    if test:
        doc.legend()
        _rate_table(doc, test, loose=False, with_paper=False, clips=_clip_links(results, "test"))
        if any(_loose_of(c) is not None for c in test):
            doc.p(f"The same cells under the loose rule ({task.loose_text}):")
            _rate_table(doc, test, loose=True, with_paper=False)
        doc.p("Per model, all test runs of all cells:")
        _model_totals(doc, test, with_paper=False)
    else:
        doc.p("No autonomous runs.")
    _section_fidelity(doc, test, task.fidelity_columns, (
        "Medians over each cell's test runs, against the demonstrations at the nearest training "
        "height. Last column: the strict criterion failed most often (runs failing it / runs)."))  # fmt: skip
    _section_table_iii(doc, results)
    _section_dev(doc, results, task.loose_text)
    _section_seeds(doc, results)
    section_diagnostics(doc, results)
    _section_table_i(doc, results)
    _section_sudden(doc, results)
    _section_robustness(doc, results)
    _tail(doc, results, test, out_dir)
    return doc


def _tail(doc: _Doc, results: ReproductionResults, test: list[RunCell], out_dir: Path) -> None:
    """Clips, figures, the failed runs and the settings (every report ends with them)."""
    if results.clips:
        doc.h(2, "Clips")
        doc.p("One run per Table II row at 45 mm and per sudden-change row (training seed 0, the "
              "first run seed), replayed from its 1 kHz record at 30 fps: the pen inks the paper "
              "while it touches it; A is red, B blue. `bilateral-il render RUN --out clip.mp4` "
              "renders any run in full (docs/videos.md).")  # fmt: skip
        for c in results.clips:
            where = f"{c.schedule} mm" if c.protocol == "test" else f"sudden change {c.schedule} mm@s"
            doc.video(c.path, f"{_col_label(c.model, table_n(c.model, c.n), c.command)}, {where}, "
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
            f"{_col_label(c.model, table_n(c.model, c.n), c.command)}, {c.height_mm:g} mm, "
            f"training seed {c.train_seed}, seed {c.seed}: {c.reason}"
            for c in shown
        ]
        if len(failed) > len(shown):
            items.append(f"… and {len(failed) - len(shown)} more")
        doc.ul(items)

    if results.settings:
        doc.h(2, "Settings")
        doc.table(["setting", "value"], _setting_rows(results.settings))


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
