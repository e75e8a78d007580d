"""Issue 24, item 3: LeRobot's ACT as a fair peer of our ACT, tuned on the dev protocol.

Dev protocol only: dev heights 62/38/25 mm, dev run seeds 5000+ (``runs`` per height and
command), conv and fb; closed-loop selection (``selectby=dev``) on the selection seeds 5500+
(``experiments.selection``). Never the test heights or seeds. Our ACT's budget by default
(``LeRobotACTTrainConfig``: 60 epochs × 50 steps × 128). Run in ``.venv-lerobot-act`` with
``tests/policies/lerobot_act_standins`` on PYTHONPATH (docs/training.md, "LeRobot ACT").
Usage::

    python studies/issue24_lerobot_act.py --table    # the rows as the markdown table of docs/training.md
    python studies/issue24_lerobot_act.py NAME [key=value ...] [seeds=0,1,2] [runs=4]
        [selectby=dev snapshots=6 select_runs=2 rounds=1] [valname=NAME_VAL] [lastname=NAME_LAST]
        [exec=m0.1,chunk]

Every ``LeRobotACTTrainConfig`` field can be given as key=value. ``selectby=dev`` trains as
``train_selected`` does for our families (snapshots every ``epochs // snapshots`` epochs, the
val-best weights and the snapshots raced on the selection seeds); with ``valname=`` the
val-best checkpoint of that same training is scored too, before the race, as recipe
``NAME_VAL`` (the race only copies weights: it is the same training), and with
``lastname=`` its last snapshot (the last epoch's weights: what ``select="last"`` keeps, since
validation and snapshots draw no random numbers) as recipe ``NAME_LAST``. ``exec=`` also scores
each checkpoint with LeRobot's run-time chunk combination switched, on the same weights:
``mX`` = temporal ensembling with coefficient X, ``chunk`` = its action queue of the whole
chunk (``n_action_steps = chunk_size``), ``qN`` = a queue of N; rows ``NAME@mode``.

The rows of recipe ``asis`` ran before the defaults changed (commit fa80472 and earlier: the
defaults were then ``input_noise_std=0, select="last"``, recorded in each row's ``training``);
rerun them with those two given.

One JSON line per (recipe, execution, training seed) goes to
studies/issue24_lerobot_act.jsonl, with the provenance block (commit, dirty flag, command
line, machine, load, wall time).
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harness import OUT, ROWS, RUN_S, dev_line, dev_score, named_study_args, parse, rows_by  # noqa: E402

from bilateral_il.datasets import load_dataset  # noqa: E402
from bilateral_il.experiments.provenance import provenance  # noqa: E402
from bilateral_il.experiments.selection import Selection, train_selected  # noqa: E402
from bilateral_il.policies.policy import load_policy  # noqa: E402
from bilateral_il.training.lerobot_act import LeRobotACTTrainConfig, fit_lerobot_act  # noqa: E402
from bilateral_il.training.loop import SNAPSHOT_DIR  # noqa: E402

LOG = ROWS / "issue24_lerobot_act.jsonl"


def table(log: Path = LOG) -> str:
    """Per recipe (and run-time execution): strict successes per training seed, their spread, pooled."""
    by = rows_by(log)
    out = ["| recipe | settings | execution | training seeds | strict conv + fb per seed (of 2 × n) | "
           "fb per seed | min / median / max | pooled | train (s) |",
           "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, rs in by.items():
        per = [r["dev"]["conv"]["strict"] + r["dev"]["fb"]["strict"] for r in rs]
        fb = [r["dev"]["fb"]["strict"] for r in rs]
        n = sum(r["dev"]["conv"]["n"] + r["dev"]["fb"]["n"] for r in rs)
        sel = rs[0].get("selection")
        settings = {**rs[0]["cfg"], **({"race": "dev", **sel} if sel else {})}
        settings_s = ", ".join(f"{k}={v}" for k, v in settings.items()) or "defaults"
        srt = sorted(per)
        train_s = sorted(r["train_s"] for r in rs)
        out.append(
            f"| {name} | {settings_s} | {rs[0]['execution']} | {', '.join(str(r['seed']) for r in rs)} | "
            f"{', '.join(map(str, per))} (of {2 * rs[0]['dev']['fb']['n']}) | {', '.join(map(str, fb))} | "
            f"{srt[0]} / {srt[len(srt) // 2]} / {srt[-1]} | {sum(per)}/{n} ({100 * sum(per) / n:.0f} %) | "
            f"{train_s[0]:.0f}–{train_s[-1]:.0f} |"
        )
    return "\n".join(out)


def _execution(policy, mode: str) -> str:
    """Switch ``policy``'s run-time chunk combination to ``mode`` (see the module doc); its label."""
    k = int(policy.policy.config.chunk_size)
    if mode.startswith("m"):
        policy.set_execution(float(mode[1:]), 1)
        return f"ensemble m={float(mode[1:]):g}"
    n = k if mode == "chunk" else int(mode[1:])
    policy.set_execution(None, n)
    return f"queue n_action_steps={n}"


def _default_execution(cfg: LeRobotACTTrainConfig) -> str:
    if cfg.temporal_ensemble_coeff is not None:
        return f"ensemble m={cfg.temporal_ensemble_coeff:g}"
    return f"queue n_action_steps={cfg.chunk_size}"


def main() -> None:
    t_all = time.time()
    name, kv, seeds, runs, data = named_study_args(table)
    selectby = kv.pop("selectby", "none")
    valname = kv.pop("valname", None)
    lastname = kv.pop("lastname", None)
    modes = [m for m in kv.pop("exec", "").split(",") if m]
    sel_kw = {"snapshots": int(kv.pop("snapshots", 6)), "runs_per_height": int(kv.pop("select_runs", 2)),
              "rounds": int(kv.pop("rounds", 1))}  # fmt: skip
    cfg_kw = {k: parse(v) for k, v in kv.items()}
    torch.set_num_threads(1)
    ds = load_dataset(data)
    load0 = os.getloadavg()[0]

    def score(out: Path, rname: str, seed: int, cfg, t_train: float, extra: dict, cfg_over=None) -> None:
        for mode in [None, *modes]:
            pol = load_policy(out)
            label = _execution(pol, mode) if mode else _default_execution(cfg)
            t1 = time.perf_counter()
            dev = dev_score(pol, runs)
            meta = pol.meta
            row = {
                "name": rname if mode is None else f"{rname}@{mode}",
                "seed": seed,
                "cfg": {**cfg_kw, **(cfg_over or {})},
                "execution": label,
                "train_s": round(t_train, 1),
                "score_s": round(time.perf_counter() - t1, 1),
                "epochs": cfg.epochs,
                "best_epoch": meta["results"].get(
                    "selected_epoch", meta["results"].get("best_epoch", meta["results"].get("epochs"))
                ),
                "val": meta["results"]["val_loss"],
                "trivial_val": meta["results"]["trivial_val_loss"],
                "training": {**asdict(cfg), **(cfg_over or {})},
                **extra,
                "dev": dev,
                "provenance": {**provenance(argv=sys.argv, started=t_all), "load_average_start": load0},
            }
            with open(LOG, "a") as f:
                f.write(json.dumps(row) + "\n")
            head = f"train {t_train:.0f}s ep {row['best_epoch']}/{cfg.epochs}"
            print(row["name"], seed, head, dev_line(dev), flush=True)

    for seed in seeds:
        out = OUT.parent / "study24_lerobot_act" / f"{name}_s{seed}"
        cfg = LeRobotACTTrainConfig(**{**cfg_kw, "seed": seed})
        t0 = time.perf_counter()
        if selectby == "dev":
            sel = Selection(**sel_kw, duration_s=RUN_S)
            t_fit: list[float] = []

            def train_fn(c, o, t_fit=t_fit, seed=seed, t0=t0):
                res = fit_lerobot_act(c, ds.episodes, o)
                t_fit.append(time.perf_counter() - t0)
                if valname:  # the val-best weights of this very training, before the race
                    score(Path(o), valname, seed, c, t_fit[0], {"selection": None, "race": None})
                last = Path(o) / SNAPSHOT_DIR / f"epoch_{c.epochs:04d}"
                if lastname and last.is_dir():  # its last weights: what select="last" would keep
                    extra = {"selection": None, "race": None, "scored_from": f"{SNAPSHOT_DIR}/{last.name}"}
                    score(last, lastname, seed, c, t_fit[0], extra, cfg_over={"select": "last"})
                t_fit.append(time.perf_counter() - t0)
                return res

            train_selected(cfg, train_fn, out, sel)
            race_s = time.perf_counter() - t0 - t_fit[1]
            t_train = t_fit[0] + race_s  # training and the race, not the val-best row's scoring
            race = json.loads((out / "checkpoint" / "bilateral_il.json").read_text())["selection"]
            race = {"chosen": race["chosen"], "runs_scored": race["runs_scored"],
                    "candidates": [{k: c[k] for k in ("candidate", "strict_successes", "runs", "score")}
                                   for c in race["candidates"]]}  # fmt: skip
            score(
                out,
                name,
                seed,
                cfg,
                t_train,
                {"selection": sel_kw, "race": race, "fit_s": round(t_fit[0], 1), "race_s": round(race_s, 1)},
            )
        else:
            fit_lerobot_act(cfg, ds.episodes, out)
            score(out, name, seed, cfg, time.perf_counter() - t0, {"selection": None, "race": None})


if __name__ == "__main__":
    main()
