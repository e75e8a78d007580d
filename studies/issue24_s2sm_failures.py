"""Issue 24: which strict criteria S2SM's dev runs fail, per training seed (diagnostic only).

Runs ``bilateral-il evaluate --protocol dev --seeds 4`` on each given checkpoint (the study
folders of ``studies/issue24.py``, e.g. ``runs/study24/s2sm_base4_s0``) and counts, per command,
the runs that fail each criterion of the strict rule (a run can fail several), and the runs whose
failure is in the pen's pressure (a safety stop, lost contact, or a P99 force out of range).
One JSON row per checkpoint goes to studies/issue24_s2sm_failures.jsonl. Usage::

    python studies/issue24_s2sm_failures.py runs/study24/s2sm_base4_s0 [more checkpoints ...]
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import OUT, ROWS, RUN_S  # noqa: E402

from bilateral_il.experiments.provenance import provenance  # noqa: E402

LOG = ROWS / "issue24_s2sm_failures.jsonl"
#: Criteria of the pen's pressure (the vertical channel), against those of the swing.
PRESSURE = {"safety_stop", "contact", "no_touchdown", "force"}


def failures(rows: list[dict]) -> dict:
    out = {}
    for command in ("conv", "fb"):
        mine = [r for r in rows if r["command"] == command]
        failed = [r["strict"]["failed"] for r in mine if not r["success"]]
        out[command] = {
            "runs": len(mine),
            "strict": sum(bool(r["success"]) for r in mine),
            "failed_criterion": dict(Counter(c for f in failed for c in f)),
            "pressure": sum(bool(PRESSURE & set(f)) for f in failed),
            "pressure_per_height": dict(Counter(str(r["height_mm"]) for r in mine if not r["success"]
                                                and PRESSURE & set(r["strict"]["failed"]))),
        }  # fmt: skip
    return out


def main(models: list[str]) -> None:
    started = time.time()
    for model in models:
        ev = OUT.parent / "issue24_failures" / Path(model).name
        cmd = [sys.executable, "-m", "bilateral_il.cli", "evaluate", "--model", model, "--protocol",
               "dev", "--seeds", "4", "--duration-s", str(RUN_S), "--out", str(ev), "--overwrite",
               "--no-progress", "--no-diagnostics"]  # fmt: skip
        subprocess.run(cmd, check=True, capture_output=True)
        rows = json.loads((ev / "results.json").read_text())["rows"]
        argv = ["python", "studies/issue24_s2sm_failures.py", *sys.argv[1:]]
        row = {"model": model, "dev": failures(rows), "provenance": provenance(argv, started)}
        with LOG.open("a") as f:
            f.write(json.dumps(row) + "\n")
        print(model, json.dumps(row["dev"]), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
