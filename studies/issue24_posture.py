"""Issue 24 diagnostic: where does a closed-loop run that misses A or B put the pen?

Strict failures at the upper dev height are mostly "too few alternating passes" with the θ1
swing intact (docs/training.md). A pass needs the pen tip within 5 mm of A or B, and A and B
lie at the same distance from the base (x = 152.9 mm in the desk frame); the demonstrations keep
the pen near it at every height (x ≈ 154–156 mm). This script runs each checkpoint on the dev
protocol (dev heights 62/38/25 mm, dev run seeds 5000+, conv and fb) and measures, per run and
after the first 3 s: the mean radial position of the pen tip (x, desk frame) and its offset from
A's, the closest approach to A and to B, θ1's amplitude ratio and the strict verdict with its
failed criteria; and the slave's θ1 against the command the runner gave it (the lag at the peak of
their cross-correlation, both amplitudes), beside the demonstrations' slave behind their master.
Dev protocol only; never the test heights or seeds. Usage::

    python studies/issue24_posture.py [runs=4] runs/study24/act_fair_s0 runs/study24/act_fair_s1 ...
    python studies/issue24_posture.py --table

One JSON row per checkpoint goes to studies/issue24_posture.jsonl with the provenance block.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import DATA, ROWS, RUN_S  # noqa: E402

from bilateral_il.datasets import load_dataset  # noqa: E402
from bilateral_il.evaluation.protocols import PROTOCOLS  # noqa: E402
from bilateral_il.execution.outputs import run_metrics  # noqa: E402
from bilateral_il.execution.runner import RunSettings, run_autonomous  # noqa: E402
from bilateral_il.experiments.provenance import provenance  # noqa: E402
from bilateral_il.policies.policy import load_policy  # noqa: E402
from bilateral_il.task import HeightSchedule  # noqa: E402

LOG = ROWS / "issue24_posture.jsonl"
SKIP_S = 3.0  # the approach and the first stroke
CONTROL_HZ = 1000


def _name(path: str) -> str:
    """The checkpoint's folder, or for a LeRobot checkpoint (``.../NAME/checkpoints/last/pretrained_model``)
    its run folder's parent and name (``fair-seed3/lerobot-act``)."""
    p = Path(path)
    if p.name == "pretrained_model" and len(p.parts) >= 5:
        return f"{p.parts[-5]}/{p.parts[-4]}"
    return p.name


def posture(rec: dict, task, skip: int) -> dict:
    """Pen-tip statistics of one record after ``skip`` frames (mm)."""
    xy = np.asarray(rec["truth.pen_tip_m"])[skip:, :2]
    a, b = (np.linalg.norm(xy - p, axis=1).min() for p in (task.point_a_m, task.point_b_m))
    x = float(xy[:, 0].mean())
    return {"x_mm": x * 1e3, "x_offset_mm": (x - float(task.point_a_m[0])) * 1e3,
            "closest_a_mm": float(a * 1e3), "closest_b_mm": float(b * 1e3)}  # fmt: skip


def lag_ms(lead: np.ndarray, follow: np.ndarray, max_lag: int = 200) -> int:
    """How many 1 ms frames ``follow`` lags ``lead`` (the peak of their cross-correlation)."""
    a, b = lead - lead.mean(), follow - follow.mean()
    n = len(a) - 2 * max_lag

    def corr(k: int) -> float:  # Pearson over the same window, so a finite window has no bias
        return float(np.corrcoef(a[max_lag : max_lag + n], b[max_lag + k : max_lag + k + n])[0, 1])

    return max(range(-max_lag, max_lag + 1), key=corr)


def loop(rec: dict, skip: int) -> dict:
    """θ1 of the slave against the command the runner gave it: the lag (ms) and both amplitudes."""
    cmd, s = np.asarray(rec["command.state"])[skip:, 0], np.asarray(rec["observation.state"])[skip:, 0]
    half = lambda x: float((np.percentile(x, 95) - np.percentile(x, 5)) / 2)  # noqa: E731
    return {
        "slave_lag_ms": lag_ms(cmd, s),
        "command_theta1_amp_rad": half(cmd),
        "slave_theta1_amp_rad": half(s),
    }


def score(policy, runs: int) -> list[dict]:
    proto = PROTOCOLS["dev"]
    envs = [(h, s) for h in proto.heights_mm for s in proto.seeds(runs)]
    skip = int(min(SKIP_S, RUN_S / 3) * CONTROL_HZ)
    out = []
    for command in ("conv", "fb"):
        st = RunSettings(command=command, duration_s=RUN_S)
        res = run_autonomous(policy, [HeightSchedule.constant(h) for h, _ in envs], [s for _, s in envs], st)
        for (h, s), r in zip(envs, res, strict=True):
            m = run_metrics(r, st.task, policy.references)
            fid = m.get("fidelity") or {}
            out.append({"command": command, "height_mm": h, "seed": s, "success": bool(m["success"]),
                        "failed": m["strict"]["failed"], "amp": fid.get("theta1_amplitude_ratio"),
                        **posture(r.record, st.task, skip), **loop(r.record, skip)})  # fmt: skip
    return out


def table(log: Path = LOG) -> str:
    """Per checkpoint and dev height: strict, median x offset and θ1 amplitude ratio; then the
    runs pooled by |x offset| band."""
    latest = {}  # a checkpoint scored again (the same runs, more fields): its last row
    for line in log.read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            latest[r["checkpoint"]] = r
    rows = list(latest.values())
    out = ["| checkpoint | height | strict | median x offset (mm) | median θ1 amplitude |",
           "|---|---|---|---|---|"]  # fmt: skip
    runs = []
    for r in rows:
        by: dict[float, list[dict]] = {}
        for e in r["runs"]:
            by.setdefault(e["height_mm"], []).append(e)
            runs.append(e)
        for h, es in by.items():
            amp = [e["amp"] for e in es if e["amp"] is not None]
            out.append(f"| {r['checkpoint']} | {h:g} mm | {sum(e['success'] for e in es)}/{len(es)} | "
                       f"{np.median([e['x_offset_mm'] for e in es]):+.1f} | "
                       f"{np.median(amp) if amp else float('nan'):.2f} |")  # fmt: skip
    out += ["", "| \\|x offset\\| (mm) | runs | strict | failed for passes (strokes/gap) "
            "| failed for amplitude |", "|---|---|---|---|---|"]  # fmt: skip
    for lo, hi in ((0, 2), (2, 4), (4, 6), (6, 99)):
        es = [e for e in runs if lo <= abs(e["x_offset_mm"]) < hi]
        if es:
            passes = sum(bool({"strokes", "gap"} & set(e["failed"])) for e in es)
            amp = sum("amplitude" in e["failed"] for e in es)
            out.append(f"| {lo}–{hi if hi < 99 else '…'} | {len(es)} | {sum(e['success'] for e in es)} | "
                       f"{passes} | {amp} |")  # fmt: skip
    return "\n".join(out)


def main() -> None:
    t0 = time.time()
    if sys.argv[1:] == ["--table"]:
        print(table())
        return
    args = sys.argv[1:]
    runs = 4
    if args and args[0].startswith("runs="):
        runs = int(args.pop(0).split("=", 1)[1])
    torch.set_num_threads(1)
    demo_x, demo_lag = {}, {}
    for ep in load_dataset(DATA).episodes:
        tip = ep.columns.get("truth.pen_tip_m")
        h = ep.meta.get("paper_height_mm")
        if tip is not None:
            demo_x.setdefault(h, []).append(float(np.asarray(tip)[3000:, 0].mean() * 1e3))
        m, sl = (
            np.asarray(ep.columns["action"])[2000:, 0],
            np.asarray(ep.columns["observation.state"])[2000:, 0],
        )
        demo_lag.setdefault(h, []).append(lag_ms(m, sl))  # the slave behind the operator's master
    for path in args:
        row = {
            "checkpoint": _name(path),
            "runs_per_height": runs,
            "runs": score(load_policy(path), runs),
            "demonstrations_x_mm": {f"{h:g}": float(np.mean(v)) for h, v in demo_x.items() if h is not None},
            "demonstrations_slave_lag_ms": {f"{h:g}": v for h, v in demo_lag.items() if h is not None},
            "provenance": provenance(argv=sys.argv, started=t0),
        }
        with open(LOG, "a") as f:
            f.write(json.dumps(row) + "\n")
        ok = sum(e["success"] for e in row["runs"])
        print(row["checkpoint"], f"strict {ok}/{len(row['runs'])}",
              "x offset", [round(e["x_offset_mm"], 1) for e in row["runs"][:: runs]], flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
