"""Select among a run's epoch snapshots by the closed-loop dev score; check on held-out dev seeds.

Dev protocol only: selection seeds 5500+ (2 per dev height), held-out dev seeds 5000+ (3 per height).
"""

import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
import harness

from bilateral_il.datasets import load_dataset
from bilateral_il.evaluation.protocols import DEV_HEIGHTS_MM
from bilateral_il.evaluation.scores import dev_score
from bilateral_il.execution.outputs import run_metrics
from bilateral_il.execution.runner import RunSettings, run_autonomous
from bilateral_il.policies.policy import load_policy
from bilateral_il.task import HeightSchedule
from bilateral_il.training import TrainConfig, fit


def score(pol, seed0, n, commands=("conv", "fb")):
    envs = [(h, seed0 + k) for h in DEV_HEIGHTS_MM for k in range(n)]
    rows = []
    for c in commands:
        st = RunSettings(command=c, duration_s=harness.RUN_S)
        res = run_autonomous(pol, [HeightSchedule.constant(h) for h, _ in envs], [s for _, s in envs], st)
        rows += [dict(run_metrics(r, st.task, pol.references), command=c) for r in res]
    d = dev_score(rows)
    per = {c: sum(r["success"] for r in rows if r["command"] == c) for c in commands}
    return d, per


name = sys.argv[1]
kv = dict(a.split("=", 1) for a in sys.argv[2:])
seeds = [int(s) for s in kv.pop("seeds", "0").split(",")]
cfg_kw = {k: harness.parse(v) for k, v in kv.items()}
torch.set_num_threads(1)
ds = load_dataset(harness.DATA)
for seed in seeds:
    out = harness.OUT / f"{name}_s{seed}"
    t0 = time.perf_counter()
    cfg = TrainConfig(
        **{
            "model": "s2sm",
            "autoregression": 5,
            "progress": False,
            "snapshot_every": 10,
            **cfg_kw,
            "seed": seed,
        }
    )
    if not (out / "checkpoint").is_dir():
        fit(cfg, ds.episodes, out, overwrite=True)
    t_train = time.perf_counter() - t0
    main = load_policy(out)
    cands = [("val", main)] + [(p.name, load_policy(p)) for p in sorted((out / "snapshots").glob("epoch_*"))]
    res = []
    for label, pol in cands:
        pol.checkpoint_config["references"] = main.checkpoint_config.get("references")
        sel, sel_per = score(pol, 5500, 2)
        held, held_per = score(pol, 5000, 3)
        res.append((label, sel["score"], sel_per, held["strict_successes"], held["runs"], held_per))
        print(
            name,
            seed,
            label,
            f"select {sel['score']:.3f} {sel_per}",
            f"held-out {held['strict_successes']}/{held['runs']} {held_per}",
            flush=True,
        )
    best = max(res, key=lambda r: r[1])
    print(
        name,
        seed,
        "CHOSEN",
        best[0],
        f"held-out {best[3]}/{best[4]}",
        "| val-best held-out",
        res[0][3],
        f"train {t_train:.0f}s",
        flush=True,
    )
    with open(harness.ROWS / "snapsel.jsonl", "a") as f:
        f.write(
            json.dumps({"name": name, "seed": seed, "cfg": cfg_kw, "rows": res, "chosen": best[0]}) + "\n"
        )
