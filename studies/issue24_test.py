"""Issue 24 on the TEST protocol: `bilateral-il train` with its defaults, as a user calls it.

Five training seeds (100–104, never used by the dev study) per recipe; each checkpoint is run
with `bilateral-il evaluate --protocol test --seeds 10` (the five test heights × 10 test
seeds = 50 runs per command). No choice is made from these rows: the recipes were fixed on
the dev protocol first (studies/issue24.jsonl, docs/training.md). Usage::

    python studies/issue24_test.py RECIPE [RECIPE ...]   # recipes: act, s2sm5
    python studies/issue24_test.py s2sm5 seeds=7 eval_seeds=1 -- --epochs 2   # tiny (the smoke test)
    python studies/issue24_test.py --table               # the rows as markdown
    python studies/issue24_test.py wipe_act eval_seeds=4  # issue 25: ACT on the wipe's test protocol
    python studies/issue24_test.py --table wipe_act
    python studies/issue24_test.py letter_act protocol=dev seeds=0,3,6 eval_seeds=4  # the letter, dev first
    python studies/issue24_test.py letter_act eval_seeds=4 seeds=100,103,106,109,112  # then its test

One JSON row per (recipe, training seed) goes to docs/results/issue24-test.jsonl (the wipe's
recipes: docs/results/issue25-wipe-test.jsonl, on ``bilateral-il collect --task wipe``'s default
demonstrations, collected first if missing; the letter's: docs/results/issue25-letter-test.jsonl)
with the provenance block; a row already there is not run again. ``protocol=dev`` runs
``evaluate --protocol dev`` instead and writes the rows to studies/ (``issue24_test_dev.jsonl``),
for a check on the dev protocol before a recipe's test rows are run.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import _SMOKE, DATA, OUT, ROWS, RUN_S  # noqa: E402

from bilateral_il.evaluation.stats import wilson_interval  # noqa: E402
from bilateral_il.experiments.provenance import provenance  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
LOG = ROWS / "issue24-test.jsonl" if _SMOKE else ROOT / "docs" / "results" / "issue24-test.jsonl"
WIPE_LOG = (
    ROWS / "issue25-wipe-test.jsonl" if _SMOKE else ROOT / "docs" / "results" / "issue25-wipe-test.jsonl"
)
WIPE_DATA = DATA.parent / "wipe-data"
LETTER_LOG = (
    ROWS / "issue25-letter-test.jsonl" if _SMOKE else ROOT / "docs" / "results" / "issue25-letter-test.jsonl"
)
DEV_LOG = ROWS / "issue24_test_dev.jsonl"
LETTER_DATA = DATA.parent / "letter-data"
TASK_DATA = {"wipe": WIPE_DATA, "letter": LETTER_DATA}
SEEDS = (100, 101, 102, 103, 104)
THEN = ("--candidates", "1", "--select-rounds", "1")  # train --model act's defaults of 2026-12-22
RECIPES = {
    "act": ["--model", "act"],
    "s2sm5": ["--model", "s2sm", "--autoregression", "5"],
    # the defaults since 2026-12-24 (two racing rounds; "act" and "s2sm5" rows before that ran one),
    # spelled out so a row says what it ran; and three training seeds a call (training seeds 200+)
    "act_r2": ["--model", "act", "--select-rounds", "2"],
    "s2sm5_r2": ["--model", "s2sm", "--autoregression", "5", "--select-rounds", "2"],
    "act_k3_r2": ["--model", "act", "--candidates", "3", "--select-rounds", "2"],
    # ACT's defaults since 2026-12-25 (three training seeds, two rounds), on fresh seeds 300+
    "act_default": ["--model", "act"],
    # S2SM N = 5 with the defaults since 2026-12-25 (noise 0.3 on the tau2 input; two racing rounds),
    # on fresh seeds 400+, and beside it the same call with the tau2 noise off (the former default)
    "s2sm5_tau2": ["--model", "s2sm", "--autoregression", "5"],
    "s2sm5_notau": ["--model", "s2sm", "--autoregression", "5", "--tau-noise", "0"],
    # S2SM N = 10 with the defaults since 2026-12-25 (tau2 noise, three training seeds raced a call),
    # fresh seeds 500, 503, ... (disjoint pools), and the same calls with one seed
    "s2sm10_default": ["--model", "s2sm", "--autoregression", "10"],
    "s2sm10_k1": ["--model", "s2sm", "--autoregression", "10", "--candidates", "1"],
    # S2SM N = 10 with the defaults since its ninth rule (five training seeds raced a call), fresh
    # seeds 600, 605, ..., 620 (disjoint pools)
    "s2sm10_k5": ["--model", "s2sm", "--autoregression", "10"],
    # issue 25: the wipe (its own demonstrations; a later --data wins over the first)
    "wipe_act": ["--model", "act", "--data", str(WIPE_DATA)],
    "wipe_s2sm5": ["--model", "s2sm", "--autoregression", "5", "--data", str(WIPE_DATA)],
    "wipe_sm2sm5": ["--model", "sm2sm", "--autoregression", "5", "--data", str(WIPE_DATA)],
    # ACT again on the demonstrations collect --task wipe makes since its demonstrator runs
    # compiled (2026-12-25; wipe_act's rows of 2026-12-22 trained on the numpy loop's), with
    # wipe_act's recipe of then spelled out (one training seed a call, one racing round)
    "wipe_act_compiled": ["--model", "act", *THEN, "--data", str(WIPE_DATA)],
    "wipe_s2m": ["--model", "s2m", "--data", str(WIPE_DATA)],
    # the letter (issue 25), with ACT's defaults since 2026-12-25 (three training seeds a call)
    "letter_act": ["--model", "act", "--data", str(LETTER_DATA)],
    # the same, joint 1 read relative to the episode's first yaw (2026-12-25: the defaults' strokes
    # were placed by the start point, slope -0.7 to -0.8; studies/issue25_letter_align.jsonl)
    "letter_act_relyaw": ["--model", "act", "--relative-yaw", "--data", str(LETTER_DATA)],
}


def task_of(recipe: str) -> str | None:
    head = recipe.split("_", 1)[0]
    return head if head in TASK_DATA else None


def log_of(recipe: str, protocol: str = "test") -> Path:
    if protocol == "dev":
        return DEV_LOG
    return {"wipe": WIPE_LOG, "letter": LETTER_LOG}.get(task_of(recipe) or "", LOG)


def _cli(*args: str) -> str:
    proc = subprocess.run([sys.executable, "-m", "bilateral_il.cli", *args], capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"bilateral-il {args[0]} failed: {proc.stderr[-1000:]}")
    return proc.stdout


def run(recipe: str, seed: int, extra: list[str], eval_seeds: int = 10, protocol: str = "test") -> dict:
    t0 = time.time()
    task = task_of(recipe)
    if task and not (TASK_DATA[task] / "meta" / "info.json").is_file():
        _cli("collect", "--task", task, "--out", str(TASK_DATA[task]), "--no-progress")
    out = OUT.parent / "test24" / f"{recipe}_s{seed}"
    train_argv = ["train", "--data", str(DATA), "--out", str(out), *RECIPES[recipe], "--seed", str(seed),
                  "--no-progress", "--overwrite", *extra]  # fmt: skip
    done = out.parent / f"{out.name}-train.json"  # a finished training (its output and time)
    if done.is_file() and json.loads(done.read_text())["argv"] == train_argv:
        train_out, train_s = json.loads(done.read_text())["stdout"], json.loads(done.read_text())["train_s"]
    else:
        t = time.perf_counter()
        train_out = _cli(*train_argv)
        train_s = time.perf_counter() - t
        done.write_text(json.dumps({"argv": train_argv, "stdout": train_out, "train_s": train_s}))
    t = time.perf_counter()
    evaluated = out.parent / f"{out.name}-eval-{protocol}"  # never inside the model it reads
    _cli("evaluate", "--model", str(out), "--protocol", protocol, "--seeds", str(eval_seeds),
         "--out", str(evaluated), "--no-diagnostics", "--overwrite",
         "--duration-s", f"{RUN_S:g}")  # fmt: skip
    eval_s = time.perf_counter() - t
    rows = json.loads((evaluated / "results.json").read_text())["rows"]
    per = {}
    for c in sorted({r["command"] for r in rows}):
        mine = [r for r in rows if r["command"] == c]
        k = sum(bool(r["success"]) for r in mine)
        heights = sorted({r["height_mm"] for r in mine}, reverse=True)
        per[c] = {
            "strict": k,
            "n": len(mine),
            "wilson95": [round(v, 3) for v in wilson_interval(k, len(mine))],
            "per_height": {
                f"{h:g}": sum(bool(r["success"]) for r in mine if r["height_mm"] == h) for h in heights
            },
            "loose": sum(bool(r["loose"]["success"]) for r in mine),
        }
    return {
        "recipe": recipe,
        "seed": seed,
        "protocol": protocol,
        "train_argv": train_argv,
        "train_summary": train_out.strip().splitlines()[-2:],
        "train_s": round(train_s, 1),
        "eval_s": round(eval_s, 1),
        protocol: per,
        "provenance": provenance(argv=sys.argv, started=t0),
    }


def table(log: Path = LOG, recipe: str | None = None) -> str:
    rows = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
    rows = [r for r in rows if recipe is None or r["recipe"] == recipe or log in (LOG, WIPE_LOG)]
    for r in rows:
        r["test"] = r[r.get("protocol", "test")]
    n_run = rows[0]["test"]["conv"]["n"] if rows else 0
    n_h = n_run // max(1, len(rows[0]["test"]["conv"]["per_height"])) if rows else 0
    heights = "/".join(rows[0]["test"]["conv"]["per_height"]) if rows else ""
    out = [f"| recipe | training seed | strict conv (of {n_run}) | strict fb (of {n_run}) | "
           f"fb per height {heights} (of {n_h}) | train (s) |", "|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        t = r["test"]
        fb = t.get("fb", {})
        heights = "/".join(str(v) for v in fb.get("per_height", {}).values()) or "—"
        out.append(f"| {r['recipe']} | {r['seed']} | {t['conv']['strict']} | {fb.get('strict', '—')} | "
                   f"{heights} | {r['train_s']:.0f} |")  # fmt: skip
    for recipe in dict.fromkeys(r["recipe"] for r in rows):
        mine = [r for r in rows if r["recipe"] == recipe]
        for c in ("conv", "fb"):
            if not all(c in r["test"] for r in mine):  # S2M runs conv only
                continue
            k, n = sum(r["test"][c]["strict"] for r in mine), sum(r["test"][c]["n"] for r in mine)
            lo, hi = wilson_interval(k, n)
            per = sorted(r["test"][c]["strict"] for r in mine)
            out.append(f"\n{recipe} {c}: pooled {k}/{n} ({100 * k / n:.0f} % "
                       f"[{100 * lo:.0f}–{100 * hi:.0f} %]); per training seed min / median / max "
                       f"{per[0]} / {per[len(per) // 2]} / {per[-1]} of {n // len(mine)}")  # fmt: skip
    return "\n".join(out)


def main() -> None:
    if sys.argv[1:2] == ["--table"]:
        rest = dict(a.split("=", 1) for a in sys.argv[2:] if "=" in a)
        names = [a for a in sys.argv[2:] if "=" not in a]
        log = log_of(names[0], rest.get("protocol", "test")) if names else LOG
        print(table(log, names[0] if names else None))
        return
    argv, extra = sys.argv[1:], []
    if "--" in argv:
        argv, extra = argv[: argv.index("--")], argv[argv.index("--") + 1 :]
    kv = dict(a.split("=", 1) for a in argv if "=" in a)
    protocol = kv.get("protocol", "test")
    if protocol not in ("dev", "test"):
        raise SystemExit(f"protocol must be dev or test, got {protocol!r}")
    done = set()
    for log in {LOG, WIPE_LOG, LETTER_LOG, DEV_LOG}:
        if log.exists():
            done |= {(r["recipe"], r["seed"], r.get("protocol", "test"))
                     for r in map(json.loads, log.read_text().splitlines()) if r}  # fmt: skip
    seeds = [int(x) for x in kv["seeds"].split(",")] if "seeds" in kv else list(SEEDS)
    for recipe in [a for a in argv if "=" not in a]:
        if recipe not in RECIPES:
            raise SystemExit(f"unknown recipe {recipe!r}; one of {', '.join(RECIPES)}")
        for seed in seeds:
            if (recipe, seed, protocol) in done:
                continue
            row = run(recipe, seed, extra, int(kv.get("eval_seeds", 10)), protocol)
            with open(log_of(recipe, protocol), "a") as f:
                f.write(json.dumps(row) + "\n")
            print(recipe, seed, {c: f"{d['strict']}/{d['n']}" for c, d in row[protocol].items()},
                  f"train {row['train_s']:.0f} s", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
