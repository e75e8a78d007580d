"""Issue 27, the last goal: our ACT trained by ``lerobot-train`` (policy ``bilateral_act``) and by our
``train``, on the same demonstrations with the same seed, scored on the dev protocol.

Same data (``bilateral-il collect`` with its defaults: 70/45/19 mm × 5 trials × 13 s), same
model and sizes (ACT's defaults), the same training seed, the same number of optimiser steps and batch
(3000 × 128), AdamW at 1e-3 with weight decay 1e-4 and a gradient clip of 1 in both. What
differs is each trainer's own loop, and it is named in the row: ours adds input noise (0.05),
a cosine schedule and keeps the lowest-validation-loss weights of a held-out episode per height
(``--select-by val``: no closed-loop selection, which LeRobot has not); LeRobot's keeps the last
step's weights at a constant rate and sees every episode. Both checkpoints then run
``bilateral-il evaluate --seeds SEEDS`` (dev protocol, conv and fb). One JSON row per training
seed is appended to docs/results/issue27-equivalence.jsonl. Usage (``make lerobot-act`` first)::

    python studies/issue27_equivalence.py [SEEDS] [STEPS] [TRAINING_SEED]   # the stored rows: 10 1000 0|1

``--fair`` (rows with ``"recipe": "fair"``): one recipe in both loops. Ours with the extra parts
off (``--select-by last --lr-final-ratio 1 --input-noise 0``: last step's weights, constant rate,
no input noise); LeRobot's given exactly our training episodes (``--dataset.episodes=[...]``, the
12 of 15 that our split of this seed trains on, read from our checkpoint), its initial weights
drawn from the same seed as ours (the plugin's ``init_weights``), the worktree's plugin and code
on its path. What still differs is named in each row (``"differences"``) and in docs/lerobot.md.
``--summary`` prints the fair rows per seed and pooled (the test written in docs/lerobot.md)::

    python studies/issue27_equivalence.py 10 1000 S --fair      # the stored fair rows: S = 0, 1, 2
    python studies/issue27_equivalence.py --summary

``--raced`` (rows with ``"recipe": "raced"``): the fair recipe in both loops, then `train`'s own
closed-loop race (two rounds of 2 selection runs per dev height and command, seeds 5500+) over
each loop's checkpoints at the same optimiser steps: ours the last step's weights and snapshots
every ``steps/50 // 6`` epochs, LeRobot's its checkpoints every ``50 * (steps/50 // 6)`` steps
(``--save_freq``) and its last. Each winner then runs the dev report as above.
``--summary --raced`` prints the raced rows and the same test::

    python studies/issue27_equivalence.py 10 1000 S --raced    # S = 0, 1, 2
    python studies/issue27_equivalence.py 10 1000 S --raced --ours-only   # our half again, fresh folder
    python studies/issue27_equivalence.py --summary --raced
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests" / "lerobot"))
from lerobot_helpers import VENV_BIN, lerobot_env  # noqa: E402

from bilateral_il.evaluation.stats import wilson_interval  # noqa: E402
from bilateral_il.experiments.provenance import provenance  # noqa: E402

WORK = ROOT / "runs" / "issue27"
OUT = ROOT / "docs" / "results" / "issue27-equivalence.jsonl"
#: Reruns of our half of a raced row (``--raced --ours-only``).
CHECK_OUT = ROOT / "docs" / "results" / "issue27-raced-ours-check.jsonl"


PLUGIN = ROOT / "lerobot_plugins" / "lerobot_policy_bilateral"
#: Our options that turn off what LeRobot's loop has not: the last step's weights, a constant
#: rate, no input noise (``--recipe fair``).
FAIR_OURS = ("--select-by", "last", "--lr-final-ratio", "1", "--input-noise", "0")
FAIR_DIFFERENCES = (
    "same: data (our 12 training episodes of 15), model and sizes, initial weights (init_weights from "
    "the seed), AdamW 1e-3 wd 1e-4, clip 1, constant lr, batch 128, steps, no input noise, last step's "
    "weights; still different: the order of the windows (our generator's torch.randint with "
    "replacement vs LeRobot's shuffled sampler, without replacement per epoch) and the dropout draws, "
    "LeRobot's extra windows whose chunk runs past an episode's end (padded, masked), normalisation "
    "from meta/stats.json of all 15 episodes at 1 kHz (ours: the 12 training episodes)"
)


def _run(cmd: list[str], env=None) -> float:
    t = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if r.returncode:
        raise SystemExit(f"{cmd[:3]} failed:\n{r.stdout[-1500:]}\n{r.stderr[-3000:]}")
    return time.perf_counter() - t


def _ours_env() -> dict[str, str]:
    """This checkout's code in the subprocess, whatever the caller's PYTHONPATH."""
    old = os.environ.get("PYTHONPATH")
    return dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT / "src"), *([old] if old else [])]))


def ours(*args: str) -> float:
    return _run([sys.executable, "-m", "bilateral_il.cli", *args], _ours_env())


def _lerobot_env(work: Path, plugin: bool) -> dict[str, str]:
    """LeRobot's environment; ``plugin``: this checkout's policy plugin before the installed
    (editable) one, which may point at another checkout."""
    env = lerobot_env(work)
    if plugin:
        env["PYTHONPATH"] = os.pathsep.join([str(PLUGIN), env["PYTHONPATH"]])
    return env


def _imported_from(env: dict[str, str]) -> dict[str, str]:
    """Where LeRobot's python imports our code and plugin from (recorded in the row)."""
    code = (
        "import bilateral_il, lerobot_policy_bilateral as p\nprint(bilateral_il.__file__)\nprint(p.__file__)"
    )
    r = subprocess.run([str(VENV_BIN / "python"), "-c", code], capture_output=True, text=True, env=env)
    if r.returncode:
        raise SystemExit(f"LeRobot's python cannot import our plugin:\n{r.stderr[-2000:]}")
    a, b = r.stdout.split()[-2:]
    for f in (a, b):
        if not Path(f).resolve().is_relative_to(ROOT.resolve()):
            raise SystemExit(f"LeRobot's python imports {f}, not this checkout's ({ROOT})")
    return {"bilateral_il": a, "lerobot_policy_bilateral": b}


def _train_episodes(run: Path) -> list[int]:
    """The episodes our training of ``run`` trained on (its checkpoint's config)."""
    cfg = json.loads((run / "checkpoint" / "config.json").read_text())
    return [int(i) for i in cfg["dataset"]["train_episodes"]]


def tally(eval_dir: Path) -> dict:
    rows = json.loads((eval_dir / "results.json").read_text())["rows"]
    out = {}
    for command in ("conv", "fb"):
        mine = [r for r in rows if r["command"] == command]
        k = sum(bool(r["success"]) for r in mine)
        lo, hi = wilson_interval(k, len(mine))
        out[command] = {"strict": k, "runs": len(mine), "interval_95": [round(lo, 3), round(hi, 3)],
                        "loose": sum(bool(r["loose"]["success"]) for r in mine)}  # fmt: skip
    return out


def lerobot_train_cmd(data: Path, out: Path, steps: int, save_freq: int, seed: int,
                      episodes: list[int] | None) -> list[str]:  # fmt: skip
    """``lerobot-train`` of the plugin's ACT on our dataset (``episodes``: only those, the fair recipe)."""
    cmd = [str(VENV_BIN / "lerobot-train"), "--policy.type=bilateral_act",
           f"--policy.references_from={data}", "--policy.device=cpu",
           "--policy.push_to_hub=false", "--dataset.repo_id=local/data",
           f"--dataset.root={data}", f"--output_dir={out}", f"--steps={steps}",
           "--batch_size=128", f"--save_freq={save_freq}", "--log_freq=500",
           "--eval_freq=0", "--wandb.enable=false", "--num_workers=0",
           f"--seed={seed}"]  # fmt: skip
    if episodes is not None:
        cmd.append("--dataset.episodes=[" + ",".join(map(str, episodes)) + "]")
    return cmd


def dev_report(work: Path, name: str, model: Path, seeds: int) -> tuple[dict, str, float]:
    """``bilateral-il evaluate --protocol dev`` of ``model`` into ``work/eval-NAME``: the tally, the
    command as one line, its wall time."""
    ev = work / f"eval-{name}"
    cmd = ["evaluate", "--model", str(model), "--protocol", "dev", "--seeds", str(seeds),
           "--no-diagnostics", "--out", str(ev), "--overwrite", "--no-progress"]  # fmt: skip
    wall = ours(*cmd)
    return tally(ev), "bilateral-il " + _rel(cmd), wall


def _rel(args: list[str]) -> str:
    """A command as one line, paths relative to the checkout."""
    return " ".join(a.replace(str(ROOT) + "/", "") for a in args)


def main(seeds: int = 10, steps: int = 3000, seed: int = 0, fair: bool = False) -> dict:
    started = time.time()
    WORK.mkdir(parents=True, exist_ok=True)
    data = WORK / "data"
    if not data.is_dir():
        ours("collect", "--out", str(data), "--no-progress")
    work = WORK / f"fair-seed{seed}" if fair else WORK
    work.mkdir(parents=True, exist_ok=True)
    times = {}
    run_dir = work / "ours-act"
    ours_cmd = ["train", "--data", str(data), "--model", "act",
                *(FAIR_OURS if fair else ("--select-by", "val")),
                "--seed", str(seed), "--epochs", str(steps // 50),
                "--out", str(run_dir), "--overwrite", "--no-progress"]  # fmt: skip
    times["ours_train_s"] = ours(*ours_cmd)
    lt = work / "lerobot-act"
    if lt.exists():
        import shutil

        shutil.rmtree(lt)
    env = _lerobot_env(work, plugin=fair)
    imported = _imported_from(env) if fair else None
    episodes = _train_episodes(run_dir) if fair else None
    lerobot_cmd = lerobot_train_cmd(data, lt, steps, steps, seed, episodes)
    times["lerobot_train_s"] = _run(lerobot_cmd, env)
    result = {}
    eval_cmds = {}
    for name, model in (
        ("ours", run_dir),
        ("lerobot", lt / "checkpoints" / "last" / "pretrained_model"),
    ):
        result[name], eval_cmds[name], times[f"evaluate_{name}_s"] = dev_report(work, name, model, seeds)
    overlap = {c: not (result["ours"][c]["interval_95"][1] < result["lerobot"][c]["interval_95"][0]
                       or result["lerobot"][c]["interval_95"][1] < result["ours"][c]["interval_95"][0])
               for c in ("conv", "fb")}  # fmt: skip
    evaluate = f"bilateral-il evaluate --protocol dev --seeds {seeds}"
    if fair:
        what = (f"ACT (defaults), seed {seed}, {steps} steps x 128, one recipe: bilateral-il train "
                f"{' '.join(FAIR_OURS)} vs lerobot-train --policy.type=bilateral_act "
                f"--dataset.episodes=<our training episodes>; {evaluate}")  # fmt: skip
    else:
        what = (f"ACT (defaults), seed {seed}, {steps} steps x 128: bilateral-il train --select-by val vs "
                f"lerobot-train --policy.type=bilateral_act; {evaluate}")  # fmt: skip
    row = {
        "seed": seed,
        **({"recipe": "fair"} if fair else {}),
        "what": what,
        "strict_dev": result,
        "intervals_overlap": overlap,
        "times_s": {k: round(v, 1) for k, v in times.items()},
        "differences": FAIR_DIFFERENCES if fair else "ours: input noise 0.05, cosine lr to 5 %, "
        "lowest-validation-loss weights (1 held-out episode per height); LeRobot's loop: constant lr, "
        "last step's weights, all 15 episodes",
        "commands": {"ours_train": "bilateral-il " + _rel(ours_cmd), "lerobot_train": _rel(lerobot_cmd),
                     **{f"evaluate_{k}": v for k, v in eval_cmds.items()}},
        **({"train_episodes": episodes, "imported_from": {k: _rel([v]) for k, v in imported.items()}}
           if fair else {}),
        "provenance": provenance(["python", "studies/issue27_equivalence.py", *sys.argv[1:]], started),
    }  # fmt: skip
    with OUT.open("a") as f:  # one row per training seed
        f.write(json.dumps(row) + "\n")
    return row


def race_schedule(steps: int) -> tuple[int, int]:
    """(epochs, snapshot_every) of our run for ``steps`` optimiser steps: an ACT epoch is 50 steps
    of 128 windows, and the 6 snapshots of `train`'s race; LeRobot saves every ``50 * every``."""
    epochs = steps // 50
    return epochs, max(1, epochs // 6)


def candidate_steps(steps: int) -> dict[str, list[int]]:
    """The optimiser steps of each loop's raced candidates: ours the snapshots (every
    ``snapshot_every`` epochs) and the last step's weights; LeRobot's its checkpoints every
    ``--save_freq`` steps and at the last step (``step % save_freq == 0 or step == steps``)."""
    epochs, every = race_schedule(steps)
    ours = sorted({50 * e for e in range(1, epochs + 1) if e % every == 0} | {steps})
    lerobot = sorted({s for s in range(1, steps + 1) if s % (50 * every) == 0 or s == steps})
    return {"ours": ours, "lerobot": lerobot}


def raced(seeds: int = 10, steps: int = 1000, seed: int = 0, ours_only: bool = False) -> dict:
    """The fair recipe in both loops, each loop's checkpoints raced by `train`'s own selection.

    ``ours_only``: our side alone, in a fresh folder, its row to :data:`CHECK_OUT` (a rerun of a
    stored row's own half: the same winner and dev report, or not)."""
    import torch

    from bilateral_il.experiments.selection import Selection, race, select_among
    from bilateral_il.policies.policy import load_policy
    from bilateral_il.training.act_trainer import ACTTrainConfig, train_any

    started = time.time()
    torch.set_num_threads(1)
    data = WORK / "data"
    if not data.is_dir():
        ours("collect", "--out", str(data), "--no-progress")
    work = WORK / (f"raced-ours-check-seed{seed}" if ours_only else f"raced-seed{seed}")
    if ours_only and work.exists():
        import shutil

        shutil.rmtree(work)
    work.mkdir(parents=True, exist_ok=True)
    epochs, every = race_schedule(steps)
    times = {}
    run_dir = work / "ours-act"
    # = `train --model act --select-by last --lr-final-ratio 1 --input-noise 0 --epochs E --seed S`,
    # plus the snapshots the race needs
    cfg = ACTTrainConfig(epochs=epochs, seed=seed, select="last", lr_final_ratio=1.0, input_noise_std=0.0,
                         snapshot_every=every, progress=False, device="cpu")  # fmt: skip
    t = time.perf_counter()
    train_any(cfg, str(data), run_dir, overwrite=True)
    times["ours_train_s"] = time.perf_counter() - t
    selection = Selection.for_task("arcs", snapshots=6, runs_per_height=2, rounds=2)  # train's default race
    t = time.perf_counter()
    ours_race = select_among([run_dir], run_dir, selection)
    times["ours_race_s"] = time.perf_counter() - t
    if ours_only:
        tallied, _, times["evaluate_ours_s"] = dev_report(work, "ours", run_dir, seeds)
        row = {
            "seed": seed,
            "recipe": "raced",
            "side": "ours",
            "strict_dev": {"ours": tallied},
            "chosen": {"ours": ours_race["chosen"]},
            "race": {"ours": ours_race["candidates"]},
            "times_s": {k: round(v, 1) for k, v in times.items()},
            "provenance": provenance(["python", "studies/issue27_equivalence.py", *sys.argv[1:]], started),
        }
        with CHECK_OUT.open("a") as f:
            f.write(json.dumps(row) + "\n")
        return row
    lt = work / "lerobot-act"
    if lt.exists():
        import shutil

        shutil.rmtree(lt)
    env = _lerobot_env(work, plugin=True)
    imported = _imported_from(env)
    episodes = _train_episodes(run_dir)
    lerobot_cmd = lerobot_train_cmd(data, lt, steps, 50 * every, seed, episodes)
    times["lerobot_train_s"] = _run(lerobot_cmd, env)
    ckpts = sorted(p for p in (lt / "checkpoints").iterdir() if p.name.isdigit())
    cands = [(f"step_{int(p.name)}", load_policy(p / "pretrained_model")) for p in ckpts]
    t = time.perf_counter()
    best, lerobot_records = race(cands, selection, cands[-1][1].references)
    times["lerobot_race_s"] = time.perf_counter() - t
    winners = {"ours": run_dir, "lerobot": ckpts[best] / "pretrained_model"}
    result, eval_cmds = {}, {}
    for name, model in winners.items():
        result[name], eval_cmds[name], times[f"evaluate_{name}_s"] = dev_report(work, name, model, seeds)
    row = {
        "seed": seed,
        "recipe": "raced",
        "what": (f"ACT (defaults), seed {seed}, {steps} steps x 128, the fair recipe in both loops, then "
                 f"train's race (2 rounds x 2 runs per dev height and command) over each loop's checkpoints "
                 f"at steps {', '.join(str(50 * every * k) for k in range(1, 7))} and {steps}; "
                 f"bilateral-il evaluate --protocol dev --seeds {seeds} of each winner"),
        "strict_dev": result,
        "chosen": {"ours": ours_race["chosen"], "lerobot": cands[best][0]},
        "race": {"ours": ours_race["candidates"], "lerobot": lerobot_records},
        "times_s": {k: round(v, 1) for k, v in times.items()},
        "differences": FAIR_DIFFERENCES.replace("last step's weights", "train's race over the checkpoints"),
        "commands": {"ours_train": (f"train_any(ACTTrainConfig(epochs={epochs}, seed={seed}, select='last', "
                                    f"lr_final_ratio=1, input_noise_std=0, snapshot_every={every})): "
                                    f"bilateral-il train --model act {' '.join(FAIR_OURS)} --epochs "
                                    f"{epochs} --seed {seed} with snapshots"),
                     "lerobot_train": _rel(lerobot_cmd),
                     **{f"evaluate_{k}": v for k, v in eval_cmds.items()}},
        "train_episodes": episodes,
        "imported_from": {k: _rel([v]) for k, v in imported.items()},
        "provenance": provenance(["python", "studies/issue27_equivalence.py", *sys.argv[1:]], started),
    }  # fmt: skip
    with OUT.open("a") as f:
        f.write(json.dumps(row) + "\n")
    return row


def two_proportion_p(k1: int, n1: int, k2: int, n2: int) -> float:
    """Two-sided p of Fisher's exact test for k1/n1 against k2/n2 (the hypergeometric tails)."""
    from math import comb

    k, n = k1 + k2, n1 + n2

    def pmf(a: int) -> float:
        return comb(n1, a) * comb(n2, k - a) / comb(n, k)

    p0 = pmf(k1)
    lo, hi = max(0, k - n2), min(k, n1)
    return min(1.0, sum(pmf(a) for a in range(lo, hi + 1) if pmf(a) <= p0 * (1 + 1e-9)))


def summary(rows: list[dict], recipe: str = "fair") -> dict:
    """The ``recipe`` rows (latest per seed) per seed and pooled; the test of docs/lerobot.md: per
    command, each trainer's pooled strict rate inside the other's pooled 95 % Wilson interval."""
    latest = {}
    for r in rows:
        if r.get("recipe") == recipe:
            latest[r["seed"]] = r
    out = {"seeds": sorted(latest), "per_seed": {}, "pooled": {}, "met": {}}
    for s in sorted(latest):
        d = latest[s]["strict_dev"]
        out["per_seed"][s] = {c: {t: f"{d[t][c]['strict']}/{d[t][c]['runs']}" for t in ("ours", "lerobot")}
                              for c in ("conv", "fb")}  # fmt: skip
    for c in ("conv", "fb"):
        pooled = {}
        for t in ("ours", "lerobot"):
            k = sum(latest[s]["strict_dev"][t][c]["strict"] for s in latest)
            n = sum(latest[s]["strict_dev"][t][c]["runs"] for s in latest)
            loose = sum(latest[s]["strict_dev"][t][c]["loose"] for s in latest)
            lo, hi = wilson_interval(k, n) if n else (0.0, 1.0)
            pooled[t] = {"strict": k, "runs": n, "rate": round(k / n, 3) if n else None,
                         "interval_95": [round(lo, 3), round(hi, 3)], "loose": loose}  # fmt: skip
        a, b = pooled["ours"], pooled["lerobot"]
        ra, rb = a["strict"] / max(1, a["runs"]), b["strict"] / max(1, b["runs"])
        inside = (
            b["interval_95"][0] <= ra <= b["interval_95"][1]
            and a["interval_95"][0] <= rb <= a["interval_95"][1]
        )
        pooled["fisher_p"] = round(two_proportion_p(a["strict"], a["runs"], b["strict"], b["runs"]), 4)
        out["pooled"][c] = pooled
        out["met"][c] = inside
    out["goal_met"] = bool(latest) and all(out["met"].values())
    both = ("conv", "fb")
    out["seed_level"] = seed_level({s: {t: sum(latest[s]["strict_dev"][t][c]["strict"] for c in both)
                                        for t in ("ours", "lerobot")} for s in latest})  # fmt: skip
    return out


def seed_level(totals: dict[int, dict[str, int]]) -> dict:
    """Beside the test, not deciding: the training seeds as the independent draws. Per seed, conv +
    fb strict of each trainer; how often each is ahead; the exact permutation test of the two sets of
    seed totals (one-sided: LeRobot's sum this high or higher when the labels are exchangeable, and
    two-sided as twice the smaller tail, at most 1)."""
    from itertools import combinations

    ours = [totals[s]["ours"] for s in sorted(totals)]
    ler = [totals[s]["lerobot"] for s in sorted(totals)]
    both, k = ours + ler, len(ler)
    sums = [sum(both[i] for i in c) for c in combinations(range(len(both)), k)] if k else []
    upper = sum(x >= sum(ler) for x in sums) / len(sums) if sums else 1.0
    lower = sum(x <= sum(ler) for x in sums) / len(sums) if sums else 1.0
    return {"pairs_lerobot_ours": [[a, b] for a, b in zip(ler, ours, strict=True)],
            "lerobot_ahead": sum(a > b for a, b in zip(ler, ours, strict=True)),
            "ours_ahead": sum(b > a for a, b in zip(ler, ours, strict=True)),
            "permutation_p_lerobot_higher": round(upper, 4),
            "permutation_p_two_sided": round(min(1.0, 2 * min(upper, lower)), 4)}  # fmt: skip


if __name__ == "__main__":
    a = [x for x in sys.argv[1:] if not x.startswith("--")]
    if "--summary" in sys.argv[1:]:
        rows = [json.loads(x) for x in OUT.read_text().splitlines() if x.strip()]
        print(json.dumps(summary(rows, "raced" if "--raced" in sys.argv[1:] else "fair"), indent=1))
        raise SystemExit(0)
    if "--raced" in sys.argv[1:]:
        row = raced(int(a[0]) if a else 10, int(a[1]) if len(a) > 1 else 1000, int(a[2]) if len(a) > 2 else 0,
                    ours_only="--ours-only" in sys.argv[1:])  # fmt: skip
        print(json.dumps({k: row[k] for k in ("seed", "strict_dev", "chosen", "times_s")}, indent=1))
        raise SystemExit(0)
    print(
        json.dumps(
            main(
                int(a[0]) if a else 10,
                int(a[1]) if len(a) > 1 else 3000,
                int(a[2]) if len(a) > 2 else 0,
                fair="--fair" in sys.argv[1:],
            ),
            indent=1,
        )
    )
