"""Every study script a doc quotes still runs (issue 24): a smoke test in tiny settings.

``BILATERAL_IL_STUDY_ROOT`` moves the studies' demonstrations, checkpoints and rows into a
temporary folder, so the stored rows under studies/ are never touched. Each script trains or
loads a 2-epoch model on three short demonstrations and scores it on the dev protocol; its row
must carry the fields the docs quote (strict successes out of the runs it made).

The scripts run in this process (``runpy``, as ``python studies/x.py`` would, with
``sys.argv``, the environment and the working directory set for each, and the study modules
forgotten before and after, so that ``harness`` rereads ``BILATERAL_IL_STUDY_ROOT``): an
interpreter start (torch, mujoco) per script was most of this test's time.
``issue24_test.py`` still runs ``bilateral-il`` in subprocesses of its own.
"""

from __future__ import annotations

import hashlib
import json
import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
STUDIES = ROOT / "studies"
TINY = ["epochs=2", "hidden_size=4", "seeds=0"]


def _digest() -> str:
    h = hashlib.sha256()
    for p in sorted([*STUDIES.glob("*.jsonl"), *(ROOT / "docs" / "results").glob("*.jsonl")]):
        h.update(p.name.encode() + p.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def study_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("studyroot")
    subprocess.run(
        [sys.executable, "-m", "bilateral_il.cli", "collect", "--out", str(root / "data"), "--no-progress",
         "--heights-mm", "19", "45", "70", "--trials-per-height", "2", "--duration-s", "6"],
        check=True, capture_output=True,
    )  # fmt: skip
    return root


def _forget_study_modules() -> None:
    """Drop the scripts' modules (harness reads BILATERAL_IL_STUDY_ROOT when imported)."""
    for p in STUDIES.glob("*.py"):
        sys.modules.pop(p.stem, None)


@pytest.fixture
def run_study(study_root, monkeypatch, capsys):
    """``run_study(script, *args) -> stdout``: ``python script *args`` in the repository root,
    in this process, with the studies' root moved to ``study_root``."""

    def run(*args: str) -> str:
        with monkeypatch.context() as m:
            m.setenv("BILATERAL_IL_STUDY_ROOT", str(study_root))
            m.setenv("BILATERAL_IL_STUDY_RUN_S", "4")
            m.chdir(ROOT)
            m.setattr(sys, "argv", list(args))
            m.setattr(sys, "path", list(sys.path))  # the scripts put studies/ on it
            _forget_study_modules()
            capsys.readouterr()
            try:
                runpy.run_path(str(ROOT / args[0]), run_name="__main__")
            except SystemExit as exc:
                assert exc.code in (None, 0), f"{args}: exit {exc.code}\n{capsys.readouterr().err[-2000:]}"
            finally:
                _forget_study_modules()
            return capsys.readouterr().out

    return run


def _rows(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_the_quoted_study_scripts_run_in_tiny_settings(study_root, run_study) -> None:
    before = _digest()
    run_study("studies/harness.py", "smoke", *TINY, "runs=1")
    (row,) = _rows(study_root / "results.jsonl")
    assert row["name"] == "smoke" and row["epochs"] == 2
    assert (study_root / "study" / "smoke_s0" / "checkpoint" / "model.safetensors").is_file()

    run_study("studies/issue24.py", "smoke", *TINY, "runs=1", "ema_decay=0.9")
    run_study("studies/issue24.py", "smokesel", *TINY, "runs=1", "selectby=dev", "snapshots=2",
         "select_runs=1", "rounds=2")  # fmt: skip
    rows = _rows(study_root / "issue24.jsonl")
    assert [r["name"] for r in rows] == ["smoke", "smokesel"]
    for r in rows:
        for command in ("conv", "fb"):
            d = r["dev"][command]
            assert d["n"] == 3 and 0 <= d["strict"] <= d["loose"] <= d["n"]
        assert {"commit", "dirty", "command", "machine"} <= set(r["provenance"])
    assert rows[1]["selection"] == {"candidates": 1, "rounds": 2, "snapshots": 2, "runs_per_height": 1}

    run_study("studies/issue24_s2sm_failures.py", str(study_root / "study" / "smoke_s0"))
    (fails,) = _rows(study_root / "issue24_s2sm_failures.jsonl")
    for command in ("conv", "fb"):
        d = fails["dev"][command]
        assert d["runs"] == 12 and 0 <= d["pressure"] <= d["runs"] - d["strict"]
        assert sum(d["pressure_per_height"].values()) == d["pressure"]

    run_study("studies/issue24_force_gain.py", str(study_root / "study" / "smoke_s0"))
    (gain,) = _rows(study_root / "issue24_force_gain.jsonl")
    assert gain["steps_in_contact"] > 0 and gain["held_starts"] > 0
    assert gain["g_q10"] <= gain["g_median"] <= gain["g_q90"] and np.isfinite(gain["g_held_median"])

    run_study("studies/snapsel.py", "snap", *TINY, "snapshot_every=1")
    (snap,) = _rows(study_root / "snapsel.jsonl")
    assert snap["chosen"] in {r[0] for r in snap["rows"]} and len(snap["rows"]) == 3  # val + 2 snapshots

    out = run_study("studies/blend.py", "0,1", "smoke_s0")
    assert out.count("alpha") == 2
    out = run_study("studies/latency.py", "0,2", "smoke_s0")
    assert "smoke_s0" in out
    out = run_study("studies/tauscale.py", "smoke_s0", "1.0")
    assert out.strip()
    out = run_study("studies/gain.py", "smoke_s0")
    assert "demos: realised/lead" in out
    run_study("studies/issue24_test.py", "s2sm5", "seeds=7", "eval_seeds=1", "--", "--epochs", "2",
         "--hidden-size", "4", "--select-by", "val")  # fmt: skip
    (test_row,) = _rows(study_root / "issue24-test.jsonl")
    assert test_row["test"]["fb"]["n"] == 5 and 0 <= test_row["test"]["fb"]["strict"] <= 5  # 5 test heights
    assert "s2sm5 fb: pooled" in run_study("studies/issue24_test.py", "--table")
    assert "| smokesel |" in run_study("studies/issue24.py", "--table")
    # ACT's run-time chunk combination on one checkpoint (a 1-epoch ACT here)
    run_study("studies/issue24_ensemble.py", "seeds=0", "runs=1", "coeffs=0.01,0.1", "chunk=1", "epochs=1")
    ens = _rows(study_root / "issue24_ensemble.jsonl")
    assert [r["combination"] for r in ens] == ["ensemble m=0.01, epochs=1", "ensemble m=0.1, epochs=1",
                                               "chunk, epochs=1"]  # fmt: skip
    assert all(r["dev"][c]["n"] == 3 for r in ens for c in ("conv", "fb"))  # 3 dev heights x 1 seed
    assert "| chunk, epochs=1 |" in run_study("studies/issue24_ensemble.py", "--table")
    # an ensemble of two ACT training seeds, averaged at run time (the second seed trained here)
    run_study("studies/issue24_ensemble.py", "seeds=1", "runs=1", "coeffs=0.01", "epochs=1")
    run_study("studies/issue24_seed_ensemble.py", "seeds=0,1", "k=1,2", "runs=1", "epochs=1")
    seed_ens = _rows(study_root / "issue24_seed_ensemble.jsonl")
    assert [r["members"] for r in seed_ens] == [[0], [1], [0, 1]]
    assert all(0 <= r["dev"][c]["strict"] <= r["dev"][c]["n"] == 3 for r in seed_ens for c in ("conv", "fb"))
    assert "| 1 | 2 | 1 |" in run_study("studies/issue24_seed_ensemble.py", "--table")
    # ACT teacher forced on the validation demonstrations (the 1-epoch checkpoint above)
    run_study("studies/issue24_openloop.py", str(study_root / "study24" / "act_ep1_s0"))
    (ol,) = _rows(study_root / "issue24_openloop.jsonl")
    assert ol["checkpoint"] == "act_ep1_s0" and len(ol["episodes"]) == 3  # one per training height
    assert all(e["amplitude_ratio"] > 0 for e in ol["episodes"])
    # where the pen runs in closed loop (the same checkpoint, 3 dev heights x 1 seed x conv, fb)
    run_study("studies/issue24_posture.py", "runs=1", str(study_root / "study24" / "act_ep1_s0"))
    (po,) = _rows(study_root / "issue24_posture.jsonl")
    assert len(po["runs"]) == 6 and {e["command"] for e in po["runs"]} == {"conv", "fb"}
    for e in po["runs"]:  # the pen stays within reach of the desk's arc (x in mm, A at 152.9)
        assert 50 < e["x_mm"] < 300 and abs(e["x_offset_mm"] - (e["x_mm"] - 152.85)) < 0.1
        assert e["closest_a_mm"] >= 0 and isinstance(e["failed"], list)
    assert set(po["demonstrations_x_mm"]) == {"19", "45", "70"}
    assert all(abs(lag) <= 200 for lags in po["demonstrations_slave_lag_ms"].values() for lag in lags)
    assert all(abs(e["slave_lag_ms"]) <= 200 and e["command_theta1_amp_rad"] >= 0 for e in po["runs"])
    assert "| act_ep1_s0 | 62 mm |" in run_study("studies/issue24_posture.py", "--table")
    sys.path.insert(0, str(STUDIES))
    try:
        from issue24_posture import lag_ms
    finally:
        sys.path.remove(str(STUDIES))
        _forget_study_modules()
    x = np.sin(2 * np.pi * np.arange(8000) / 2300.0)  # a 2.3 s swing at 1 kHz
    assert lag_ms(x[50:], x[38:-12]) == 12 and lag_ms(x, x) == 0  # a delayed copy, found at its delay
    # every race candidate on the selection and dev runs, and the rules replayed on them
    run_study("studies/issue24_margin.py", "smoke", "epochs=2", "seeds=0", "runs=1", "select_runs=2",
              "snapshots=2")  # fmt: skip
    cands = _rows(study_root / "issue24_margin.jsonl")
    assert [c["candidate"] for c in cands] == ["val", "epoch_0001", "epoch_0002"]
    assert all(len(c["select"]) == 12 and len(c["dev"]) == 6 for c in cands)  # 3 heights x seeds x 2
    out = run_study("studies/issue24_margin.py", "--compare")
    assert "| train today: 1 round of 12 runs |" in out and "| oracle (best dev report) |" in out
    # the same candidates, retrained, at the ends of the dev range (66, 22 mm), joined to those rows
    run_study("studies/issue24_ends.py", "smoke", "epochs=2", "seeds=0", "runs=1", "select_runs=2",
              "snapshots=2")  # fmt: skip
    ends = _rows(study_root / "issue24_ends.jsonl")
    assert [c["candidate"] for c in ends] == ["val", "epoch_0001", "epoch_0002"]
    assert all(len(c["select"]) == 8 and len(c["dev"]) == 4 for c in ends)  # 2 heights x seeds x 2
    assert all(c["same_weights_as_margin_study"] is True for c in ends)  # a training is deterministic
    out = run_study("studies/issue24_ends.py", "--compare", "smoke")
    assert "| train today: 62/38/25 mm" in out and "| oracle (best on all five) |" in out
    # the same candidates with fb's hold leading by the LPF's delay: conv is unchanged, run for run
    run_study("studies/issue24_lead_margin.py", "smokelead", "epochs=2", "seeds=0", "runs=1",
              "select_runs=2", "snapshots=2")  # fmt: skip
    from bilateral_il.execution.runner import RunSettings
    from bilateral_il.tasks import get_task

    assert RunSettings.for_task(get_task("arcs"), command="fb").lpf_lead is False  # the study restored it
    lead = _rows(study_root / "issue24_margin.jsonl")[3:]
    assert [c["name"] for c in lead] == ["smokelead"] * 3
    lead_script = "studies/issue24_lead_margin.py"
    assert "conv runs equal in 6 of 6" in run_study(lead_script, "--check", "smokelead", "smoke")
    assert "| with the lead (smokelead) |" in run_study(lead_script, "--compare", "smokelead", "smoke")
    # fb with its correction on some channels only, and fb's correction fitted (the harness's model)
    ckpt = str(study_root / "study" / "smoke_s0")
    run_study("studies/issue24_fb_channels.py", ckpt, "runs=1", "heights=38", "engine=python",
              "variants=conv,fb,fb_lead,fb_tau,fb_lpf")  # fmt: skip
    (ch,) = _rows(study_root / "issue24_fb_channels.jsonl")
    assert [r["variant"] for r in ch["runs"]] == ["conv", "fb", "fb_lead", "fb_tau", "fb_lpf"]
    assert "fb_lead" in run_study("studies/issue24_fb_channels.py", "--summary")
    assert "| 38 mm |" in run_study("studies/issue24_fb_channels.py", "--stored", "smoke")  # margin, ends
    run_study("studies/issue24_fb_lag.py", ckpt, "runs=1")
    (lag,) = _rows(study_root / "issue24_fb_lag.jsonl")
    assert len(lag["runs"]) == 10 and {r["command"] for r in lag["runs"]} == {"conv", "fb"}  # 5 heights
    assert all(r["rms"] is None or r["rms"] >= 0 for r in lag["runs"]) and "lag_s" in lag["open_loop"]
    assert _digest() == before  # the stored rows are untouched


def test_reproduce_summary_counts_strict_runs_per_training_seed(tmp_path) -> None:
    """studies/reproduce_summary.py: the stored summary of a reproduce folder (docs/results/paper-*)."""
    sys.path.insert(0, str(STUDIES))
    try:
        import reproduce_summary
    finally:
        sys.path.remove(str(STUDIES))
    out = tmp_path / "run"
    (out / "report").mkdir(parents=True)
    cell = {"protocol": "test", "model": "act", "n": 10, "command": "fb"}
    cells = [
        cell | {"train_seed": s, "success": ok} for s, ok in ((0, True), (0, False), (1, True), (1, True))
    ]
    prov = {"commit": "a" * 40, "dirty": False}
    results = {"run_cells": cells, "train_rows": [{"model": "act"}], "settings": {"provenance": prov}}
    (out / "report" / "results.json").write_text(json.dumps(results))
    (out / "report" / "report.md").write_text("# report\n")
    (out / "timings.json").write_text(json.dumps({"seconds": {"train": 5.0}}))
    log = tmp_path / "time.log"
    log.write_text("\tElapsed (wall clock) time (h:mm:ss or m:ss): 23:28.60\n"
                   "\tMaximum resident set size (kbytes): 3546712\n")  # fmt: skip
    assert reproduce_summary.main([str(out), str(tmp_path / "dest"), "--time-log", str(log)]) == 0
    s = json.loads((tmp_path / "dest" / "summary.json").read_text())
    assert s["wall_time_s_end_to_end"] == 1408.6 and s["max_rss_kb"] == 3546712 and s["provenance"] == prov
    assert [(r["train_seed"], r["strict"], r["runs"]) for r in s["strict_per_training_seed"]] == [
        (0, 1, 2),
        (1, 2, 2),
    ]
    assert (tmp_path / "dest" / "report.md").read_text() == "# report\n"
    assert reproduce_summary.main([str(tmp_path / "nothing"), str(tmp_path / "d2")]) == 2
