"""Issue 25: what the new tasks' thresholds were set on (docs/tasks.md quotes these rows).

Reads the default demonstrations of the letter and the wipe (``collect --task letter|wipe``)
and writes their own figures against their own references (the letter's Fréchet distance
to its height's mean stroke, durations, contact; the wipe's coverage, force range and stroke
rate, and its replay baseline), and the depth the pen presses into each surface at 45 mm (a 6 s
teleop, seed 1, the last 3 s). Usage::

    python studies/issue25_demos.py runs/letter runs/wipe docs/results/tasks-2026-12-21/demos.json
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from bilateral_il.datasets import load_dataset
from bilateral_il.execution.diagnostics import replay_baseline
from bilateral_il.experiments.provenance import provenance
from bilateral_il.io import write_json_atomic
from bilateral_il.task import HeightSchedule
from bilateral_il.tasks import get_task
from bilateral_il.tasks.base import references_of
from bilateral_il.tasks.letter import judge_letter
from bilateral_il.tasks.wipe import judge_wipe, wipe_of
from bilateral_il.teleop.loop import TeleopSettings, run_teleop


def _span(v: list[float]) -> list[float]:
    return [round(float(np.min(v)), 3), round(float(np.max(v)), 3)]


def letter(root: Path) -> dict:
    task, eps = get_task("letter"), load_dataset(root).episodes
    refs = references_of({"references": task.references(eps), "task": task.to_dict()})
    js = [judge_letter(e.columns, refs[e.meta["paper_height_mm"]], 0.05) for e in eps]
    f = [j["fidelity"] for j in js]
    return {
        "demos": len(eps),
        "strict": sum(j["success"] for j in js),
        "frechet_mm": _span([x["frechet_mm"] for x in f]),
        "duration_s": _span([x["duration_s"] for x in f]),
        "contact_fraction": _span([x["contact_fraction"] for x in f]),
    }


def wipe(root: Path) -> dict:
    task, eps = get_task("wipe"), load_dataset(root).episodes
    refs = references_of({"references": task.references(eps), "task": task.to_dict()})
    js = [judge_wipe(e.columns, refs[e.meta["paper_height_mm"]], task.geometry()) for e in eps]
    ws = [wipe_of(e.columns, task.geometry()) for e in eps]
    return {
        "demos": len(eps),
        "strict": sum(j["success"] for j in js),
        "coverage": _span([w.coverage for w in ws]),
        "force_in_band": _span([w.in_band for w in ws]),
        "force_p5_p95_n": [round(min(w.force_p5_n for w in ws), 3), round(max(w.force_p95_n for w in ws), 3)],
        "stroke_rate_hz": _span([w.stroke_rate_hz for w in ws]),
        # the replay baseline: each demonstration's own S and M through the runner, on its surface
        "replay_strict": {
            r.command: [r.strict, r.n] for r in replay_baseline(eps, refs, ("conv", "fb"), task=task)
        },
    }


def depths() -> dict:
    settings = TeleopSettings.for_task(get_task("wipe"), duration_s=6.0)
    scs = [HeightSchedule.constant(45.0, sf) for sf in ("board", "foam", "sponge")]
    recs, _ = run_teleop(scs, [1, 1, 1], settings)
    out = {}
    for sc, r in zip(scs, recs, strict=True):
        late = slice(3000, None)
        depth = r["truth.paper_height_m"][late, 0] - r["truth.pen_tip_m"][late, 2]
        out[sc.surface] = {
            "depth_mm": round(1e3 * float(depth.mean()), 2),
            "force_n": round(float(r["truth.contact_force_n"][late, 0].mean()), 3),
        }
    return out


if __name__ == "__main__":
    row = {
        "letter": letter(Path(sys.argv[1])),
        "wipe": wipe(Path(sys.argv[2])),
        "surfaces_45mm": depths(),
        "provenance": provenance(),
    }
    write_json_atomic(Path(sys.argv[3]), row)
    print(json.dumps({k: v for k, v in row.items() if k != "provenance"}))
