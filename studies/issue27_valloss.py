"""Issue 27, a diagnostic of the fair rows (studies/issue27_equivalence.py --fair): the open-loop L1
of both trainers' checkpoints of each seed on the same windows, in the same units.

For each ``runs/issue27/fair-seed<S>/`` with both checkpoints: ACT's chunk L1 (z = 0, our
trainer's validation loss) on the 3 episodes our split of that seed held out (neither trainer saw
them) and on 2048 evenly spaced windows of the 12 it trained on, each model fed its own
normalisation, its outputs and targets then put in our checkpoint's normalised units (the two
normalisations differ by up to 7 % in std: LeRobot's are all 15 episodes' at 1 kHz). Near-equal
losses with far-apart closed-loop scores point at the seed lottery of the closed loop, not at one
loop fitting worse. One JSON row per seed to docs/results/issue27-fair-valloss.jsonl::

    python studies/issue27_valloss.py 0 1 2
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
WORK = ROOT / "runs" / "issue27"
OUT = ROOT / "docs" / "results" / "issue27-fair-valloss.jsonl"

from bilateral_il.datasets import load_dataset  # noqa: E402
from bilateral_il.experiments.provenance import provenance  # noqa: E402
from bilateral_il.policies.checkpoint import load_checkpoint  # noqa: E402
from bilateral_il.policies.lerobot_bilateral import load_lerobot_bilateral  # noqa: E402
from bilateral_il.training.act_trainer import _val_index, make_windows  # noqa: E402
from bilateral_il.training.sequences import make_sequences  # noqa: E402


def chunk_l1(model, ref, sequences) -> float:
    """L1 over the chunk on evenly spaced windows (at most 2048), in ``ref``'s normalised units."""
    w = make_windows(model, sequences, torch.device("cpu"))
    model.eval()
    total, n = 0.0, 0
    with torch.no_grad():
        for part in _val_index(w).split(1024):
            x, y, _ = w.gather(part)
            out = []
            for v in (model.predict_chunk(x), y):
                s, m = model.denormalize_outputs(v)
                out.append(torch.cat([ref.normalize(s, "s"), ref.normalize(m, "m")], dim=-1))
            total += float((out[0] - out[1]).abs().mean()) * len(part)
            n += len(part)
    return total / n


def main(seeds: list[int]) -> list[dict]:
    started = time.time()
    episodes = load_dataset(WORK / "data").episodes
    sequences = make_sequences(episodes, 20)
    rows = []
    for seed in seeds:
        d = WORK / f"fair-seed{seed}"
        ours, cfg = load_checkpoint(d / "ours-act" / "checkpoint")
        lerobot, _ = load_lerobot_bilateral(d / "lerobot-act" / "checkpoints" / "last" / "pretrained_model")
        train = set(cfg["dataset"]["train_episodes"])
        parts = {"held_out": [q for q in sequences if q.episode_index not in train],
                 "trained": [q for q in sequences if q.episode_index in train]}  # fmt: skip
        row = {"seed": seed, "held_out_episodes": sorted(set(range(len(episodes))) - train),
               "chunk_l1": {name: {k: round(chunk_l1(model, ours, q), 5) for k, q in parts.items()}
                            for name, model in (("ours", ours), ("lerobot", lerobot))}}  # fmt: skip
        rows.append(row)
    prov = provenance(["python", "studies/issue27_valloss.py", *map(str, seeds)], started)
    with OUT.open("a") as f:
        for row in rows:
            f.write(json.dumps({**row, "provenance": prov}) + "\n")
    return rows


if __name__ == "__main__":
    print(json.dumps(main([int(a) for a in sys.argv[1:]] or [0, 1, 2]), indent=1))
