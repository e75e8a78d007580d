"""Issue 24 study: the margin study's candidates with fb's hold leading by the LPF's delay.

The tenth rule (docs/training.md, "Why fb is slower than conv") compared fb with and without
``RunSettings.lpf_lead`` on checkpoints that ``train``'s race had kept *under the delayed fb*,
which favours the candidates whose balance suits the delay. The fair comparison races under
each arm. This runs :mod:`issue24_margin` (the same recipe, seeds and candidates: a training
is deterministic here) with every fb run of the study under ``lpf_lead=True``, and stores the
rows under its own NAME, so that ``issue24_margin.py --compare`` replays ``train``'s race on
either arm's runs. conv is unaffected by the lead, so its rows must equal the earlier study's
run for run; ``--check NAME OLD`` says whether they do (the candidates are then the same).

Usage::

    python studies/issue24_lead_margin.py NAME model=s2sm autoregression=10 seeds=44,45
    python studies/issue24_lead_margin.py --check NAME OLD_NAME
    python studies/issue24_lead_margin.py --compare NAME OLD_NAME [sizes=5] [seeds=44-73]
"""

from __future__ import annotations

import contextlib
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import issue24_margin  # noqa: E402

from bilateral_il.evaluation.stats import wilson_interval  # noqa: E402
from bilateral_il.execution import runner  # noqa: E402

_FOR_TASK_ATTR = runner.RunSettings.__dict__["for_task"]  # the classmethod itself, restored as it was
_FOR_TASK = _FOR_TASK_ATTR.__func__


@contextlib.contextmanager
def with_lead():
    """Inside, every ``RunSettings.for_task`` has ``lpf_lead=True`` (fb's runs only differ);
    restored on the way out (the smoke test runs the script in its own process)."""

    def for_task(cls, task, **fields):
        fields.setdefault("lpf_lead", True)
        return _FOR_TASK(cls, task, **fields)

    runner.RunSettings.for_task = classmethod(for_task)
    try:
        yield
    finally:
        runner.RunSettings.for_task = _FOR_TASK_ATTR


def _rows(name: str) -> dict[tuple[int, str], dict]:
    out = {}
    for line in issue24_margin.LOG.read_text().splitlines():
        r = json.loads(line)
        if r["name"] == name:
            out[(r["seed"], r["candidate"])] = r
    return out


def check(name: str, old: str) -> str:
    """Whether the conv runs of ``name`` equal ``old``'s, candidate by candidate."""
    new, ref = _rows(name), _rows(old)
    same = diff = missing = 0
    for key, r in new.items():
        if key not in ref:
            missing += 1
            continue
        for part in ("select", "dev"):
            a = [x for x in r[part] if x["command"] == "conv"]
            b = [x for x in ref[key][part] if x["command"] == "conv"]
            same, diff = (same + 1, diff) if a == b else (same, diff + 1)
    return (f"{name} against {old}: conv runs equal in {same} of {same + diff} (candidate, part); "
            f"{missing} candidates not in {old}")  # fmt: skip


def compare(name: str, old: str, size: int, seeds: set[int] | None) -> str:
    """``train``'s race (2 rounds of 12 runs, strict count) on each arm, calls of ``size`` seeds:
    the kept candidate's dev-report runs, conv and fb apart, and which candidate each call kept."""
    race = issue24_margin.RACES["halving, 2 rounds of 12 runs (count)"]
    lines = [
        "| arm | fb per call (of 12) | conv per call | fb pooled | conv pooled | conv + fb |",
        "|---|---|---|---|---|---|",
    ]
    kept_lines: list[str] = []
    for label, nm in (("without the lead", old), ("with the lead", name)):
        rows = _rows(nm)
        by_seed: dict[int, list[dict]] = {}
        for (s, _), r in rows.items():  # the file's order: a seed's val-best weights, then its snapshots,
            if seeds is None or s in seeds:  # as train's race sees them (ties go to the earlier)
                by_seed.setdefault(s, []).append(r)
        ss = sorted(by_seed)
        groups = [ss[i : i + size] for i in range(0, len(ss) - size + 1, size)]
        fb, cv, kept = [], [], []
        for g in groups:
            pick = issue24_margin.race_pick([c for s in g for c in by_seed[s]], race)
            fb.append(sum(x["success"] for x in pick["dev"] if x["command"] == "fb"))
            cv.append(sum(x["success"] for x in pick["dev"] if x["command"] == "conv"))
            kept.append(f"{pick['seed']}/{pick['candidate']}")
        n = 12 * len(groups)
        lo, hi = wilson_interval(sum(fb), n)
        lines.append(f"| {label} ({nm}) | {', '.join(map(str, fb))} | {', '.join(map(str, cv))} | "
                     f"{sum(fb)}/{n}, {100 * sum(fb) / n:.0f} % [{100 * lo:.0f}–{100 * hi:.0f} %] | "
                     f"{sum(cv)}/{n} | {sum(fb) + sum(cv)}/{2 * n} |")  # fmt: skip
        kept_lines.append(f"- kept {label}: {', '.join(kept)}")
    return "\n".join(lines + [""] + kept_lines)


if __name__ == "__main__":
    a = sys.argv[1:]
    if a[:1] == ["--check"]:
        print(check(a[1], a[2]))
    elif a[:1] == ["--compare"]:
        kv = dict(x.split("=", 1) for x in a[3:])
        sz = int(kv.get("sizes", "1"))
        rng = kv.get("seeds")
        only = None if rng is None else set(range(int(rng.split("-")[0]), int(rng.split("-")[1]) + 1))
        print(compare(a[1], a[2], sz, only))
    else:
        with with_lead():
            issue24_margin.main(a)
