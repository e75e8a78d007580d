"""Issue 27, the last goal: our ACT trained by ``lerobot-train`` (policy ``bilateral_act``) and by our
``train``, on the same demonstrations with the same seed, scored on the dev protocol.

Same data (``bilateral-il collect`` with its defaults: 70/45/19 mm × 5 trials × 13 s), same
model and sizes (ACT's defaults), the same training seed, the same number of optimiser steps and batch
(3000 × 128), AdamW at 1e-3 with weight decay 1e-4 and a gradient clip of 1 in both. What
differs is each trainer's own loop, and it is named in the row: ours adds input noise (0.05),
a cosine schedule and keeps the lowest-validation-loss weights of a held-out episode per height
(``--select-by val``: no closed-loop selection, which LeRobot has not); LeRobot's keeps the last
step's weights at a constant rate and sees every episode. Both checkpoints then run
``bilateral-il evaluate --seeds SEEDS`` (dev protocol, conv and fb). One JSON row per training
seed is appended to docs/results/issue27-equivalence.jsonl. Usage (``make lerobot-act`` first)::

    python studies/issue27_equivalence.py [SEEDS] [STEPS] [TRAINING_SEED]   # the stored rows: 10 1000 0|1
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests" / "lerobot"))
from lerobot_helpers import VENV_BIN, lerobot_env  # noqa: E402

from bilateral_il.evaluation.stats import wilson_interval  # noqa: E402
from bilateral_il.experiments.provenance import provenance  # noqa: E402

WORK = ROOT / "runs" / "issue27"
OUT = ROOT / "docs" / "results" / "issue27-equivalence.jsonl"


def _run(cmd: list[str], env=None) -> float:
    t = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if r.returncode:
        raise SystemExit(f"{cmd[:3]} failed:\n{r.stdout[-1500:]}\n{r.stderr[-3000:]}")
    return time.perf_counter() - t


def ours(*args: str) -> float:
    return _run([sys.executable, "-m", "bilateral_il.cli", *args])


def tally(eval_dir: Path) -> dict:
    rows = json.loads((eval_dir / "results.json").read_text())["rows"]
    out = {}
    for command in ("conv", "fb"):
        mine = [r for r in rows if r["command"] == command]
        k = sum(bool(r["success"]) for r in mine)
        lo, hi = wilson_interval(k, len(mine))
        out[command] = {"strict": k, "runs": len(mine), "interval_95": [round(lo, 3), round(hi, 3)],
                        "loose": sum(bool(r["loose"]["success"]) for r in mine)}  # fmt: skip
    return out


def main(seeds: int = 10, steps: int = 3000, seed: int = 0) -> dict:
    started = time.time()
    WORK.mkdir(parents=True, exist_ok=True)
    data = WORK / "data"
    if not data.is_dir():
        ours("collect", "--out", str(data), "--no-progress")
    times = {}
    times["ours_train_s"] = ours("train", "--data", str(data), "--model", "act", "--select-by", "val",
                                 "--seed", str(seed), "--epochs", str(steps // 50),
                                 "--out", str(WORK / "ours-act"), "--overwrite", "--no-progress")  # fmt: skip
    lt = WORK / "lerobot-act"
    if lt.exists():
        import shutil

        shutil.rmtree(lt)
    times["lerobot_train_s"] = _run([str(VENV_BIN / "lerobot-train"), "--policy.type=bilateral_act",
                                     f"--policy.references_from={data}", "--policy.device=cpu",
                                     "--policy.push_to_hub=false", "--dataset.repo_id=local/data",
                                     f"--dataset.root={data}", f"--output_dir={lt}", f"--steps={steps}",
                                     "--batch_size=128", f"--save_freq={steps}", "--log_freq=500",
                                     "--eval_freq=0", "--wandb.enable=false", "--num_workers=0",
                                     f"--seed={seed}"],
                                    lerobot_env(WORK))  # fmt: skip
    result = {}
    for name, model in (
        ("ours", WORK / "ours-act"),
        ("lerobot", lt / "checkpoints" / "last" / "pretrained_model"),
    ):
        ev = WORK / f"eval-{name}"
        times[f"evaluate_{name}_s"] = ours("evaluate", "--model", str(model), "--seeds", str(seeds),
                                           "--no-diagnostics", "--out", str(ev), "--overwrite",
                                           "--no-progress")  # fmt: skip
        result[name] = tally(ev)
    overlap = {c: not (result["ours"][c]["interval_95"][1] < result["lerobot"][c]["interval_95"][0]
                       or result["lerobot"][c]["interval_95"][1] < result["ours"][c]["interval_95"][0])
               for c in ("conv", "fb")}  # fmt: skip
    row = {
        "seed": seed,
        "what": f"ACT (defaults), seed {seed}, {steps} steps x 128: bilateral-il train --select-by val vs "
        f"lerobot-train --policy.type=bilateral_act; bilateral-il evaluate --protocol dev --seeds {seeds}",
        "strict_dev": result,
        "intervals_overlap": overlap,
        "times_s": {k: round(v, 1) for k, v in times.items()},
        "differences": "ours: input noise 0.05, cosine lr to 5 %, lowest-validation-loss weights (1 held-out "
        "episode per height); LeRobot's loop: constant lr, last step's weights, all 15 episodes",
        "provenance": provenance(["python", "studies/issue27_equivalence.py", *sys.argv[1:]], started),
    }  # fmt: skip
    with OUT.open("a") as f:  # one row per training seed
        f.write(json.dumps(row) + "\n")
    return row


if __name__ == "__main__":
    a = sys.argv[1:]
    print(
        json.dumps(
            main(int(a[0]) if a else 10, int(a[1]) if len(a) > 1 else 3000, int(a[2]) if len(a) > 2 else 0),
            indent=1,
        )
    )
