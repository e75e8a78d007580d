"""Where we agree with the paper and where not: sentences generated from the numbers.

:func:`agreement_statements` (Table II cells, success rates, Table III, amplitudes, training
times) and :func:`headline_findings` (the few numbers a reader needs first). Table II and III
use the test protocol only; a cell of ours is ✓ at a strict success rate of at least
:data:`~bilateral_il.evaluation.stats.CELL_SUCCESS_RATE`.
"""

from __future__ import annotations

import numpy as np

from bilateral_il.evaluation import paper
from bilateral_il.evaluation.stats import CELL_SUCCESS_RATE, wilson_interval
from bilateral_il.experiments.results import ReproductionResults
from bilateral_il.experiments.tallies import (
    MARK,
    MODEL_LABEL,
    _cell_key,
    _col_label,
    _columns,
    _failed_criteria,
    _heights,
    _heights_of,
    _loose_of,
    _model_rates,
    _ok,
    _ours_better,
    _paper_better,
    _protocol_cells,
    _rate_pct,
    _table_iii,
    _tally,
    _time,
    _train_groups,
)

__all__ = ["agreement_statements", "headline_findings"]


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


def _best_family(rates: dict) -> list[str]:
    """Which family imitates best here (strict, test protocol, every N and command), by how much."""
    fams = sorted((m for m in rates if rates[m].n), key=lambda m: (-rates[m].k / rates[m].n, m))
    if len(fams) < 2:
        return []
    a, b = rates[fams[0]], rates[fams[1]]
    rest = "; ".join(f"{MODEL_LABEL.get(m, m)} {_rate_pct(rates[m].k, rates[m].n)}" for m in fams[1:])
    return [
        f"The family that imitates best here (strict, test protocol, all its configurations and "
        f"commands): {MODEL_LABEL.get(fams[0], fams[0])} {_rate_pct(a.k, a.n)}, "
        f"{100 * (a.k / a.n - b.k / b.n):.0f} points above the next; then {rest}."
    ]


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
        out += _best_family(rates)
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
