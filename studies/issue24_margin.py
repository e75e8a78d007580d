"""Issue 24 study: does a selection rule that reads *how far inside* the strict rule a candidate
draws choose better than one that counts strict successes?

The lottery study (docs/training.md, "The lottery, measured") found that a training seed's closed
loop settles at its own θ1 amplitude and radius, and that the seeds sit near the strict rule's
thresholds (+15 % amplitude above all). The race of ``train`` counts strict successes on 12
selection runs, which cannot tell a candidate at 1.12× from one at 1.16×, nor one that passes at
1.14× everywhere from one that passes at 1.02×. This study trains each seed once, keeps every
candidate the race would see (the val-best weights and the snapshots), and runs each candidate
on the selection seeds (5500+, dev heights) and on the dev-report seeds (5000+, dev heights), so
that selection rules can be compared offline on the same candidates: the chosen candidate's
dev-report strict rate is the rule's result. Dev protocol only; never the test heights or seeds.

Usage::

    python studies/issue24_margin.py NAME [model=act] [key=value ...] [seeds=20,21] [runs=4] [select_runs=4]
    python studies/issue24_margin.py --compare [NAME] [sizes=1,3] [seeds=44-73]  # every rule, K seeds a call

One JSON row per (training seed, candidate) goes to studies/issue24_margin.jsonl, with the
provenance block; a row keeps each run's strict verdict, failed criteria and fidelity ratios.
"""

from __future__ import annotations

import json
import math
import shutil
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import DATA, OUT, ROWS, RUN_S, config_and_fit, parse  # noqa: E402

from bilateral_il.datasets import load_dataset  # noqa: E402
from bilateral_il.evaluation.margins import run_margin  # noqa: E402
from bilateral_il.evaluation.scores import dev_score  # noqa: E402
from bilateral_il.evaluation.stats import wilson_interval  # noqa: E402
from bilateral_il.experiments.provenance import provenance  # noqa: E402
from bilateral_il.experiments.selection import DEV_HEIGHTS_MM, Selection, _candidates, closed_loop_rows_many  # noqa: E402

LOG = ROWS / "issue24_margin.jsonl"
DEV_SEED0 = 5000
FIELDS = ("theta1_amplitude_ratio", "theta1_period_ratio", "stroke_ratio", "contact_fraction",
          "max_gap_periods", "force_p99_ratio")  # fmt: skip


def compact(row: dict, height: float, seed: int) -> dict:
    """What a selection rule may read of one run (a task judge's row)."""
    fid = row.get("fidelity") or {}
    return {
        "command": row["command"], "height": height, "seed": seed, "success": bool(row["success"]),
        "failed": list((row.get("strict") or {}).get("failed") or ()),
        "fidelity": {k: fid.get(k) for k in FIELDS},
    }  # fmt: skip


def runs_of(policies, seed0: int, n: int, refs, heights: tuple[float, ...] = DEV_HEIGHTS_MM) -> list:
    """Every policy at ``heights`` (the dev heights) × seeds ``seed0 … seed0 + n − 1``, conv and fb."""
    sel = Selection(runs_per_height=n, duration_s=RUN_S, heights_mm=heights)
    seeds = list(range(seed0, seed0 + n))
    envs = [(h, s) for h in heights for s in seeds]
    # rows: per command, the envs in order
    return [[compact(r, *envs[i % len(envs)]) for i, r in enumerate(rows)]
            for rows in closed_loop_rows_many(policies, sel, refs, seeds)]  # fmt: skip


def study_args(argv: list[str]) -> tuple[str, dict, dict]:
    """``NAME [key=value ...]`` -> (name, the study's settings, the training config's keys)."""
    kv = dict(a.split("=", 1) for a in argv[1:])
    opts = {"seeds": [int(s) for s in kv.pop("seeds", "20").split(",")], "runs": int(kv.pop("runs", "4")),
            "select_runs": int(kv.pop("select_runs", "4")), "snapshots": int(kv.pop("snapshots", "6")),
            "data": Path(kv.pop("data", str(DATA)))}  # fmt: skip
    cfg_kw = {k: parse(v) for k, v in kv.items()}
    cfg_kw.setdefault("model", "act")
    return argv[0], opts, cfg_kw


def train_with_snapshots(cfg_kw: dict, seed: int, snapshots: int, episodes, out: Path) -> float:
    """Train one seed into ``out`` keeping ``snapshots`` snapshots (the race's candidates); seconds."""
    t0 = time.perf_counter()
    cfg, fn = config_and_fit(cfg_kw, seed)
    fn(replace(cfg, snapshot_every=max(1, cfg.max_epochs // snapshots)), episodes, out, overwrite=True)
    return time.perf_counter() - t0


def main(argv: list[str]) -> None:
    t_all = time.time()
    name, opts, cfg_kw = study_args(argv)
    seeds, runs, select_runs, snapshots = opts["seeds"], opts["runs"], opts["select_runs"], opts["snapshots"]
    torch.set_num_threads(1)
    ds = load_dataset(opts["data"])
    for seed in seeds:
        out = OUT.parent / "study24m" / f"{name}_s{seed}"
        t_train = train_with_snapshots(cfg_kw, seed, snapshots, ds.episodes, out)
        cands = _candidates(out)
        pols = [p for _, _, p in cands]
        refs = pols[0].references
        t1 = time.perf_counter()
        sel_rows = runs_of(pols, 5500, select_runs, refs)
        dev_rows = runs_of(pols, DEV_SEED0, runs, refs)
        t_runs = time.perf_counter() - t1
        prov = provenance(argv=[sys.argv[0], *argv], started=t_all)
        with open(LOG, "a") as f:
            for (label, _, _), s_rows, d_rows in zip(cands, sel_rows, dev_rows, strict=True):
                f.write(json.dumps({"name": name, "seed": seed, "cfg": cfg_kw, "candidate": label,
                                    "select": s_rows, "dev": d_rows, "train_s": round(t_train, 1),
                                    "runs_s": round(t_runs, 1), "provenance": prov}) + "\n")  # fmt: skip
        got = [sum(r["success"] for r in d) for d in dev_rows]
        print(name, seed, f"train {t_train:.0f}s runs {t_runs:.0f}s", "dev strict per candidate",
              dict(zip([c[0] for c in cands], got, strict=True)), flush=True)  # fmt: skip
        shutil.rmtree(out / "snapshots", ignore_errors=True)


# --------------------------------------------------------------------------- rules


def _first(rows: list[dict], n: int) -> list[dict]:
    """The runs of the first ``n`` selection seeds of each height and command."""
    seeds = sorted({r["seed"] for r in rows})[:n]
    return [r for r in rows if r["seed"] in seeds]


def _dev_like(rows: list[dict]) -> list[dict]:
    return [{"success": r["success"], "fidelity": r["fidelity"], "strict": {"failed": r["failed"]},
             "command": r["command"]} for r in rows]  # fmt: skip


def rule_count(rows: list[dict]) -> float:
    """``train``'s race today: strict successes first, mean closeness as the tie-break."""
    return dev_score(_dev_like(rows))["score"]


def rule_margin(rows: list[dict]) -> float:
    """Mean over the runs of the margin to the strict rule (clipped to [−1, 1])."""
    return float(np.mean([run_margin(r) for r in _dev_like(rows)]))


RULES = {
    "race (strict count, 12 runs)": (rule_count, 2),
    "race (strict count, 24 runs)": (rule_count, 4),
    "margin (12 runs)": (rule_margin, 2),
    "margin (24 runs)": (rule_margin, 4),
}
#: Successive halving as ``train`` runs it (:func:`~bilateral_il.experiments.selection.race`,
#: the real code on the stored runs): (label, Selection fields).
RACES = {
    "train today: 1 round of 12 runs": {"runs_per_height": 2, "rounds": 1},
    "quick preset: 1 round of 6 runs": {"runs_per_height": 1, "rounds": 1},
    "halving, 2 rounds of 6 runs": {"runs_per_height": 1, "rounds": 2},
    "halving, 3 rounds of 6 runs": {"runs_per_height": 1, "rounds": 3},
    "halving, 4 rounds of 6 runs": {"runs_per_height": 1, "rounds": 4},
    "halving, 2 rounds of 12 runs (count)": {"runs_per_height": 2, "rounds": 2},
    "halving, 2 rounds of 12 runs (margin)": {"runs_per_height": 2, "rounds": 2, "rule": "margin"},
}


class _Stored:
    """A candidate whose runs are the stored ones (the race asks for them by seed)."""

    kind = "act"

    def __init__(self, rows: list[dict]) -> None:
        self.rows = rows


def race_pick(cands: list[dict], fields: dict) -> dict:
    """The candidate :func:`race` keeps, fed the stored selection runs."""
    from unittest import mock

    from bilateral_il.experiments import selection as sel

    def stored(pols, selection, refs, seeds):
        return [_dev_like([r for r in p.rows if r["seed"] in seeds]) for p in pols]

    with mock.patch.object(sel, "closed_loop_rows_many", stored):
        best, _ = sel.race([(c["candidate"], _Stored(c["select"])) for c in cands], Selection(**fields), None)
    return cands[best]


def compare(
    name: str | None = None,
    log: Path = LOG,
    sizes: tuple[int, ...] = (1, 3),
    only_seeds: set[int] | None = None,
) -> str:
    """Every rule for calls of ``sizes`` consecutive training seeds (the rows of ``only_seeds``)."""
    rows = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    if only_seeds is not None:
        rows = [r for r in rows if r["seed"] in only_seeds]
    names = sorted({r["name"] for r in rows}) if name is None else [name]
    out = []
    for nm in names:
        by_seed: dict[int, list[dict]] = {}
        for r in rows:
            if r["name"] == nm:
                by_seed.setdefault(r["seed"], []).append(r)
        seeds = sorted(by_seed)
        n_dev = len(by_seed[seeds[0]][0]["dev"])
        words = {1: "one seed", 3: "three seeds", 5: "five seeds"}
        calls = {f"{words.get(k, f'{k} seeds')} a call": [seeds[i : i + k]
                                                          for i in range(0, len(seeds) - k + 1, k)]
                 for k in sizes}  # fmt: skip
        out.append(f"## {nm}: training seeds {', '.join(map(str, seeds))}; {n_dev} dev runs a candidate")
        for how, groups in calls.items():
            if not groups:
                continue
            out.append(f"\n### {how} ({len(groups)} calls)\n")
            out.append("| rule | dev strict of the chosen (per call) | min / median / max | pooled |")
            out.append("|---|---|---|---|")
            rules = {"val-best weights": None, **RULES, **RACES, "oracle (best dev report)": "oracle"}
            for label, rule in rules.items():
                got = []
                for g in groups:
                    cands = [c for s in g for c in by_seed[s]]
                    if rule is None:
                        pick = next(c for c in cands if c["candidate"] == "val")  # the first seed's
                    elif rule == "oracle":
                        pick = max(cands, key=lambda c: sum(x["success"] for x in c["dev"]))
                    elif isinstance(rule, dict):
                        pick = race_pick(cands, rule)
                    else:
                        fn, n = rule
                        pick = max(cands, key=lambda c, fn=fn, n=n: fn(_first(c["select"], n)))
                    got.append(sum(x["success"] for x in pick["dev"]))
                srt = sorted(got)
                tot, n = sum(got), n_dev * len(got)
                lo, hi = wilson_interval(tot, n)
                out.append(f"| {label} | {', '.join(map(str, got))} (of {n_dev}) | {srt[0]} / "
                           f"{srt[len(srt) // 2]} / {srt[-1]} | {tot}/{n}, {100 * tot / n:.0f} % "
                           f"[{100 * lo:.0f}–{100 * hi:.0f} %] |")  # fmt: skip
        # how well each rule's selection score predicts the dev report, over every candidate
        cands = [c for s in seeds for c in by_seed[s]]
        dev = np.array([sum(x["success"] for x in c["dev"]) for c in cands], float)
        out.append("\nRank correlation (Spearman) of each rule's selection score with the dev report, "
                   f"over all {len(cands)} candidates:\n")  # fmt: skip
        for label, (fn, n) in RULES.items():
            sc = np.array([fn(_first(c["select"], n)) for c in cands])
            out.append(f"- {label}: {_spearman(sc, dev):.2f}")
        out.append("")
    return "\n".join(out)


def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    def ranks(x):
        order = np.argsort(x, kind="mergesort")
        r = np.empty(len(x))
        r[order] = np.arange(len(x))
        for v in np.unique(x):  # average ranks of ties
            r[x == v] = r[x == v].mean()
        return r

    ra, rb = ranks(a), ranks(b)
    if ra.std() == 0 or rb.std() == 0:
        return math.nan
    return float(np.corrcoef(ra, rb)[0, 1])


if __name__ == "__main__":
    if sys.argv[1:2] == ["--compare"]:
        # --compare [NAME] [sizes=1,3,5] [seeds=44-73]: calls of that many consecutive seeds
        pos = [a for a in sys.argv[2:] if "=" not in a]
        kv = dict(a.split("=", 1) for a in sys.argv[2:] if "=" in a)
        lo_hi = [int(x) for x in kv["seeds"].split("-")] if "seeds" in kv else None
        print(compare(pos[0] if pos else None, sizes=tuple(int(x) for x in kv.get("sizes", "1,3").split(",")),
                      only_seeds=set(range(lo_hi[0], lo_hi[-1] + 1)) if lo_hi else None))  # fmt: skip
    else:
        main(sys.argv[1:])
