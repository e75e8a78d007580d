"""Issue 24 study: training that sees the loop (EMA of the weights, AR training through the slave).

Dev protocol only: dev heights 62/38/25 mm, dev run seeds 5000+ (``runs`` per height and
command), conv and fb; training seeds given by ``seeds=``. Never the test heights or seeds.
Usage::

    python studies/issue24.py --table      # the rows as the markdown table of docs/training.md
    python studies/issue24.py NAME [model=s2sm] [autoregression=5] [key=value ...] [seeds=0,1,2] [runs=4]
        [selectby=dev candidates=1 rounds=1 snapshots=6 select_runs=2 select_commands=conv+fb]

``selectby=dev`` trains as ``bilateral-il train --select-by dev`` does (snapshots raced on the
selection seeds, which are disjoint from the dev seeds that score the winner).

Every TrainConfig / ACTTrainConfig field can be given as key=value. One JSON line per
training seed goes to studies/issue24.jsonl, with the provenance block (commit, dirty flag,
command line, machine, wall time).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import OUT, ROWS, RUN_S, config_and_fit, dev_line, dev_score, named_study_args, parse, rows_by  # noqa: E402

from bilateral_il.datasets import load_dataset  # noqa: E402
from bilateral_il.experiments.provenance import provenance  # noqa: E402
from bilateral_il.experiments.selection import Selection, train_selected  # noqa: E402
from bilateral_il.policies.policy import load_policy  # noqa: E402

LOG = ROWS / "issue24.jsonl"


def table(log: Path = LOG) -> str:
    """The dev rows as a markdown table: per recipe, strict successes per training seed."""
    by = rows_by(log)
    out = ["| recipe | settings | training seeds | strict conv + fb per seed (of 2 × n) | fb per seed | "
           "min / median / max | pooled |", "|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, rs in by.items():
        per = [r["dev"]["conv"]["strict"] + r["dev"]["fb"]["strict"] for r in rs]
        fb = [r["dev"]["fb"]["strict"] for r in rs]
        n = sum(r["dev"]["conv"]["n"] + r["dev"]["fb"]["n"] for r in rs)
        settings = {**rs[0]["cfg"], **({"select": "dev", **(rs[0].get("selection") or {})}
                                       if rs[0].get("selectby") == "dev" else {})}  # fmt: skip
        settings = ", ".join(f"{k}={v}" for k, v in settings.items() if k not in ("model", "autoregression")
                             or v not in ("s2sm", 5))  # fmt: skip
        srt = sorted(per)
        out.append(
            f"| {name} | {settings or 'defaults'} | {', '.join(str(r['seed']) for r in rs)} | "
            f"{', '.join(map(str, per))} (of {2 * rs[0]['dev']['fb']['n']}) | {', '.join(map(str, fb))} | "
            f"{srt[0]} / {srt[len(srt) // 2]} / {srt[-1]} | {sum(per)}/{n} ({100 * sum(per) / n:.0f} %) |"
        )
    return "\n".join(out)


def main() -> None:
    t_all = time.time()
    name, kv, seeds, runs, data = named_study_args(table)
    selectby = kv.pop("selectby", "val")
    sel_keys = (
        ("candidates", "candidates", 1),
        ("rounds", "rounds", 1),
        ("snapshots", "snapshots", 6),
        ("runs_per_height", "select_runs", 2),
    )
    sel_kw = {k: int(kv.pop(k2, d)) for k, k2, d in sel_keys}
    sel_cmds = tuple(kv.pop("select_commands").split("+")) if "select_commands" in kv else None
    cfg_kw = {k: parse(v) for k, v in kv.items()}
    cfg_kw.setdefault("model", "s2sm")
    if cfg_kw["model"] != "act":
        cfg_kw.setdefault("autoregression", 5)
    torch.set_num_threads(1)
    ds = load_dataset(data)
    for seed in seeds:
        out = OUT.parent / "study24" / f"{name}_s{seed}"
        t0 = time.perf_counter()
        cfg, fn = config_and_fit(cfg_kw, seed)
        if selectby == "dev":
            sel = Selection(**{k: v for k, v in sel_kw.items() if k != "candidates"}, commands=sel_cmds,
                            duration_s=RUN_S)  # fmt: skip
            res = train_selected(cfg, lambda c, o, fn=fn: fn(c, ds.episodes, o, overwrite=True), out, sel,
                                 candidates=sel_kw["candidates"])  # fmt: skip
        else:
            res = fn(cfg, ds.episodes, out, overwrite=True)
        t_train = time.perf_counter() - t0
        pol = load_policy(out)
        t1 = time.perf_counter()
        dev = dev_score(pol, runs)
        row = {
            "name": name,
            "seed": seed,
            "cfg": cfg_kw,
            "selectby": selectby,
            "selection": (
                {**sel_kw, **({"commands": list(sel_cmds)} if sel_cmds else {})}
                if selectby == "dev"
                else None
            ),  # fmt: skip
            "train_s": round(t_train, 1),
            "score_s": round(time.perf_counter() - t1, 1),
            "epochs": res.epochs,
            "best_epoch": res.best_epoch,
            "val": res.best_val_loss,
            "dev": dev,
            "provenance": provenance(argv=sys.argv, started=t_all),
        }
        with open(LOG, "a") as f:
            f.write(json.dumps(row) + "\n")
        print(name, seed, f"train {t_train:.0f}s ep {res.best_epoch}/{res.epochs}", dev_line(dev), flush=True)


if __name__ == "__main__":
    main()
