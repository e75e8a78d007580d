"""Issue 24 study: what the command feedback's correction does to the swing, per height.

Diagnosis only (it decides nothing). Over the S2SM N = 10 margin and ends rows (168 candidates,
dev heights 62/38/25 mm and 66/22 mm), fb draws fewer strict runs than conv at every height, and
its main failure is a slow swing (θ1 period above +10 %). fb commands
``LPF{M̂[t+1] + (Ŝ[t] − S_res[t])}`` (docs/execution.md). This study measures, in closed-loop
runs, what the correction ``e = θ̂_s1[t] − θ_s1[t]`` is made of: regressed at the policy steps on
the measured θ1 velocity and on θ1 about its mean,

    e ≈ a·ω1 + b·(θ1 − mean θ1) + c,

``a`` (seconds) is a lag when negative (fb then commands where the slave was |a| s ago, which
slows the loop) and ``b`` a gain (fb shrinks the swing when negative). The same fit of the
open-loop, teacher-forced Ŝ on the dataset's demonstrations (training and validation alike)
says whether the lag is the model's own (it predicts the slave's next state behind the true
one) or the loop's.

Every candidate under RUN_DIR (its checkpoint and any snapshots ``train`` left there; after
a race only the kept checkpoint), dev-report seeds 5000 … 5000 + runs − 1, conv and fb, at
the dev heights and the ends heights 66 and 22 mm (neither a test nor a training height).

Usage::

    python studies/issue24_fb_lag.py RUN_DIR [label=NAME] [runs=2] [data=DIR (default runs/data)]
    python studies/issue24_fb_lag.py --summary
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
from bilateral_il.experiments.provenance import provenance  # noqa: E402
from bilateral_il.experiments.selection import _candidates  # noqa: E402
from bilateral_il.signals import STEPS_PER_POLICY  # noqa: E402

LOG = ROWS / "issue24_fb_lag.jsonl"
HEIGHTS_MM = (66.0, 62.0, 38.0, 25.0, 22.0)
DEV_SEED0 = 5000


def fit_correction(s_hat: np.ndarray, s: np.ndarray, stride: int = STEPS_PER_POLICY) -> dict:
    """``e = θ̂_s1 − θ_s1`` on ``[1, ω1, θ1 − mean]`` at the policy steps (rows where Ŝ is known).

    ``s_hat``, ``s``: (T, 9) at 1 ms. Returns the lag ``a`` [s], the gain ``b``, the offset
    ``c`` [rad], the RMS of e [rad] and the fraction of its variance the fit explains.
    """
    idx = np.arange(0, len(s), stride)
    e = s_hat[idx, 0] - s[idx, 0]
    ok = np.isfinite(e) & np.isfinite(s[idx, 3])
    e, th, om = e[ok], s[idx, 0][ok], s[idx, 3][ok]
    if len(e) < 10:
        return {"lag_s": None, "gain": None, "offset": None, "rms": None, "r2": None, "n": int(len(e))}
    x = np.stack([np.ones_like(e), om, th - th.mean()], axis=1)
    coef, *_ = np.linalg.lstsq(x, e, rcond=None)
    res = e - x @ coef
    r2 = 1.0 - float(res.var() / e.var()) if e.var() > 0 else float("nan")
    return {"lag_s": float(coef[1]), "gain": float(coef[2]), "offset": float(coef[0]),
            "rms": float(np.sqrt(np.mean(e**2))), "r2": r2, "n": int(len(e))}  # fmt: skip


def open_loop_fit(policy, episodes) -> dict:
    """The same fit of the teacher-forced Ŝ (its 20 ms prediction for each frame) on the
    dataset's demonstrations: the model's own lag, before any loop."""
    model = getattr(policy, "model", policy)
    model.eval()
    fits = []
    for ep in episodes:
        s = np.asarray(ep.columns["observation.state"], dtype=np.float64)
        t = len(s) // STEPS_PER_POLICY
        x = torch.as_tensor(s[: t * STEPS_PER_POLICY : STEPS_PER_POLICY][None], dtype=torch.float32)
        with torch.no_grad():
            s_hat, _, _ = model(x[:, :-1], None)
        sh = np.full((t, 9), np.nan)
        sh[1:] = s_hat[0].numpy()  # the prediction for step k + 1, made at step k
        fits.append(fit_correction(sh, s[: t * STEPS_PER_POLICY : STEPS_PER_POLICY], stride=1))
    keys = ("lag_s", "gain", "rms")
    return {k: float(np.median([f[k] for f in fits if f[k] is not None])) for k in keys}


def main(argv: list[str]) -> None:
    from bilateral_il.execution.runner import RunSettings, run_autonomous
    from bilateral_il.task import HeightSchedule
    from bilateral_il.tasks import get_task

    t0 = time.time()
    run_dir = Path(argv[0])
    kv = dict(a.split("=", 1) for a in argv[1:])
    label, runs = kv.get("label", run_dir.name), int(kv.get("runs", "2"))
    torch.set_num_threads(1)
    task = get_task("arcs")
    cands = _candidates(run_dir)
    refs = cands[0][2].references
    # the open-loop fit on every demonstration of the dataset (training and validation alike)
    episodes = load_dataset(Path(kv.get("data", str(DATA)))).episodes
    schedules = [HeightSchedule.constant(h) for h in HEIGHTS_MM for _ in range(runs)]
    seeds = [DEV_SEED0 + i for _ in HEIGHTS_MM for i in range(runs)]
    LOG.parent.mkdir(parents=True, exist_ok=True)
    for name, _, pol in cands:
        row = {"label": label, "candidate": str(name), "runs": []}
        heights = [h for h in HEIGHTS_MM for _ in range(runs)]
        for command in ("conv", "fb"):
            st = RunSettings.for_task(task, duration_s=RUN_S, command=command)
            results = run_autonomous(pol, schedules, seeds, st)
            for res, h, sd in zip(results, heights, seeds, strict=True):
                rec, judged = res.record, task.judge(res, refs)
                fid = judged.get("fidelity") or {}
                s_hat, s = np.asarray(rec["prediction.slave"]), np.asarray(rec["observation.state"])
                run = {"command": command, "height": h, "seed": sd, "success": bool(judged["success"])}
                run["failed"] = list((judged.get("strict") or {}).get("failed") or ())
                run["period"] = fid.get("theta1_period_ratio")
                run["amplitude"] = fid.get("theta1_amplitude_ratio")
                row["runs"].append({**run, **fit_correction(s_hat, s)})
        row["open_loop"] = open_loop_fit(pol, episodes)
        row["provenance"] = provenance(argv=["studies/issue24_fb_lag.py", *argv], started=t0)
        with LOG.open("a") as f:
            f.write(json.dumps(row) + "\n")
        parts = []
        for c in ("conv", "fb"):
            rr = [r for r in row["runs"] if r["command"] == c]
            lag = np.nanmedian([r["lag_s"] if r["lag_s"] is not None else np.nan for r in rr]) * 1e3
            parts.append(f"{c} {sum(r['success'] for r in rr)}/{len(rr)} lag {lag:.1f} ms")
        print(f"{label} {name}: " + ", ".join(parts), flush=True)


def summary() -> None:
    rows = [json.loads(x) for x in LOG.read_text().splitlines()]
    print(f"{len(rows)} candidates")
    print("height command  strict  lag ms (median)  gain (median)  period (median)  rms mrad")
    for h in HEIGHTS_MM:
        for c in ("conv", "fb"):
            rr = [r for row in rows for r in row["runs"] if r["command"] == c and r["height"] == h]
            lag = np.nanmedian([r["lag_s"] if r["lag_s"] is not None else np.nan for r in rr]) * 1e3
            gain = np.nanmedian([r["gain"] if r["gain"] is not None else np.nan for r in rr])
            per = np.nanmedian([r["period"] if r["period"] is not None else np.nan for r in rr])
            rms = np.nanmedian([r["rms"] if r["rms"] is not None else np.nan for r in rr]) * 1e3
            k = sum(r["success"] for r in rr)
            print(f"{h:5.0f}  {c:4s}  {k:3d}/{len(rr):3d}  {lag:8.1f}  {gain:8.3f}  {per:8.3f}  {rms:6.2f}")


if __name__ == "__main__":
    if sys.argv[1:2] == ["--summary"]:
        summary()
    else:
        main(sys.argv[1:])
