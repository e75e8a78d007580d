"""Issue 25, the letter: why the learned policies fail the strict rule, on the dev protocol only.

Two subcommands:

``diag MODEL OUT_DIR [SEEDS]``
    Runs a checkpoint on the dev protocol (dev heights, dev run seeds 5000+, conv and fb,
    as ``evaluate`` runs it), keeps the pen's ground-truth path, and writes per run the
    judge's verdict and figures plus what the pen did *after* the demonstrated letter's
    end: ``restart`` (the pen, having come within 3 mm of the letter's end point, later went
    on to move more than 8 mm of ink in contact; the demonstrations rest there), the ink
    written after the stroke first reached the end region, and the plot
    ``OUT_DIR/paths.png`` of every run's ink in the letter's plane over the demonstrations'
    mean stroke at the nearest training height. Also ``OUT_DIR/diag.json``.

``demos DATA LABEL [--out ...]``
    Appends the demonstrations' own strict rule (against the references they make) and
    their replay baseline (their own S and M through the runner, conv and fb).

``align MODEL LABEL [SEEDS] [--out studies/issue25_letter_align.jsonl]``
    What a checkpoint's dev strokes get wrong (2026-12-25): per run, the judge's Fréchet
    distance, the distance left after the best translation, and after the best similarity
    (Procrustes: translation, rotation and one scale), with that scale and rotation, the
    stroke's mean offset from the demonstrations' mean stroke (both from their touchdown
    point), and the run's start point (pen tip at frame 0, desk frame). One row per
    checkpoint, with the slope of the offset on the start point (0: the letter is written
    relative to where the pen landed, as demonstrated; -1: at a fixed place on the desk).

``rows RESULTS.json LABEL [--out studies/issue25_letter.jsonl]``
    Appends one row per command of an ``evaluate`` results file (strict and loose k/n with
    95 % Wilson intervals, failed criteria, per height) with the evaluation's provenance
    (commit, command line, machine, time) and LABEL (which model, which training seed).

Usage::

    PYTHONPATH=src python studies/issue25_letter.py diag runs/act-s0 runs/diag-act-s0 4
    PYTHONPATH=src python studies/issue25_letter.py rows runs/act-s0-dev/results.json "ACT s0 (before)"
"""

from __future__ import annotations

import json
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

from bilateral_il.evaluation.stats import wilson_interval
from bilateral_il.experiments.provenance import provenance
from bilateral_il.io import write_json_atomic

JSONL = Path(__file__).with_name("issue25_letter.jsonl")


def _letter_xy(tip_xy: np.ndarray) -> np.ndarray:
    """Desk (x, y) → the letter's (x, y) (module letter.py: letter x = desk +y, letter y = desk −x)."""
    return np.stack([tip_xy[:, 1], -tip_xy[:, 0]], axis=-1)


def after_end(record, ref, thr: float) -> dict:
    """What the pen wrote after it first came within 3 mm of the demonstrated end point."""
    force = np.nan_to_num(np.asarray(record["truth.contact_force_n"], dtype=float).reshape(-1))
    tip = np.asarray(record["truth.pen_tip_m"], dtype=float)[:, :2]
    on = np.flatnonzero(force > thr)
    if on.size == 0:
        return {"reached_end": False, "restart": False, "ink_after_end_mm": 0.0, "ink_xy": []}
    td = int(on[0])
    xy = _letter_xy(tip[td:] - tip[td])
    contact = force[td:] > thr
    end = np.asarray(ref["path_m"])[-1]
    end = np.array([end[1], -end[0]])
    d = np.linalg.norm(xy - end, axis=1)
    near = np.flatnonzero(d < 0.003)
    step = np.linalg.norm(np.diff(xy, axis=0), axis=1) * contact[1:]
    out = {"reached_end": bool(near.size), "ink_xy": (1e3 * xy[::20]).round(2).tolist()}
    if near.size:
        k = int(near[0])
        out["t_end_s"] = k / 1000.0
        out["ink_after_end_mm"] = float(1e3 * step[k:].sum())
    else:
        out["ink_after_end_mm"] = 0.0
    out["restart"] = bool(out["ink_after_end_mm"] > 8.0)
    return out


def dev_runs(model: str, seeds: int):
    """``(policy, task, commands, runs)`` of a checkpoint on the letter's dev protocol, as
    ``evaluate`` runs it: ``runs`` yields ``(command, height_mm, seed, result, reference)``."""
    from bilateral_il.execution.runner import RunSettings, run_autonomous
    from bilateral_il.policies.policy import load_policy
    from bilateral_il.tasks import get_task

    policy = load_policy(model)
    task = get_task("letter")
    proto = task.protocol("dev")
    envs = [(c, s) for c in proto.conditions() for s in proto.seeds(seeds)]
    commands = ["conv"] if policy.kind == "s2m" else ["conv", "fb"]

    def runs():
        for cmd in commands:
            st = RunSettings.for_task(task, command=cmd)
            res = run_autonomous(policy, [c for c, _ in envs], [s for _, s in envs], st)
            for (c, s), r in zip(envs, res, strict=True):
                h = c.initial_mm
                ref = policy.references[min(policy.references, key=lambda k: (abs(float(k) - h), float(k)))]
                yield cmd, h, s, r, ref

    return policy, task, commands, runs()


def diag(model: str, out: Path, seeds: int) -> None:
    policy, task, commands, runs = dev_runs(model, seeds)
    thr = task.geometry().contact_force_min_n
    rows = []
    for cmd, h, s, r, ref in runs:
        m = task.judge(r, policy.references)
        a = after_end(r.record, ref, thr)
        rows.append(
            {
                "command": cmd,
                "height_mm": h,
                "seed": s,
                "success": m["success"],
                "failed": (m.get("strict") or {}).get("failed"),
                "fidelity": m["fidelity"],
                **a,
            }
        )
    refs = {str(k): np.asarray(v["path_m"]).tolist() for k, v in policy.references.items()}
    summary = {
        cmd: {
            "strict": sum(r["success"] for r in rows if r["command"] == cmd),
            "runs": sum(r["command"] == cmd for r in rows),
            "reached_end": sum(r["reached_end"] for r in rows if r["command"] == cmd),
            "restart": sum(r["restart"] for r in rows if r["command"] == cmd),
            "restart_and_failed": sum(r["restart"] and not r["success"] for r in rows if r["command"] == cmd),
            "failed": dict(Counter(f for r in rows if r["command"] == cmd for f in (r["failed"] or []))),
        }
        for cmd in commands
    }
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(
        out / "diag.json",
        {
            "model": model,
            "protocol": "dev",
            "seeds": seeds,
            "summary": summary,
            "rows": rows,
            "references": refs,
            "provenance": provenance(),
        },
    )
    print(json.dumps(summary, indent=1))
    for r in rows:
        f = r["fidelity"]
        print(
            f"{r['command']:4s} {r['height_mm']:4g} {r['seed']} ok={r['success']!s:5s} "
            f"fr={f.get('frechet_mm', float('nan')):5.1f} dur={f.get('duration_ratio', float('nan')):4.2f} "
            f"ink={f.get('ink_length_ratio', float('nan')):4.2f} end={r['reached_end']!s:5s} "
            f"after={r['ink_after_end_mm']:5.1f} restart={r['restart']} {r['failed']}"
        )
    plot(rows, refs, out / "paths.png")


def align(model: str, label: str, seeds: int, out: Path) -> dict:
    from bilateral_il.tasks.letter import MAX_FRECHET_MM, discrete_frechet, stroke

    t0 = time.time()
    policy, task, _, dev = dev_runs(model, seeds)
    thr = task.geometry().contact_force_min_n
    runs = []
    for cmd, h, s, r, ref in dev:
        p_ref, q = np.asarray(ref["path_m"]), stroke(r.record, thr).path_m
        if len(q) == 0:
            continue
        a, b = q - q.mean(0), p_ref - p_ref.mean(0)
        u, sv, vt = np.linalg.svd(a.T @ b)
        rot = u @ vt
        scale = float(sv.sum() / max((a**2).sum(), 1e-18))
        ok = bool(task.judge(r, policy.references)["success"])
        similar = scale * a @ rot + p_ref.mean(0)
        turn = float(np.degrees(np.arctan2(rot[0, 1], rot[0, 0])))
        runs.append({
            "command": cmd, "height_mm": h, "seed": s, "success": ok,
            "frechet_mm": round(1e3 * discrete_frechet(q, p_ref), 2),
            "frechet_translated_mm": round(1e3 * discrete_frechet(a + p_ref.mean(0), p_ref), 2),
            "frechet_similar_mm": round(1e3 * discrete_frechet(similar, p_ref), 2),
            "scale": round(scale, 3), "rotation_deg": round(turn, 1),
            "offset_mm": [round(1e3 * float(v), 2) for v in q.mean(0) - p_ref.mean(0)],
            "start_mm": [round(1e3 * float(v), 2) for v in r.record["truth.pen_tip_m"][0, :2]],
        })  # fmt: skip
    n = len(runs)
    start = np.array([r["start_mm"] for r in runs]).reshape(-1, 2)
    offset = np.array([r["offset_mm"] for r in runs]).reshape(-1, 2)
    slope = [  # None where the starts do not vary (one run seed)
        round(float(np.polyfit(start[:, j] - start[:, j].mean(), offset[:, j], 1)[0]), 2)
        if n > 1 and np.ptp(start[:, j]) > 1e-3 else None
        for j in range(2)
    ]  # fmt: skip

    def within(key: str) -> int:
        return sum(r[key] <= MAX_FRECHET_MM for r in runs)

    row = {
        "label": label, "model": model, "protocol": "dev", "seeds": seeds, "runs": n,
        "strict": sum(r["success"] for r in runs),
        "path_within_4mm": {"as_judged": within("frechet_mm"), "translated": within("frechet_translated_mm"),
                            "similar": within("frechet_similar_mm")},
        "scale_median": float(np.median([r["scale"] for r in runs])),
        "rotation_deg_median_abs": float(np.median([abs(r["rotation_deg"]) for r in runs])),
        "offset_slope_on_start_xy": slope,
        "rows": runs, "provenance": provenance(argv=sys.argv, started=t0),
    }  # fmt: skip
    with out.open("a") as f:
        f.write(json.dumps(row) + "\n")
    print(json.dumps({k: v for k, v in row.items() if k not in ("rows", "provenance")}))
    return row


def plot(rows: list[dict], refs: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cmds = sorted({r["command"] for r in rows})
    heights = sorted({r["height_mm"] for r in rows}, reverse=True)
    fig, axes = plt.subplots(
        len(cmds), len(heights), figsize=(4 * len(heights), 4 * len(cmds)), squeeze=False
    )
    for i, c in enumerate(cmds):
        for j, h in enumerate(heights):
            ax = axes[i][j]
            key = min(refs, key=lambda k: (abs(float(k) - h), float(k)))
            p = 1e3 * np.asarray(refs[key])
            ax.plot(p[:, 1], -p[:, 0], "k-", lw=3, alpha=0.3, label=f"demos' mean ({key} mm)")
            for r in rows:
                if r["command"] == c and r["height_mm"] == h and r["ink_xy"]:
                    xy = np.asarray(r["ink_xy"])
                    ax.plot(
                        xy[:, 0],
                        xy[:, 1],
                        "-" if r["success"] else "--",
                        lw=1,
                        label=f"seed {r['seed']} {'ok' if r['success'] else 'fail'}",
                    )
            ax.set_title(f"{c}, {h:g} mm")
            ax.set_aspect("equal")
            ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=80)


def demos(root: Path, label: str, out: Path) -> None:
    """The demonstrations' own strict rule and their replay through the runner (conv, fb)."""
    from bilateral_il.datasets import load_dataset
    from bilateral_il.execution.diagnostics import replay_baseline
    from bilateral_il.tasks import get_task
    from bilateral_il.tasks.base import references_of
    from bilateral_il.tasks.letter import judge_letter

    task, eps = get_task("letter"), load_dataset(root).episodes
    refs = references_of({"references": task.references(eps), "task": task.to_dict()})
    js = [judge_letter(e.columns, refs[e.meta["paper_height_mm"]], task.geometry().contact_force_min_n)
          for e in eps]  # fmt: skip
    f = [j["fidelity"] for j in js]
    rep = replay_baseline(eps, refs, ("conv", "fb"), task=task)
    row = {
        "label": label, "data": str(root), "demos": len(eps), "demos_strict": sum(j["success"] for j in js),
        "frechet_mm": [round(min(x["frechet_mm"] for x in f), 2), round(max(x["frechet_mm"] for x in f), 2)],
        "duration_s": [round(min(x["duration_s"] for x in f), 2), round(max(x["duration_s"] for x in f), 2)],
        "contact": [round(min(x["contact_fraction"] for x in f), 3),
                    round(max(x["contact_fraction"] for x in f), 3)],
        "replay": [{"command": r.command, "n": r.n, "strict": r.strict, "loose": r.loose} for r in rep],
        "replay_failed": [[x["reason"] for x in r.rows if not x["success"]] for r in rep],
        "provenance": provenance(),
    }  # fmt: skip
    print(json.dumps({k: v for k, v in row.items() if k != "provenance"}))
    with out.open("a") as fh:
        fh.write(json.dumps(row) + "\n")


def rows_of(results: Path, label: str, out: Path) -> None:
    res = json.loads(results.read_text())
    lines = []
    for cmd in sorted({r["command"] for r in res["rows"]}):
        rs = [r for r in res["rows"] if r["command"] == cmd]
        k, n = sum(r["success"] for r in rs), len(rs)
        kl = sum(bool(r["loose"]["success"]) for r in rs)
        per = {}
        for r in rs:
            per.setdefault(f"{r['height_mm']:g}", [0, 0])
            per[f"{r['height_mm']:g}"][0] += bool(r["success"])
            per[f"{r['height_mm']:g}"][1] += 1
        row = {
            "label": label, "task": res.get("task"), "model": res["model"], "protocol": res["protocol"],
            "command": cmd, "strict": [k, n], "strict_wilson95": [round(x, 3) for x in wilson_interval(k, n)],
            "loose": [kl, n], "per_height": per,
            "failed": dict(Counter(f for r in rs if not r["success"]
                                   for f in ((r.get("strict") or {}).get("failed") or []))),
            "replay": [{k2: d[k2] for k2 in ("command", "n", "strict", "loose")}
                       for d in ((res.get("diagnostics") or {}).get("replay") or [])],
            "provenance": res.get("provenance"), "source": str(results),
        }  # fmt: skip
        lines.append(json.dumps(row))
        print(
            f"{label:30s} {res['protocol']:4s} {cmd:4s} strict {k}/{n} "
            f"[{row['strict_wilson95'][0]:.2f}-{row['strict_wilson95'][1]:.2f}] "
            f"loose {kl}/{n} {row['failed']}"
        )
    with out.open("a") as f:
        f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    if sys.argv[1] == "diag":
        diag(sys.argv[2], Path(sys.argv[3]), int(sys.argv[4]) if len(sys.argv) > 4 else 4)
    elif sys.argv[1] == "align":
        rest = sys.argv[2:]
        out = JSONL.with_name("issue25_letter_align.jsonl")
        if "--out" in rest:
            i = rest.index("--out")
            out = Path(rest[i + 1])
            rest = rest[:i] + rest[i + 2 :]
        align(rest[0], rest[1], int(rest[2]) if len(rest) > 2 else 4, out)
    elif sys.argv[1] in ("rows", "demos"):
        rest = sys.argv[2:]
        out = JSONL
        if "--out" in rest:
            i = rest.index("--out")
            out = Path(rest[i + 1])
            rest = rest[:i] + rest[i + 2 :]
        (rows_of if sys.argv[1] == "rows" else demos)(Path(rest[0]), rest[1], out)
    else:
        raise SystemExit(__doc__)
