"""Issue 24 study: which channel of the command feedback slows the swing? (diagnosis, dev only)

Over the S2SM N = 10 margin and ends rows (168 candidates), fb draws fewer strict runs than
conv at every dev height, mostly by a slow swing: the median θ1 period ratio is 0.03–0.04
higher with fb at every height (``--stored s2sm10_def`` prints it from those rows). In closed
loop the θ correction of fb, ``θ̂_s[t] − θ_s[t]``, has an RMS of 0.9–1.6 mrad
(``studies/issue24_fb_lag.py``), about 0.4 % of θ1's spread: the slave reaches what the model
predicted, so eq. 12 hardly moves the command. The torque correction of eq. 14 is 14–33 % of
τ's spread. (The two spreads come from a check on one checkpoint that was not stored.) Under
4ch control τ̂_m ≈ −τ̂_s, so eq. 14 gives the slave's force controller
``−Kf/2·(τ_cmd + τ_res) ≈ Kf·(τ̂_s − τ_res)``, twice conv's ``Kf/2·(τ̂_s − τ_res)``:
fb doubles the force loop's gain on what the model predicts of the slave's own reaction.

This study runs the same checkpoints with the feedback on some channels only (the others as
conv), every other setting the runner's default:

- ``conv``: no feedback; ``fb``: eqs. 12–14 (both as the runner has them);
- ``fb_pos``: eqs. 12 and 13 only (θ, ω), τ as conv;
- ``fb_tau``: eq. 14 only, all three joints;
- ``fb_tau1``: eq. 14 on joint 1 only (the swing's joint); ``fb_tau23``: on joints 2 and 3;
- ``fb_lpf``: no correction at all, only the LPF of eq. 15 (conv's command, filtered);
- ``fb_lead``: fb with ``RunSettings.lpf_lead``, the linear hold leading by the LPF's delay,
  ``K/(1 − K)`` control periods (1 ms for K = 0.5): the filtered command then reaches each
  frame's own instant on a ramp, as the unfiltered hold does (the tenth rule, docs/training.md).
  The tenth rule's rows ran it as a patch of the Python loop's hold with the same formula; that
  patch and ``lpf_lead`` give the same runs bit for bit.

``engine=python`` runs the Python batch loop (the tenth rule's rows did); every variant of a
row runs on the same engine.

The other fb variants patch :meth:`FeedbackCommand.update` (the generator named ``fb``), so the
runner's 1 ms LPF of eq. 15 applies to each alike. Dev-report seeds 5000 …, the dev heights
62/38/25 mm and the ends heights 66/22 mm (neither a test nor a training height).

Usage::

    python studies/issue24_fb_channels.py RUN_DIR [RUN_DIR ...] [runs=2] [variants=conv,fb,...]
        [engine=auto|python] [heights=62,38,25] [seed0=5000] [tag=NAME]
    python studies/issue24_fb_channels.py --summary [tag=NAME]
    python studies/issue24_fb_channels.py --stored NAME   # conv against fb over the margin/ends rows
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import ROWS, RUN_S  # noqa: E402

from bilateral_il.execution import command as command_mod  # noqa: E402
from bilateral_il.experiments.provenance import provenance  # noqa: E402
from bilateral_il.signals import OMEGA, THETA  # noqa: E402

LOG = ROWS / "issue24_fb_channels.jsonl"
HEIGHTS_MM = (66.0, 62.0, 38.0, 25.0, 22.0)
DEV_SEED0 = 5000
#: Variant -> (channels with the + correction of eqs. 12-13, channels with the − correction of 14).
VARIANTS = {
    "conv": None,
    "fb": (np.r_[THETA, OMEGA], np.arange(6, 9)),
    "fb_pos": (np.r_[THETA, OMEGA], np.array([], dtype=int)),
    "fb_tau": (np.array([], dtype=int), np.arange(6, 9)),
    "fb_tau1": (np.array([], dtype=int), np.array([6])),
    "fb_tau23": (np.array([], dtype=int), np.array([7, 8])),
    "fb_lpf": (np.array([], dtype=int), np.array([], dtype=int)),
    "fb_lead": "lead",
}
_ORIGINAL_UPDATE = command_mod.FeedbackCommand.update


def patched_update(plus: np.ndarray, minus: np.ndarray):
    """``FeedbackCommand.update`` with the correction on ``plus`` (+e) and ``minus`` (−e) only."""

    def update(self, m_hat_next, s_hat_now=None, s_res_now=None):
        x = command_mod._as_batch("m_hat_next", m_hat_next, self.batch_size).copy()
        if s_hat_now is not None:
            err = (command_mod._as_batch("s_hat_now", s_hat_now, self.batch_size)
                   - command_mod._as_batch("s_res_now", s_res_now, self.batch_size))  # fmt: skip
            x[:, plus] += err[:, plus]
            x[:, minus] -= err[:, minus]
        self._y = x if self._y is None else self.lpf_k * self._y + (1.0 - self.lpf_k) * x
        return self._y.copy()

    return update


def run_variant(
    policy,
    variant: str,
    runs: int,
    refs,
    engine: str = "auto",
    heights_mm: tuple[float, ...] = HEIGHTS_MM,
    seed0: int = DEV_SEED0,
) -> list[dict]:
    from bilateral_il.execution.runner import RunSettings, run_autonomous
    from bilateral_il.task import HeightSchedule
    from bilateral_il.tasks import get_task

    task = get_task("arcs")
    spec = VARIANTS[variant]
    heights = [h for h in heights_mm for _ in range(runs)]
    seeds = [seed0 + i for _ in heights_mm for i in range(runs)]
    try:
        if spec not in (None, "lead"):
            command_mod.FeedbackCommand.update = patched_update(*spec)
        st = RunSettings.for_task(task, duration_s=RUN_S, command="conv" if spec is None else "fb",
                                  lpf_lead=spec == "lead")  # fmt: skip
        res = run_autonomous(policy, [HeightSchedule.constant(h) for h in heights], seeds, st, engine=engine)
    finally:
        command_mod.FeedbackCommand.update = _ORIGINAL_UPDATE
    out = []
    for r, h, sd in zip(res, heights, seeds, strict=True):
        j = task.judge(r, refs)
        fid = j.get("fidelity") or {}
        row = {"variant": variant, "engine": engine, "height": h, "seed": sd}
        row["success"] = bool(j["success"])
        row["failed"] = list((j.get("strict") or {}).get("failed") or ())
        row["period"] = fid.get("theta1_period_ratio")
        row["amplitude"] = fid.get("theta1_amplitude_ratio")
        out.append(row)
    return out


def main(argv: list[str]) -> None:
    from bilateral_il.policies.policy import load_policy

    t0 = time.time()
    dirs = [a for a in argv if "=" not in a]
    kv = dict(a.split("=", 1) for a in argv if "=" in a)
    runs = int(kv.get("runs", "2"))
    torch.set_num_threads(1)
    variants = kv["variants"].split(",") if "variants" in kv else [v for v in VARIANTS if v != "fb_lead"]
    engine = kv.get("engine", "auto")
    heights = tuple(float(h) for h in kv["heights"].split(",")) if "heights" in kv else HEIGHTS_MM
    seed0 = int(kv.get("seed0", DEV_SEED0))
    tag = kv.get("tag", "")
    for d in dirs:
        pol = load_policy(d)
        rows = [
            r for v in variants for r in run_variant(pol, v, runs, pol.references, engine, heights, seed0)
        ]
        row = {"checkpoint": str(d), "tag": tag, "runs": rows, "provenance": provenance(
            argv=["studies/issue24_fb_channels.py", *argv], started=t0)}  # fmt: skip
        with LOG.open("a") as f:
            f.write(json.dumps(row) + "\n")
        counts = {v: (sum(r["success"] for r in rows if r["variant"] == v),
                      sum(r["variant"] == v for r in rows)) for v in variants}  # fmt: skip
        print(d, ", ".join(f"{v} {k}/{n}" for v, (k, n) in counts.items()), flush=True)


def _median(xs: list) -> float:
    a = np.array([np.nan if x is None else x for x in xs], dtype=float)
    return float(np.nanmedian(a)) if np.isfinite(a).any() else float("nan")


def summary(argv: list[str]) -> None:
    kv = dict(a.split("=", 1) for a in argv if "=" in a)
    rows = [json.loads(x) for x in LOG.read_text().splitlines()]
    rows = [r for r in rows if r.get("tag", "") == kv.get("tag", "")]
    variants = [v for v in VARIANTS if any(r["variant"] == v for row in rows for r in row["runs"])]
    heights = sorted({r["height"] for row in rows for r in row["runs"]}, reverse=True)
    print(f"{len(rows)} checkpoints (tag {kv.get('tag', '')!r})")
    print("checkpoint" + "".join(f"  {v:>8s}" for v in variants))
    for row in rows:
        cells = []
        for v in variants:
            rr = [r for r in row["runs"] if r["variant"] == v]
            cells.append(f"  {sum(r['success'] for r in rr):3d}/{len(rr):<4d}")
        print(row["checkpoint"] + "".join(cells))
    print("variant    strict   period ratio per height " + "/".join(f"{h:.0f}" for h in heights)
          + " (median)   amplitude (median)")  # fmt: skip
    for v in variants:
        rr = [r for row in rows for r in row["runs"] if r["variant"] == v]
        per = [_median([r["period"] for r in rr if r["height"] == h]) for h in heights]
        amp = _median([r["amplitude"] for r in rr])
        print(f"{v:9s} {sum(r['success'] for r in rr):3d}/{len(rr):3d}   "
              + " / ".join(f"{p:.3f}" for p in per) + f"   {amp:.3f}")  # fmt: skip


def stored(name: str) -> str:
    """conv against fb over the stored margin and ends rows of ``name`` (every candidate, every run):
    strict, median θ1 period and amplitude ratios, and how often "period" failed, per height."""
    out = ["| height | conv strict | fb strict | median θ1 period, conv / fb | median amplitude, conv / fb "
           "| fb runs failing on the period |", "|---|---|---|---|---|---|"]  # fmt: skip
    runs = []
    for log in (ROWS / "issue24_margin.jsonl", ROWS / "issue24_ends.jsonl"):
        for line in log.read_text().splitlines():
            r = json.loads(line)
            if r["name"] == name and r["seed"] in _ends_seeds(name):
                for part in ("select", "dev"):
                    rows = json.loads(r[part]) if isinstance(r[part], str) else r[part]
                    runs += rows
    for h in sorted({r["height"] for r in runs}, reverse=True):
        by = {c: [r for r in runs if r["height"] == h and r["command"] == c] for c in ("conv", "fb")}
        per = {c: _median([r["fidelity"].get("theta1_period_ratio") for r in rr]) for c, rr in by.items()}
        amp = {c: _median([r["fidelity"].get("theta1_amplitude_ratio") for r in rr]) for c, rr in by.items()}
        k = {c: sum(r["success"] for r in rr) for c, rr in by.items()}
        slow = sum("period" in r["failed"] for r in by["fb"])
        n_c, n_f = len(by["conv"]), len(by["fb"])
        cells = [
            f"{h:.0f} mm",
            f"{k['conv']}/{n_c}",
            f"{k['fb']}/{n_f}",
            f"{per['conv']:.2f} / {per['fb']:.2f}",
            f"{amp['conv']:.2f} / {amp['fb']:.2f}",
            str(slow),
        ]
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def _ends_seeds(name: str) -> set[int]:
    """The training seeds with rows at the ends heights too (the candidates of both studies)."""
    return {json.loads(line)["seed"] for line in (ROWS / "issue24_ends.jsonl").read_text().splitlines()
            if json.loads(line)["name"] == name}  # fmt: skip


if __name__ == "__main__":
    if sys.argv[1:2] == ["--summary"]:
        summary(sys.argv[2:])
    elif sys.argv[1:2] == ["--stored"]:
        print(stored(sys.argv[2]))
    else:
        main(sys.argv[1:])
