"""Issue 25: the new tasks' evaluations as one table (docs/tasks.md quotes it).

Reads ``evaluate``'s results.json files (each with its provenance block) and writes, per
task, model, protocol and command, strict and loose successes with 95 % Wilson intervals,
the most common failed criteria, and per condition (height × surface) the strict rate;
every row keeps the provenance of the evaluation it came from. Usage::

    python studies/issue25_tables.py OUT_DIR runs/wipe-act-s0-test/results.json ...
"""

from __future__ import annotations

import json
import sys
from collections import Counter
from pathlib import Path

from bilateral_il.evaluation.stats import wilson_interval
from bilateral_il.experiments.provenance import provenance
from bilateral_il.io import write_bytes_atomic, write_json_atomic


def _rate(k: int, n: int) -> str:
    lo, hi = wilson_interval(k, n)
    return f"{k}/{n} [{lo:.2f}–{hi:.2f}]"


def summarize(path: Path) -> list[dict]:
    res = json.loads(path.read_text())
    cfg = json.loads((Path(res["model"]) / "checkpoint" / "config.json").read_text())
    model = cfg.get("model", {}).get("kind") or cfg.get("kind") or "?"
    n = (cfg.get("model") or {}).get("autoregression")
    out = []
    for command in sorted({r["command"] for r in res["rows"]}):
        rows = [r for r in res["rows"] if r["command"] == command]
        failed = Counter(
            f for r in rows if not r["success"] for f in ((r.get("strict") or {}).get("failed") or [])
        )
        conds: dict[str, list[bool]] = {}
        for r in rows:
            key = f"{r['height_mm']:g}" + (f"/{r['surface']}" if r.get("surface") else "")
            conds.setdefault(key, []).append(bool(r["success"]))
        out.append({
            "task": res.get("task", "arcs"), "model": model, "n": n, "protocol": res["protocol"],
            "command": command, "strict": sum(r["success"] for r in rows),
            "loose": sum(bool(r["loose"]["success"]) for r in rows), "runs": len(rows),
            "failed": dict(failed.most_common()),
            "conditions": {k: [sum(v), len(v)] for k, v in conds.items()},
            "source": str(path), "provenance": res.get("provenance"),
        })  # fmt: skip
    return out


def markdown(rows: list[dict]) -> str:
    lines = ["| task | model | protocol | command | strict | loose | failed criteria (runs) |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        name = r["model"].upper() + (f" N={r['n']}" if r["n"] and r["model"] != "act" else "")
        failed = ", ".join(f"{k} {v}" for k, v in r["failed"].items()) or "—"
        strict, loose = _rate(r["strict"], r["runs"]), _rate(r["loose"], r["runs"])
        where = f"| {r['task']} | {name} | {r['protocol']} | {r['command']} "
        lines.append(f"{where}| {strict} | {loose} | {failed} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    out = Path(sys.argv[1])
    rows = [row for p in sys.argv[2:] for row in summarize(Path(p))]
    rows.sort(
        key=lambda r: (r["task"], r["protocol"] != "test", -r["strict"] / max(1, r["runs"]), r["command"])
    )
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "summary.json", {"rows": rows, "provenance": provenance()})
    write_bytes_atomic(out / "summary.md", markdown(rows).encode())
    print(markdown(rows))
