"""The stored summary of one ``reproduce`` run: what docs/results/paper-*/summary.json holds.

``python studies/reproduce_summary.py OUT_DIR DEST [--time-log LOG] [--what TEXT] [--load TEXT]``

Reads ``OUT_DIR/report/results.json`` and ``OUT_DIR/timings.json`` (the run's own, not
committed: 7 MB for the paper preset) and writes ``DEST/summary.json`` (the provenance block,
the stage timings, the end-to-end wall time and peak memory from ``/usr/bin/time -v``'s log
where given, the Table I rows, and the strict successes per protocol, model, N, command and
training seed), with ``DEST/report.md`` and ``DEST/amplitude_difference.png`` copied beside it.
Before 2026-12-25 the same file was assembled by a one-off snippet
(docs/results/paper-2026-12-21, -22); the keys are the same.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import sys
from collections import Counter
from pathlib import Path

from bilateral_il.io import write_json_atomic


def _time_log(path: Path) -> dict:
    """End-to-end wall time [s] and peak RSS [kB] from ``/usr/bin/time -v``'s output."""
    text = path.read_text(errors="replace")
    out: dict = {}
    m = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): (?:(\d+):)?(\d+):([\d.]+)", text)
    if m:
        h, mins, secs = m.groups()
        out["wall_time_s_end_to_end"] = round(int(h or 0) * 3600 + int(mins) * 60 + float(secs), 1)
    m = re.search(r"Maximum resident set size \(kbytes\): (\d+)", text)
    if m:
        out["max_rss_kb"] = int(m.group(1))
    return out


def summarize(out_dir: Path, time_log: Path | None = None, what: str = "", load: str = "") -> dict:
    results = json.loads((out_dir / "report" / "results.json").read_text())
    timings = json.loads((out_dir / "timings.json").read_text())
    strict: Counter = Counter()
    runs: Counter = Counter()
    for c in results["run_cells"]:
        key = (c["protocol"], c["model"], c["n"], c["command"], c["train_seed"])
        runs[key] += 1
        strict[key] += bool(c["success"])
    fields = ("protocol", "model", "n", "command", "train_seed")
    per_seed = [dict(zip(fields, k, strict=True)) | {"strict": strict[k], "runs": runs[k]}
                for k in sorted(runs, key=str)]  # fmt: skip
    summary = {
        "what": what,
        "provenance": results["settings"].get("provenance"),
        **(_time_log(time_log) if time_log else {}),
        "timings": timings["seconds"],
        "load": load,
        "train_rows": results["train_rows"],
        "strict_per_training_seed": per_seed,
    }
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out_dir", type=Path, help="the reproduce folder (its --out)")
    ap.add_argument("dest", type=Path, help="folder to write summary.json, report.md and the figure into")
    ap.add_argument("--time-log", type=Path, help="the output of /usr/bin/time -v around the run")
    ap.add_argument("--what", default="", help="one line: what the run was")
    ap.add_argument("--load", default="", help="what else ran on the machine")
    args = ap.parse_args(argv)
    if not (args.out_dir / "report" / "results.json").is_file():
        print(
            f"error: {args.out_dir} has no report/results.json (not a finished reproduce folder)",
            file=sys.stderr,
        )
        return 2
    summary = summarize(args.out_dir, args.time_log, args.what, args.load)
    args.dest.mkdir(parents=True, exist_ok=True)
    write_json_atomic(args.dest / "summary.json", summary, indent=1)
    for name in ("report.md", "amplitude_difference.png"):
        src = args.out_dir / "report" / name
        if src.is_file():
            shutil.copyfile(src, args.dest / name)
    print(f"wrote {args.dest / 'summary.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
