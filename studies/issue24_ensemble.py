"""Issue 24 study: ACT's run-time chunk combination, on the same checkpoints (dev protocol).

ACT's failures on the dev protocol are mostly an over-swing (θ1 amplitude 1.13–1.25× of the
demonstrations, studies/issue24.jsonl). Temporal ensembling with ``ensemble_coeff`` m = 0.01
averages the predictions of one instant made over the last k = 10 policy steps almost
uniformly, so the command at a turnaround still carries the forward motion predicted up to
200 ms earlier. This study re-scores each checkpoint (ACT with ``train``'s training defaults,
val-best weights, training seeds given by ``seeds=``) under several run-time combinations
without retraining: m (> 0 favours the older predictions, < 0 the newer) and ``chunk``
(one query per chunk, played open-loop). Dev protocol only: dev heights 62/38/25 mm, dev run
seeds 5000+ (``runs`` per height and command), conv and fb. Usage::

    python studies/issue24_ensemble.py seeds=0,1,2 runs=4 coeffs=0.01,0.1,-0.1 chunk=1
    python studies/issue24_ensemble.py seeds=0,1,2 runs=4 coeffs=0.01 epochs=30   # another budget
    python studies/issue24_ensemble.py --table

A checkpoint is trained only if ``runs/study24/act_s<seed>`` (``act_ep<E>_s<seed>`` for
``epochs=E`` other than 60) does not hold one (the
``act`` rows of studies/issue24.py train the same recipe there). One JSON line per
(training seed, combination) goes to studies/issue24_ensemble.jsonl with the provenance block.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import DATA, OUT, ROWS, dev_score  # noqa: E402

from bilateral_il.datasets import load_dataset  # noqa: E402
from bilateral_il.experiments.provenance import provenance  # noqa: E402
from bilateral_il.policies.policy import load_policy  # noqa: E402
from bilateral_il.training.act_trainer import ACTTrainConfig, fit_act  # noqa: E402

LOG = ROWS / "issue24_ensemble.jsonl"


def table(log: Path = LOG) -> str:
    """Strict successes (conv + fb, of 2 × n) per combination and training seed."""
    rows = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    by: dict[str, dict[int, dict]] = {}
    for r in rows:
        by.setdefault(r["combination"], {})[r["seed"]] = r
    seeds = sorted({r["seed"] for r in rows})
    out = ["| combination | " + " | ".join(f"seed {s}" for s in seeds) + " | pooled | median amplitude |",
           "|---" * (len(seeds) + 3) + "|"]  # fmt: skip
    for name, per in by.items():
        cells, k, n, amps = [], 0, 0, []
        for s in seeds:
            r = per.get(s)
            if r is None:
                cells.append("—")
                continue
            d = r["dev"]
            ks, ns = d["conv"]["strict"] + d["fb"]["strict"], d["conv"]["n"] + d["fb"]["n"]
            cells.append(f"{ks}/{ns} (fb {d['fb']['strict']})")
            k, n = k + ks, n + ns
            amps += [d[c]["amp"] for c in ("conv", "fb") if d[c]["amp"] is not None]
        amp = sorted(amps)[len(amps) // 2] if amps else float("nan")
        out.append(
            f"| {name} | " + " | ".join(cells) + f" | {k}/{n} ({100 * k / max(n, 1):.0f} %) | {amp:.2f} |"
        )
    return "\n".join(out)


def main() -> None:
    t_all = time.time()
    if sys.argv[1:] == ["--table"]:
        print(table())
        return
    kv = dict(a.split("=", 1) for a in sys.argv[1:])
    seeds = [int(s) for s in kv.pop("seeds", "0,1,2").split(",")]
    runs = int(kv.pop("runs", "4"))
    coeffs = [float(c) for c in kv.pop("coeffs", "0.01").split(",")]
    chunk = kv.pop("chunk", "0") == "1"
    epochs = int(kv.pop("epochs", "60"))
    torch.set_num_threads(1)
    ds = None
    for seed in seeds:
        out = OUT.parent / "study24" / (f"act_s{seed}" if epochs == 60 else f"act_ep{epochs}_s{seed}")
        if not (out / "checkpoint" / "model.safetensors").is_file():
            ds = ds or load_dataset(DATA)
            fit_act(
                ACTTrainConfig(seed=seed, epochs=epochs, progress=False), ds.episodes, out, overwrite=True
            )
        combos = [(f"ensemble m={c:g}", "ensemble", c) for c in coeffs] + (
            [("chunk", "chunk", 0.0)] if chunk else []
        )
        for name, execution, coeff in combos:
            if epochs != 60:
                name = f"{name}, epochs={epochs}"
            pol = load_policy(out)
            pol.execution, pol.ensemble_coeff = execution, coeff
            t0 = time.perf_counter()
            dev = dev_score(pol, runs)
            row = {"combination": name, "seed": seed, "execution": execution, "ensemble_coeff": coeff,
                   "epochs": epochs, "runs": runs, "score_s": round(time.perf_counter() - t0, 1), "dev": dev,
                   "provenance": provenance(argv=sys.argv, started=t_all)}  # fmt: skip
            with open(LOG, "a") as f:
                f.write(json.dumps(row) + "\n")
            print(seed, name, " | ".join(f"{c}: {d['strict']}/{d['n']} per {d['period'] or float('nan'):.2f} "
                                          f"amp {d['amp'] or float('nan'):.2f} {d['per_height']}"
                                          for c, d in dev.items()), flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
