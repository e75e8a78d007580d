"""The report's "Diagnostics" section and Table III's note on noise-like channels.

How far each model is from what the execution path allows (docs/evaluation.md,
"Diagnostics"): the replay baseline (the demonstrations' own S and M through the same
runner), every configuration's open-loop step slope, and its closed-loop θ1 period and
amplitude on the dev and the test protocol.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence

import numpy as np

from bilateral_il.execution.diagnostics import median_fidelity
from bilateral_il.experiments.document import _Doc
from bilateral_il.experiments.results import ReproductionResults, RunCell, table_n
from bilateral_il.experiments.tallies import _f, _protocol_cells

#: A Table III channel group whose V lies within this band of V_hold, the V of "repeat the
#: value of one policy step earlier", in both commands is reported as mostly noise-like change.
HOLD_BAND = (0.8, 1.25)
#: The channel groups of Table III (eqs. 16–18).
GROUPS = {"θ": slice(0, 3), "ω": slice(3, 6), "τ": slice(6, 9)}


def _label(model: str, n: int | None) -> str:
    n = table_n(model, n)
    return model.upper() + ("" if n is None else f" N={n}")


def _config_of(name: str) -> str:
    """``"s2sm-n5-s1"`` → ``"s2sm-n5"`` (the model folder name without its training seed)."""
    return name.rsplit("-s", 1)[0]


def _range(vals: Sequence[float]) -> str:
    vals = [v for v in vals if v is not None and np.isfinite(v)]
    if not vals:
        return "—"
    if len(vals) == 1:
        return _f(vals[0])
    return f"{_f(float(np.mean(vals)))} ({_f(min(vals))}–{_f(max(vals))})"


def section_diagnostics(doc: _Doc, results: ReproductionResults) -> None:
    """Replay baseline, step slopes and closed-loop speed per configuration."""
    diag = results.diagnostics or {}
    if not diag:
        return
    doc.h(2, "Diagnostics: how far the models are from what the execution path allows")
    replay = diag.get("replay") or []
    if replay:
        doc.p(
            "Replay baseline: every demonstration's own S and M, sampled every 20 ms, replayed "
            "through the same runner at its own height and start seed, and judged by the same "
            "strict rule. It is what a perfect open-loop prediction of the demonstration gives, "
            "so the gap between a model's row and this one is the learned closed loop's."
        )
        doc.table(
            ["command", "runs", "strict", "loose", "θ1 period ratio", "θ1 amplitude ratio"],
            [[r["command"], str(r["n"]), f"{r['strict']}/{r['n']}", f"{r['loose']}/{r['n']}",
              _f(r.get("period_ratio")), _f(r.get("amplitude_ratio"))] for r in replay],
        )  # fmt: skip
    slopes: Mapping[str, Mapping] = diag.get("step_slopes") or {}
    by_config: dict[str, list[Mapping]] = {}
    for name, sl in slopes.items():
        by_config.setdefault(_config_of(name), []).append(sl)
    cells = results.run_cells
    rows = []
    keys = sorted({(c.model, c.n) for c in cells}, key=lambda k: (k[0], k[1] or 0))
    for model, n in keys:
        config = f"{model}-n{n}" if table_n(model, n) is not None else model
        sl = by_config.get(config) or []
        row = [_label(model, n),
               _range([s["master"][0] for s in sl]), _range([s["master_calibration"][0] for s in sl]),
               _range([s["slave"][0] for s in sl if s.get("slave")])]  # fmt: skip
        for proto in ("dev", "test"):
            for cmd in ("conv", "fb"):
                mine = [
                    c for c in _protocol_cells(results, proto) if (c.model, c.n, c.command) == (model, n, cmd)
                ]
                per, amp = (
                    median_fidelity([c.metrics for c in mine], "theta1_period_ratio"),
                    median_fidelity([c.metrics for c in mine], "theta1_amplitude_ratio"),
                )
                row.append("—" if not mine else f"{_f(per)} · {_f(amp)}")
        rows.append(row)
    if rows:
        doc.p(
            "Open-loop step slope: on the validation demonstrations, teacher forced, the slope of "
            "the predicted 20 ms θ1 step on the true one (M̂: the lead θ̂_m[t+1] − θ_s[t] the "
            "model commands; Ŝ: the slave's own step), mean (min–max) over training seeds; "
            "below 1 the prediction is shrunk (or part of the true step is unpredictable), the "
            "calibration slope (true on predicted) is 1 for a calibrated prediction. Closed loop: "
            "median θ1 period ratio · amplitude ratio against the demonstrations (1 · 1 is the "
            "demonstrated speed and swing; the strict rule allows ±10 % · ±15 %)."
        )
        doc.table(
            ["model", "step slope M̂ θ1", "calibration θ1", "step slope Ŝ θ1", "dev conv", "dev fb",
             "test conv", "test fb"],
            rows,
        )  # fmt: skip


def hold_note(cells: Sequence[RunCell]) -> str | None:
    """A sentence naming the Table III cells and channel groups whose V is mostly the 20 ms change.

    Per S2SM test cell (N, height) and command, V (eqs. 16–18) and V_hold (the same V for
    "S_res one policy step earlier" as the prediction) are averaged over the runs; a group
    (θ, ω, τ) is named where V / V_hold lies in :data:`HOLD_BAND` in both commands: the model
    does about as well as repeating the current value there (well above the band, the
    prediction is worse than that, which the ratio then does measure).
    """
    groups: dict[tuple[int, float, str], tuple[list, list]] = {}
    for c in cells:
        if (c.protocol or "test") != "test" or c.model != "s2sm" or c.n is None:
            continue
        v, h = c.metrics.get("variances"), c.metrics.get("variances_hold")
        if v is None or h is None:
            continue
        g = groups.setdefault((c.n, float(c.height_mm), c.command), ([], []))
        g[0].append(np.asarray(v, dtype=float))
        g[1].append(np.asarray(h, dtype=float))
    flagged: dict[str, list[str]] = {}
    shares: dict[str, list[float]] = {}
    for n, height in sorted({(n, h) for n, h, _ in groups}):
        if (n, height, "conv") not in groups or (n, height, "fb") not in groups:
            continue
        for name, sl in GROUPS.items():
            both = []
            for cmd in ("conv", "fb"):
                v, h = groups[(n, height, cmd)]
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)
                    both.append(float(np.nanmean(np.nanmean(v, axis=0)[sl] / np.nanmean(h, axis=0)[sl])))
            if all(np.isfinite(b) and HOLD_BAND[0] <= b <= HOLD_BAND[1] for b in both):
                flagged.setdefault(name, []).append(f"N={n} {height:g} mm")
                shares.setdefault(name, []).extend(both)
    if not flagged:
        return None
    parts = [
        f"V_{name} in {len(where)} cell(s) ({', '.join(where)}; V / V_hold {min(shares[name]):.2f}–"
        f"{max(shares[name]):.2f})"
        for name, where in flagged.items()
    ]
    return (
        "Where the model predicts a channel about as well as repeating its value of one policy step "
        f"earlier (V within {HOLD_BAND[0]:g}–{HOLD_BAND[1]:g} × that V_hold, conv and fb alike), the "
        "ratio of that channel mostly measures 20 ms of noise-like change, not the command: "
        + "; ".join(parts)
        + "."
    )
