"""Issue 27 bisection: does LeRobot's data path give our ACT the same windows as our trainer?

Run with LeRobot's python (``.venv-lerobot-act``, this checkout's ``src`` and policy plugin on
``PYTHONPATH``, as ``studies/issue27_equivalence.py`` runs ``lerobot-train``). It builds the
dataset as ``lerobot-train --policy.type=bilateral_act`` does (``LeRobotDataset`` with the
episodes of our split and the ``delta_timestamps`` of ``resolve_delta_timestamps`` for the
plugin's config), draws ``BATCHES`` shuffled mini-batches of 128 from its ``DataLoader``
(``num_workers=0``), and compares every sample with the window our trainer builds for the same
episode and frame (:func:`bilateral_il.training.sequences.make_sequences`: phase = frame mod 20,
step = frame // 20): the history and the chunk, S and M, in physical units, frame by frame. One
JSON row with the provenance block goes to docs/results/issue27-batches.jsonl. Usage::

    .venv-lerobot-act/bin/python studies/issue27_batches.py DATA EPISODES [BATCHES=40] [SEED=0] [OUT]
    # the stored row: runs/issue27/data [1,2,3,4,6,7,8,9,10,11,12,13] 40 0
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "results" / "issue27-batches.jsonl"
TOL = 1e-5  # float32 storage of a float64 state: equal to ~1e-7 relative


def lerobot_batches(root: str, episodes: list[int], n_batches: int, seed: int, batch_size: int = 128):
    """``(config, dataset, batches)``: the plugin's config, LeRobot's dataset and ``n_batches`` of its
    shuffled batches."""
    from lerobot.configs.types import FeatureType
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.datasets.utils import dataset_to_policy_features
    from lerobot_policy_bilateral.configuration_bilateral_act import BilateralACTConfig

    meta = LeRobotDatasetMetadata("local/data", root=root)
    feats = dataset_to_policy_features(meta.features)
    cfg = BilateralACTConfig(device="cpu", push_to_hub=False)
    cfg.output_features = {k: f for k, f in feats.items() if f.type is FeatureType.ACTION}
    cfg.input_features = {k: f for k, f in feats.items() if k not in cfg.output_features}
    ds = LeRobotDataset("local/data", root=root, episodes=episodes,
                        delta_timestamps=resolve_delta_timestamps(cfg, meta))  # fmt: skip
    torch.manual_seed(seed)
    loader = torch.utils.data.DataLoader(ds, batch_size=batch_size, shuffle=True, num_workers=0)
    out = []
    for i, b in enumerate(loader):
        out.append({k: b[k].numpy() for k in ("observation.state", "action", "action_is_pad", "episode_index",
                                              "frame_index")})  # fmt: skip
        if i + 1 >= n_batches:
            break
    return cfg, ds, out


def compare(root: str, cfg, batches: list[dict]) -> dict:
    """Every sample against our window for its episode and frame."""
    from bilateral_il.datasets import load_dataset
    from bilateral_il.training.sequences import make_sequences

    stride, h, k = cfg.step_frames, cfg.history, cfg.chunk_size  # 1 kHz frames per policy step
    seqs = {(q.episode_index, q.phase): q for q in make_sequences(load_dataset(root).episodes, stride)}
    n = inner_max = edge_max = 0
    inner_bad = padded = pad_mismatch = 0
    where = {"history_before_start": 0, "chunk_past_end": 0}
    for b in batches:
        for i in range(len(b["episode_index"])):
            e, f = int(b["episode_index"][i]), int(b["frame_index"][i])
            q = seqs[(e, f % stride)]
            t, length = f // stride, len(q)
            raw = np.arange(t - h + 1, t + k + 1)
            idx = raw.clip(0, length - 1)
            d = np.maximum(np.abs(q.s[idx] - b["observation.state"][i]).max(axis=1),
                           np.abs(q.m[idx] - b["action"][i]).max(axis=1))  # fmt: skip
            inside = (raw >= 0) & (raw < length)
            inner_max = max(inner_max, float(d[inside].max()))
            inner_bad += int((d[inside] > TOL).any())
            if (~inside).any():
                edge_max = max(edge_max, float(d[~inside].max()))
                where["history_before_start"] += int((raw < 0).any())
                where["chunk_past_end"] += int((raw >= length).any())
            is_pad = b["action_is_pad"][i][h:]  # the chunk's padded steps (the loss leaves them out)
            padded += int(is_pad.any())
            pad_mismatch += int((is_pad != (raw[h:] >= length)).any())
            n += 1
    return {"samples": n, "inner_frames_max_abs_diff": inner_max,
            "samples_with_an_inner_difference": inner_bad,
            "padding_frames_max_abs_diff": edge_max, "samples_touching_padding": where,
            "samples_with_a_padded_chunk_step": padded, "chunk_pad_flag_mismatches": pad_mismatch,
            "tolerance": TOL}  # fmt: skip


def main() -> None:
    t0 = time.time()
    args = sys.argv[1:]
    if len(args) < 2:
        raise SystemExit(__doc__)
    root, episodes = args[0], [int(e) for e in json.loads(args[1])]
    n_batches = int(args[2]) if len(args) > 2 else 40
    seed = int(args[3]) if len(args) > 3 else 0
    out = Path(args[4]) if len(args) > 4 else OUT
    cfg, ds, batches = lerobot_batches(root, episodes, n_batches, seed)
    from bilateral_il.experiments.provenance import provenance

    row = {"data": root, "episodes": episodes, "batches": n_batches, "seed": seed,
           "lerobot_frames": int(ds.num_frames), "lerobot_episodes": int(ds.num_episodes),
           **compare(root, cfg, batches), "provenance": provenance(argv=sys.argv, started=t0)}  # fmt: skip
    with open(out, "a") as f:
        f.write(json.dumps(row) + "\n")
    print(json.dumps({k: v for k, v in row.items() if k != "provenance"}))


if __name__ == "__main__":
    main()
