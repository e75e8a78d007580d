"""Issue 24 study: an ensemble of ACT training seeds, its members' predictions averaged (dev protocol).

ACT's dev failures are a per (training seed, height) draw: each seed generalises to the heights
it was not shown in its own way (docs/training.md, "ACT, more seeds"). A deep ensemble averages
out what differs between seeds. This study builds it at run time from checkpoints already
trained by ``studies/issue24_ensemble.py`` (``runs/study24/act_s<seed>``, 60 epochs, or
``act_ep30_s<seed>`` for ``epochs=30``): every member keeps its own history and chunk buffers
and is stepped on the same measured state; the ensemble's Ŝ and M̂ are the members' means.
Scored on every ``k``-subset of ``seeds`` on the dev protocol only (dev heights 62/38/25 mm,
dev run seeds 5000+, ``runs`` per height and command, conv and fb). Usage::

    python studies/issue24_seed_ensemble.py seeds=0,1,2,3,4 k=1,2,3,5 epochs=60 runs=4
    python studies/issue24_seed_ensemble.py --table

One JSON line per (epochs, member set) goes to studies/issue24_seed_ensemble.jsonl with the
provenance block.
"""

from __future__ import annotations

import itertools
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import OUT, ROWS, dev_score, study_cli  # noqa: E402

from bilateral_il.experiments.provenance import provenance  # noqa: E402
from bilateral_il.policies.policy import load_policy  # noqa: E402

LOG = ROWS / "issue24_seed_ensemble.jsonl"


class SeedEnsemble:
    """Policies stepped on the same rows; their predictions averaged (one policy to the runner)."""

    def __init__(self, policies) -> None:
        self.policies = list(policies)
        self.kind = self.policies[0].kind
        self.period_steps = self.policies[0].period_steps
        self.references = self.policies[0].references
        self.checkpoint_config = self.policies[0].checkpoint_config

    def reset(self, batch_size: int) -> None:
        for p in self.policies:
            p.reset(batch_size)

    def step(self, s_res, m_prev=None):
        outs = [p.step(s_res, m_prev) for p in self.policies]
        s_hat = None if outs[0][0] is None else np.mean([o[0] for o in outs], axis=0)
        return s_hat, np.mean([o[1] for o in outs], axis=0)


def table(log: Path = LOG) -> str:
    """Strict successes (conv + fb) per ensemble size: every member set, min / median / max, pooled."""
    rows = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    out = ["| epochs | k | member sets | strict conv + fb per set (of 2 × n) | min / median / max | pooled |",
           "|---|---|---|---|---|---|"]  # fmt: skip
    for ep, k in sorted({(r["epochs"], len(r["members"])) for r in rows}):
        sel = [r for r in rows if r["epochs"] == ep and len(r["members"]) == k]
        ks = [r["dev"]["conv"]["strict"] + r["dev"]["fb"]["strict"] for r in sel]
        n = sel[0]["dev"]["conv"]["n"] + sel[0]["dev"]["fb"]["n"]
        cells = ", ".join(f"{''.join(map(str, r['members']))}: {x}" for r, x in zip(sel, ks, strict=True))
        med = float(np.median(ks))
        out.append(f"| {ep} | {k} | {len(sel)} | {cells} (of {n}) | {min(ks)} / {med:g} / {max(ks)} | "
                   f"{sum(ks)}/{n * len(ks)} ({100 * sum(ks) / (n * len(ks)):.0f} %) |")  # fmt: skip
    return "\n".join(out)


def main() -> None:
    t_all = time.time()
    kv = study_cli(table)
    if kv is None:
        return
    seeds = [int(s) for s in kv.pop("seeds", "0,1,2,3,4").split(",")]
    sizes = [int(s) for s in kv.pop("k", "1,2,3,5").split(",")]
    runs = int(kv.pop("runs", "4"))
    epochs = int(kv.pop("epochs", "60"))
    if kv:
        raise SystemExit(f"unknown arguments {sorted(kv)}")
    torch.set_num_threads(1)
    folder = OUT.parent / "study24"
    paths = {s: folder / (f"act_s{s}" if epochs == 60 else f"act_ep{epochs}_s{s}") for s in seeds}
    missing = [str(p) for p in paths.values() if not (p / "checkpoint" / "model.safetensors").is_file()]
    if missing:
        raise SystemExit(f"train them first (studies/issue24_ensemble.py): {missing}")
    for k in sizes:
        for members in itertools.combinations(seeds, k):
            pol = SeedEnsemble([load_policy(paths[s]) for s in members])
            t0 = time.perf_counter()
            dev = dev_score(pol, runs)
            row = {"members": list(members), "epochs": epochs, "runs": runs,
                   "score_s": round(time.perf_counter() - t0, 1), "dev": dev,
                   "provenance": provenance(argv=sys.argv, started=t_all)}  # fmt: skip
            with open(LOG, "a") as f:
                f.write(json.dumps(row) + "\n")
            cells = [f"{c}: {d['strict']}/{d['n']} amp {d['amp'] or float('nan'):.2f} {d['per_height']}"
                     for c, d in dev.items()]  # fmt: skip
            print(epochs, members, " | ".join(cells), flush=True)


if __name__ == "__main__":
    main()
