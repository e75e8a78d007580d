"""Issue 24 study: does the race miss failures at the ends of the height range?

In the paper run of 2026-12-25 (test protocol, read after the fact and used for no choice) the
one ACT row below 80 % failed at the range's ends: it stalled at 70 mm and over-swung at 19 mm,
and drew at the heights between. The race scores candidates at the dev heights 62, 38 and 25 mm,
inside that range. This study asks, on the dev protocol only, whether a race that also sees
heights nearer the ends keeps candidates that draw better there, and no worse inside.

It retrains the candidates of ``studies/issue24_margin.py`` (the same recipe and training seeds:
a training is deterministic on this machine, and the script checks the val-best weights against
the margin study's stored checkpoint), and runs every candidate at two more dev heights, 66 and
22 mm (neither a test nor a training height): selection seeds 5500–5503 and dev-report seeds
5000–5003, conv and fb. Its rows join the margin study's rows at 62, 38 and 25 mm, so rules can
be replayed offline as ``--compare`` there does, with ``train``'s own ``race()``.

Usage::

    python studies/issue24_ends.py NAME seeds=20,21 [runs=4] [select_runs=4]   # NAME of the margin rows
    python studies/issue24_ends.py --compare [NAME]
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import OUT, ROWS  # noqa: E402
from issue24_margin import LOG as MARGIN_LOG  # noqa: E402
from issue24_margin import race_pick, runs_of, study_args, train_with_snapshots  # noqa: E402

from bilateral_il.datasets import load_dataset  # noqa: E402
from bilateral_il.evaluation.stats import wilson_interval  # noqa: E402
from bilateral_il.experiments.provenance import provenance  # noqa: E402
from bilateral_il.experiments.selection import DEV_HEIGHTS_MM, _candidates  # noqa: E402

LOG = ROWS / "issue24_ends.jsonl"
ENDS_MM = (66.0, 22.0)
INSIDE_MM = DEV_HEIGHTS_MM  # 62, 38, 25 mm


def _same_weights(a: Path, b: Path) -> bool | None:
    """Whether two weight files hold equal tensors (None: ``a`` is not there)."""
    from safetensors.torch import load_file

    if not a.is_file():
        return None
    x, y = load_file(str(a)), load_file(str(b))
    return x.keys() == y.keys() and all(torch.equal(x[k], y[k]) for k in x)


def main(argv: list[str]) -> None:
    t_all = time.time()
    name, opts, cfg_kw = study_args(argv)
    torch.set_num_threads(1)
    ds = load_dataset(opts["data"])
    for seed in opts["seeds"]:
        out = OUT.parent / "study24e" / f"{name}_s{seed}"
        t_train = train_with_snapshots(cfg_kw, seed, opts["snapshots"], ds.episodes, out)
        stored = OUT.parent / "study24m" / f"{name}_s{seed}" / "checkpoint" / "model.safetensors"
        same = _same_weights(stored, out / "checkpoint" / "model.safetensors")
        cands = _candidates(out)
        pols = [p for _, _, p in cands]
        refs = pols[0].references
        t1 = time.perf_counter()
        sel_rows = runs_of(pols, 5500, opts["select_runs"], refs, ENDS_MM)
        dev_rows = runs_of(pols, 5000, opts["runs"], refs, ENDS_MM)
        t_runs = time.perf_counter() - t1
        prov = provenance(argv=[sys.argv[0], *argv], started=t_all)
        with open(LOG, "a") as f:
            for (label, _, _), s_rows, d_rows in zip(cands, sel_rows, dev_rows, strict=True):
                f.write(json.dumps({"name": name, "seed": seed, "cfg": cfg_kw, "candidate": label,
                                    "heights_mm": list(ENDS_MM), "select": s_rows, "dev": d_rows,
                                    "same_weights_as_margin_study": same, "train_s": round(t_train, 1),
                                    "runs_s": round(t_runs, 1), "provenance": prov}) + "\n")  # fmt: skip
        got = [sum(r["success"] for r in d) for d in dev_rows]
        print(name, seed, f"train {t_train:.0f}s runs {t_runs:.0f}s same weights {same}",
              "dev strict at the ends per candidate", dict(zip([c[0] for c in cands], got, strict=True)),
              flush=True)  # fmt: skip
        shutil.rmtree(out / "snapshots", ignore_errors=True)


# --------------------------------------------------------------------------- rules


def joined(name: str, log: Path = LOG, margin_log: Path = MARGIN_LOG) -> dict[int, list[dict]]:
    """Per training seed, its candidates with the runs of both studies (inside and at the ends)."""
    inside = {(r["seed"], r["candidate"]): r for r in map(json.loads, margin_log.read_text().splitlines())
              if r["name"] == name}  # fmt: skip
    by_seed: dict[int, list[dict]] = {}
    for r in map(json.loads, log.read_text().splitlines()):
        if r["name"] != name or (r["seed"], r["candidate"]) not in inside:
            continue
        i = inside[(r["seed"], r["candidate"])]
        by_seed.setdefault(r["seed"], []).append(
            {"candidate": r["candidate"], "select": i["select"] + r["select"], "dev": i["dev"] + r["dev"]}
        )
    return by_seed


def _at(rows: list[dict], heights: tuple[float, ...]) -> list[dict]:
    return [r for r in rows if r["height"] in heights]


#: Race variants: (selection heights, Selection fields). Each round runs runs_per_height fresh
#: seeds at each of its heights and both commands.
TWO_ROUNDS = {"runs_per_height": 2, "rounds": 2}
RACES = {
    "train today: 62/38/25 mm, 2 rounds of 2 runs (12 a round)": (INSIDE_MM, TWO_ROUNDS),
    "66/38/22 mm, 2 rounds of 2 runs (12 a round, the same cost)": ((66.0, 38.0, 22.0), TWO_ROUNDS),
    "66/62/38/25/22 mm, 2 rounds of 2 runs (20 a round)": ((66.0, 62.0, 38.0, 25.0, 22.0), TWO_ROUNDS),
}


def pick(cands: list[dict], heights: tuple[float, ...], fields: dict) -> dict:
    restricted = [{"candidate": c["candidate"], "select": _at(c["select"], heights)} for c in cands]
    label = race_pick(restricted, fields)["candidate"]
    return next(c for c in cands if c["candidate"] == label)


def _score(c: dict, heights: tuple[float, ...]) -> int:
    return sum(r["success"] for r in _at(c["dev"], heights))


def compare(name: str = "act_def", log: Path = LOG) -> str:
    by_seed = joined(name, log)
    seeds = sorted(by_seed)
    out = [f"## {name}: training seeds {', '.join(map(str, seeds))} (dev report: seeds 5000–5003, conv, fb)"]
    calls = {"one seed a call": [[s] for s in seeds],
             "three seeds a call": [seeds[i : i + 3] for i in range(0, len(seeds) - 2, 3)]}  # fmt: skip
    cols = (("inside (62/38/25)", INSIDE_MM), ("ends (66/22)", ENDS_MM), ("all five", INSIDE_MM + ENDS_MM))
    for how, groups in calls.items():
        if not groups:
            continue
        out.append(f"\n### {how} ({len(groups)} calls)\n")
        out.append("| rule | " + " | ".join(f"{c} per call; pooled" for c, _ in cols) + " |")
        out.append("|---|" + "---|" * len(cols))
        rules = {"val-best weights": None, **RACES, "oracle (best on all five)": "oracle"}
        for label, rule in rules.items():
            chosen = []
            for g in groups:
                cands = [{**c, "candidate": f"{s}/{c['candidate']}"} for s in g for c in by_seed[s]]
                if rule is None:
                    chosen.append(next(c for c in cands if c["candidate"] == f"{g[0]}/val"))
                elif rule == "oracle":
                    chosen.append(max(cands, key=lambda c: _score(c, INSIDE_MM + ENDS_MM)))
                else:
                    chosen.append(pick(cands, *rule))
            cells = []
            for _, hs in cols:
                per = [_score(c, hs) for c in chosen]
                n = len(_at(chosen[0]["dev"], hs))
                k, m = sum(per), n * len(per)
                lo, hi = wilson_interval(k, m)
                cells.append(f"{', '.join(map(str, per))} (of {n}); {k}/{m}, "
                             f"{100 * k / m:.0f} % [{100 * lo:.0f}–{100 * hi:.0f} %]")  # fmt: skip
            out.append(f"| {label} | " + " | ".join(cells) + " |")
    ends_vs_inside = [(_score(c, INSIDE_MM), _score(c, ENDS_MM)) for s in seeds for c in by_seed[s]]
    a = np.array(ends_vs_inside, dtype=float)
    if len(a) > 2 and a[:, 0].std() > 0 and a[:, 1].std() > 0:
        out.append(
            f"\nCorrelation of a candidate's dev-report strict count inside (of 24) with that at the "
            f"ends (of 16), over {len(a)} candidates: {np.corrcoef(a[:, 0], a[:, 1])[0, 1]:.2f}."
        )
    return "\n".join(out)


if __name__ == "__main__":
    if sys.argv[1:2] == ["--compare"]:
        print(compare(*sys.argv[2:3]))
    else:
        main(sys.argv[1:])
