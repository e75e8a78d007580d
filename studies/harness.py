"""Issue 17 study harness: train a recipe, score it on the DEV protocol, diagnose the closed loop.

Dev protocol only (62/38/25 mm, seeds 5000+); never the test heights or test seeds.
Usage: python studies/harness.py NAME key=value ... [seeds=0,1,2] [runs=5]
Appends one JSON line per training seed to studies/results.jsonl.
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from bilateral_il.datasets import load_dataset
from bilateral_il.evaluation.protocols import PROTOCOLS
from bilateral_il.execution.outputs import run_metrics
from bilateral_il.execution.runner import RunSettings, run_autonomous
from bilateral_il.policies.policy import load_policy
from bilateral_il.task import HeightSchedule
from bilateral_il.training import TrainConfig, fit

ROOT = Path(__file__).resolve().parent.parent
#: Where the studies read the demonstrations, write checkpoints and append their rows;
#: ``BILATERAL_IL_STUDY_ROOT`` moves all three (the smoke test, tests/studies).
_SMOKE = os.environ.get("BILATERAL_IL_STUDY_ROOT")
DATA = Path(_SMOKE) / "data" if _SMOKE else ROOT / "runs" / "data"
OUT = Path(_SMOKE) / "study" if _SMOKE else ROOT / "runs" / "study"
ROWS = Path(_SMOKE) if _SMOKE else ROOT / "studies"
#: Duration of a scored run [s]: the protocols' 13 s; ``BILATERAL_IL_STUDY_RUN_S`` shortens
#: it for the smoke test only (no row of a shortened run is quoted anywhere).
RUN_S = float(os.environ.get("BILATERAL_IL_STUDY_RUN_S", "13.0"))


def dev_line(dev: dict) -> str:
    """``dev_score``'s result on one line: strict/n, median period and amplitude, per height."""
    return " | ".join(
        f"{c}: {d['strict']}/{d['n']} per {d['period'] or float('nan'):.2f} "
        f"amp {d['amp'] or float('nan'):.2f} {d['per_height']}"
        for c, d in dev.items()
    )


def rows_by(log: Path, key: str = "name") -> dict[str, list[dict]]:
    """A study's JSON rows grouped by ``row[key]``, in the order they first appear."""
    by: dict[str, list[dict]] = {}
    for line in log.read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            by.setdefault(r[key], []).append(r)
    return by


def named_study_args(table):
    """``NAME key=value ...``: the recipe's name, its other key=value pairs, the training seeds
    (``seeds=``, default 0,1,2), runs per dev height and command (``runs=``, 4) and the
    demonstrations (``data=``). ``--table`` prints ``table()`` and exits."""
    if sys.argv[1:] == ["--table"]:
        print(table())
        raise SystemExit(0)
    kv = dict(a.split("=", 1) for a in sys.argv[2:])
    seeds = [int(s) for s in kv.pop("seeds", "0,1,2").split(",")]
    return sys.argv[1], kv, seeds, int(kv.pop("runs", "4")), Path(kv.pop("data", str(DATA)))


def study_cli(table) -> dict[str, str] | None:
    """A study script's command line: ``--table`` prints ``table()`` and gives None, else the
    ``key=value`` arguments as a dict."""
    if sys.argv[1:] == ["--table"]:
        print(table())
        return None
    return dict(a.split("=", 1) for a in sys.argv[1:])


def config_and_fit(cfg_kw: dict, seed: int):
    """The study's training config for ``seed`` (ACT's or the LSTMs', by ``cfg_kw["model"]``)
    and the ``fit`` that trains it."""
    if cfg_kw["model"] == "act":
        from bilateral_il.training.act_trainer import ACTTrainConfig, fit_act

        return ACTTrainConfig(**{**cfg_kw, "progress": False, "seed": seed}), fit_act
    return TrainConfig(**{**cfg_kw, "progress": False, "seed": seed}), fit


def parse(v: str):
    for f in (int, float):
        try:
            return f(v)
        except ValueError:
            pass
    if v.startswith("["):
        return json.loads(v)
    return {"None": None, "True": True, "False": False}.get(v, v)


def dev_score(policy, runs: int = 5, commands=("conv", "fb"), latency_ms: int = 0) -> dict:
    proto = PROTOCOLS["dev"]
    envs = [(h, s) for h in proto.heights_mm for s in proto.seeds(runs)]
    out = {}
    for c in commands:
        kw = {"policy_latency_ms": latency_ms} if latency_ms else {}
        st = RunSettings(command=c, duration_s=RUN_S, **kw)
        res = run_autonomous(policy, [HeightSchedule.constant(h) for h, _ in envs], [s for _, s in envs], st)
        rows = [run_metrics(r, st.task, policy.references) for r in res]
        fid = [r.get("fidelity") or {} for r in rows]
        per = [f.get("theta1_period_ratio") for f in fid if f.get("theta1_period_ratio") is not None]
        amp = [f.get("theta1_amplitude_ratio") for f in fid if f.get("theta1_amplitude_ratio") is not None]
        # lag of the measured slave behind the model's own prediction for the same instant,
        # along the direction of motion (rad; > 0: the slave is behind what the model expected)
        lags = []
        for r in res:
            rec = r.record
            idx = np.arange(19, len(rec["prediction.slave"]), 20)
            sh = rec["prediction.slave"][idx, 0]
            sr = rec["observation.state"][idx, 0]
            w = rec["observation.state"][idx, 3]
            ok = np.isfinite(sh)
            if ok.sum() > 10:
                lags.append(float(np.mean((sh[ok] - sr[ok]) * np.sign(w[ok]))))
        out[c] = {
            "strict": int(sum(r["success"] for r in rows)),
            "loose": int(sum(r["loose"]["success"] for r in rows)),
            "n": len(rows),
            "period": float(np.median(per)) if per else None,
            "amp": float(np.median(amp)) if amp else None,
            "lag_rad": float(np.mean(lags)) if lags else None,
            "per_height": {
                f"{h:g}": int(sum(rows[i]["success"] for i, (hh, _) in enumerate(envs) if hh == h))
                for h in proto.heights_mm
            },
        }
    return out


def step_slopes(policy, episodes) -> dict:
    """Open-loop slope of the predicted 20 ms θ step on the true one (teacher forced)."""
    model = policy.model
    xs, ys_s, ys_m = [], [], []
    for ep in episodes:
        s = torch.as_tensor(np.asarray(ep.columns["observation.state"])[::20], dtype=torch.float32)[None]
        m = torch.as_tensor(np.asarray(ep.columns["action"])[::20], dtype=torch.float32)[None]
        with torch.no_grad():
            s_hat, m_hat, _ = model(s[:, :-1], m[:, :-1] if "m" in model.input_parts else None)
        th = s[0, :-1, :3].numpy()
        xs.append((s[0, 1:, :3].numpy() - th, m[0, 1:, :3].numpy() - th))
        ys_s.append(s_hat[0, :, :3].numpy() - th if s_hat is not None else None)
        ys_m.append(m_hat[0, :, :3].numpy() - th)
    out = {}
    tm = np.concatenate([x[1][:, 0] for x in xs])
    pm = np.concatenate([y[:, 0] for y in ys_m])
    out["m_theta1_rev"] = float(np.dot(pm, tm) / np.dot(pm, pm))  # true on predicted: 1 = calibrated
    # free-running displacement over K steps from every 10th step (the model's own rollout, Ŝ fed back)
    for K in (10, 25):
        num = den = 0.0
        for ep in episodes:
            s = torch.as_tensor(np.asarray(ep.columns["observation.state"])[::20], dtype=torch.float32)
            starts = list(range(0, len(s) - K - 1, 10))
            if model.kind != "s2sm":
                break
            x0 = s[starts][:, None]  # (B, 1, 9)
            h = None
            cur = x0
            with torch.no_grad():
                for k in range(K):
                    s_hat, m_hat, h = model(cur, None, state=h) if k else model(cur, None)
                    cur = s_hat
            pred = (cur[:, 0, 0] - x0[:, 0, 0]).numpy()
            true = (s[[i + K for i in starts], 0] - s[starts, 0]).numpy()
            num += float(np.dot(pred, true))
            den += float(np.dot(true, true))
        if den:
            out[f"free{K}_theta1"] = num / den
    for j in range(3):
        tm = np.concatenate([x[1][:, j] for x in xs])
        pm = np.concatenate([y[:, j] for y in ys_m])
        out[f"m_theta{j + 1}"] = float(np.dot(pm, tm) / np.dot(tm, tm))
        if ys_s[0] is not None:
            ts = np.concatenate([x[0][:, j] for x in xs])
            ps = np.concatenate([y[:, j] for y in ys_s])
            out[f"s_theta{j + 1}"] = float(np.dot(ps, ts) / np.dot(ts, ts))
    return out


def main() -> None:
    name = sys.argv[1]
    kv = dict(a.split("=", 1) for a in sys.argv[2:])
    seeds = [int(s) for s in kv.pop("seeds", "0").split(",")]
    runs = int(kv.pop("runs", "5"))
    lat = [int(x) for x in kv.pop("latency", "0").split(",")]
    reuse = kv.pop("reuse", "1") == "1"
    dag = {k[len("dagger_") :]: parse(kv.pop(k)) for k in list(kv) if k.startswith("dagger_")}
    cfg_kw = {k: parse(v) for k, v in kv.items()}
    ds = load_dataset(DATA.parent / kv.pop("data") if "data" in kv else DATA)
    cfg_kw = {k: parse(v) for k, v in kv.items()}
    torch.set_num_threads(1)
    for seed in seeds:
        out = OUT / f"{name}_s{seed}"
        t0 = time.perf_counter()
        cfg = TrainConfig(**{"model": "s2sm", "autoregression": 5, "progress": False, **cfg_kw, "seed": seed})
        ck = out / "checkpoint" / "config.json"
        if (
            reuse
            and ck.is_file()
            and json.loads(ck.read_text())["training"] == json.loads(json.dumps(asdict(cfg)))
        ):
            r = json.loads(ck.read_text())["results"]
            res = type("R", (), {"epochs": r["epochs"], "best_val_loss": r["best_val_loss"]})
            t_train = r["train_time_s"]
        else:
            if dag:
                from bilateral_il.teleop.dagger import DaggerConfig, train_dagger

                if "commands" in dag:
                    dag["commands"] = tuple(str(dag["commands"]).split("+"))
                res = train_dagger(cfg, ds.episodes, out, DaggerConfig(**dag), overwrite=True)
            else:
                res = fit(cfg, ds.episodes, out, overwrite=True)
            t_train = time.perf_counter() - t0
        pol = load_policy(out)
        val_ids = set(json.loads((out / "checkpoint" / "config.json").read_text())["dataset"]["val_episodes"])
        val = [e for e in ds.episodes if e.index in val_ids]
        row = {
            "name": name,
            "seed": seed,
            "cfg": cfg_kw,
            "dagger": dag,
            "train_s": round(t_train, 1),
            "epochs": res.epochs,
            "val": res.best_val_loss,
            "slopes": step_slopes(pol, val),
        }
        for L in lat:
            row[f"dev_lat{L}"] = dev_score(pol, runs, latency_ms=L)
        if cfg.snapshot_every:
            row["snapshots"] = {}
            for snap in sorted((out / "snapshots").glob("epoch_*")):
                sp = load_policy(snap)
                sp.checkpoint_config["references"] = pol.checkpoint_config.get("references")
                d = dev_score(sp, runs)
                row["snapshots"][snap.name] = {"slopes": step_slopes(sp, val), "dev": d}
                print(
                    snap.name,
                    {
                        k: round(v, 3)
                        for k, v in step_slopes(sp, val).items()
                        if k in ("m_theta1", "m_theta1_rev")
                    },
                    " | ".join(
                        f"{c}: {x['strict']}/{x['n']} per {x['period']} amp {x['amp']}" for c, x in d.items()
                    ),
                    flush=True,
                )
        with open(ROWS / "results.jsonl", "a") as f:
            f.write(json.dumps(row) + "\n")
        d0 = row[f"dev_lat{lat[0]}"]
        print(
            name,
            seed,
            f"train {t_train:.0f}s",
            "slopes",
            {k: round(v, 3) for k, v in row["slopes"].items()},
            " | ".join(
                f"{c}: {d['strict']}/{d['n']} per {d['period']:.2f} amp {d['amp']:.2f} "
                f"lag {d['lag_rad']:.4f} {d['per_height']}"
                for c, d in d0.items()
                if d["period"] is not None
            ),
            flush=True,
        )


if __name__ == "__main__":
    main()
