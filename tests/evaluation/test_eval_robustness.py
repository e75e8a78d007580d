"""``reproduce --robustness`` (experiments/reproduce.py): the conditions reach the runs, the
table is written, and finished batches are reused by their content keys."""

from __future__ import annotations

import json
from dataclasses import replace

from bilateral_il.experiments.reproduce import PRESETS, ROBUSTNESS_CONDITIONS, reproduce, run_settings


def test_run_settings_carry_each_condition():
    assert run_settings(3.0, "fb", None) == run_settings(3.0, "fb", ROBUSTNESS_CONDITIONS["default"][1])
    assert run_settings(3.0, "fb", ROBUSTNESS_CONDITIONS["delay5ms"][1]).link.delay_steps == 5
    assert run_settings(3.0, "conv", ROBUSTNESS_CONDITIONS["mismatch2"][1]).sim.mismatch == 2.0
    for name, ms in (("default", 0), ("latency2ms", 2), ("latency5ms", 5)):  # policy latency rows
        s = run_settings(3.0, "fb", ROBUSTNESS_CONDITIONS[name][1])
        assert s.policy_latency_ms == ms and s.link.delay_steps == 0
    soft = run_settings(3.0, "conv", ROBUSTNESS_CONDITIONS["softer"][1]).sim.contact_solimp
    stiff = run_settings(3.0, "conv", ROBUSTNESS_CONDITIONS["stiffer"][1]).sim.contact_solimp
    assert soft[0] < 0.5 < stiff[0]  # impedance at the surface: softer < default < stiffer


def test_robustness_stage_writes_its_table_and_reuses_finished_batches(tmp_path):
    preset = replace(PRESETS["tiny"], configs=(("s2sm", 5),), demo_duration_s=2.0, run_duration_s=2.0,
                     test_heights_mm=(45.0,), robustness_conditions=("default", "delay5ms"))  # fmt: skip
    out = tmp_path / "rep"
    md, _, times = reproduce(str(out), preset, workers=1, robustness=True)
    results = json.loads((out / "report" / "results.json").read_text())
    rows = results["robustness"]
    assert {(r["command"], r["condition"]) for r in rows} == {
        (c, k) for c in ("conv", "fb") for k in ("default", "delay5ms")
    }
    assert all(r["runs"] == 1 for r in rows)
    text = md.read_text()
    assert "## Robustness" in text and "delay 5 ms" in text and "sudden 45,31@1.5 mm@s" in text
    # the condition reached the runner: the kept run records its link delay
    meta = json.loads(
        next((out / "robustness" / "delay5ms" / "s2sm-n5-s0-fb").rglob("meta.json")).read_text()
    )
    assert meta["link"]["delay_ms"] == 5.0
    assert times.reused["robustness"] is False
    _, _, again = reproduce(str(out), preset, workers=1, robustness=True)
    assert again.reused["robustness"] is True
