"""Issue 24 diagnostic: is ACT's closed-loop over-swing already in its open-loop predictions?

Each checkpoint is stepped, as at run time (its own history and chunk buffers, temporal
ensembling), on a validation demonstration's measured slave states S[t] (20 ms samples), never
on the states its own commands would make: teacher forced. The θ1 amplitude (P5–P95, after
the first second) of the predicted master M̂ is compared with the demonstrated master's. 1.00
means the model, fed the demonstration, commands the demonstrated swing; the closed loop's
amplitude ratios (studies/issue24.jsonl, studies/issue24_ensemble.jsonl) can then only come
from the loop. Validation demonstrations only (one per training height, held out of the
training); no run, no protocol seed. Usage::

    python studies/issue24_openloop.py runs/study24/act_s0 runs/study24/act_s1 ...
    python studies/issue24_openloop.py --table

One JSON row per checkpoint goes to studies/issue24_openloop.jsonl with the provenance block.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import DATA, ROWS  # noqa: E402

from bilateral_il.datasets import load_dataset  # noqa: E402
from bilateral_il.experiments.provenance import provenance  # noqa: E402
from bilateral_il.policies.policy import load_policy  # noqa: E402

LOG = ROWS / "issue24_openloop.jsonl"
SKIP_STEPS = 50  # the first second (50 policy steps): the history fills, the stroke starts


def _amp(x: np.ndarray) -> float:
    return float(np.percentile(x, 95) - np.percentile(x, 5))


def open_loop(policy, episode, stride: int = 20) -> dict:
    """θ1 amplitude of M̂ over that of the demonstrated M, teacher forced on its S."""
    s = np.asarray(episode.columns["observation.state"])[::stride]
    m = np.asarray(episode.columns["action"])[::stride]
    policy.reset(1)
    m_hat = np.array([policy.step(s[t : t + 1])[1][0] for t in range(len(s) - 1)])
    pred, true = m_hat[SKIP_STEPS:, 0], m[1:][SKIP_STEPS:, 0]
    return {"height_mm": float(episode.meta["paper_height_mm"]), "episode": int(episode.index),
            "amplitude_ratio": round(_amp(pred) / _amp(true), 4),
            "corr": round(float(np.corrcoef(pred, true)[0, 1]), 5)}  # fmt: skip


def main() -> None:
    t0 = time.time()
    if sys.argv[1:] == ["--table"]:
        for line in LOG.read_text().splitlines():
            r = json.loads(line)
            cells = ", ".join(f"{e['height_mm']:g} mm {e['amplitude_ratio']:.3f}" for e in r["episodes"])
            print(f"| {r['checkpoint']} | {cells} |")
        return
    torch.set_num_threads(1)
    episodes = {e.index: e for e in load_dataset(DATA).episodes}
    for path in sys.argv[1:]:
        pol = load_policy(path)
        val = pol.checkpoint_config["dataset"]["val_episodes"]
        rows = [open_loop(pol, episodes[i], pol.period_steps) for i in val]
        row = {
            "checkpoint": Path(path).name,
            "episodes": rows,
            "provenance": provenance(argv=sys.argv, started=t0),
        }
        with open(LOG, "a") as f:
            f.write(json.dumps(row) + "\n")
        print(row["checkpoint"], [(e["height_mm"], e["amplitude_ratio"]) for e in rows], flush=True)


if __name__ == "__main__":
    main()
