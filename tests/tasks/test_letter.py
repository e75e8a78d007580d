"""The letter task: its path, its judge, and demonstrations that pass their own rule."""

from __future__ import annotations

import numpy as np
import pytest

from bilateral_il.execution.diagnostics import replay_baseline
from bilateral_il.tasks import get_task
from bilateral_il.tasks.base import references_of
from bilateral_il.tasks.letter import (
    LetterOperatorConfig,
    discrete_frechet,
    judge_letter,
    letter_path,
    stroke,
)
from bilateral_il.teleop.collect import collect
from bilateral_il.teleop.loop import TeleopSettings


def test_letter_path_is_smooth_and_as_long_as_designed():
    a = 0.012
    for turn in (1.4, 1.6):  # the default loop, and the former one
        p = letter_path(a, loop_pi=turn)
        seg = np.diff(p, axis=0)
        length = np.linalg.norm(seg, axis=1).sum()
        assert length == pytest.approx((1.6 + turn * np.pi) * a, rel=1e-3)
        heading = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
        assert heading[-1] - heading[0] == pytest.approx(turn * np.pi + 0.2, abs=0.01)  # loop + the ramp's
        assert np.max(np.abs(np.diff(heading))) < 0.01  # no corner anywhere
        assert np.all(np.diff(heading) >= -1e-9)  # it only ever turns one way (counter-clockwise)
    # the default letter ends away from its own beginning: more than 13 mm from every point of
    # its first 40 % (the bar and the bend), where the former one ended 6 mm from its bar
    for turn, far in ((1.4, 0.013), (1.6, 0.007)):
        p = letter_path(a, loop_pi=turn)
        d = np.linalg.norm(p[: int(0.4 * len(p))] - p[-1], axis=1).min()
        assert (d > far) if turn == 1.4 else (d < far)


def test_discrete_frechet_distance():
    t = np.linspace(0, 1, 50)
    p = np.stack([t, np.sin(3 * t)], axis=-1)
    assert discrete_frechet(p, p) == 0.0
    assert discrete_frechet(p, p + [0.0, 0.25]) == pytest.approx(0.25)
    # a path walked backwards is far in the Fréchet sense though its points are the same
    assert discrete_frechet(p, p[::-1]) > 0.9


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    from bilateral_il.datasets import load_dataset

    out = tmp_path_factory.mktemp("letter") / "data"
    collect(str(out), [70.0, 19.0], 2, 13.0, 0, quiet=True, task=get_task("letter"))
    return load_dataset(out)


def test_demonstrations_pass_their_own_rule_and_replay(demos):
    task = get_task("letter")
    assert demos.info["bilateral_il"]["task"] == "letter"
    assert demos.tasks == [task.description]
    refs = references_of({"references": task.references(demos.episodes), "task": task.to_dict()})
    assert sorted(refs) == [19.0, 70.0]
    for e in demos.episodes:
        j = judge_letter(e.columns, refs[e.meta["paper_height_mm"]], 0.05)
        assert j["success"], j["reason"]
        assert j["fidelity"]["frechet_mm"] < 2.0
        # the arcs' judge sees no strokes through A and B in a letter
        assert not get_task("arcs").summarize(e.columns)["success"]
    # the demonstrations' own S and M through the runner write the letter too (conv and fb)
    rows = replay_baseline(demos.episodes, refs, ("conv", "fb"), task=task)
    assert [(r.command, r.strict) for r in rows] == [("conv", 4), ("fb", 4)]


def test_the_judge_names_what_a_run_lacks(demos):
    task = get_task("letter")
    refs = references_of({"references": task.references(demos.episodes), "task": task.to_dict()})
    rec = dict(demos.episodes[0].columns)
    ref = refs[70.0]
    st = stroke(rec, 0.05)
    td = int(np.flatnonzero(rec["truth.contact_force_n"][:, 0] > 0.05)[0])
    # the pen lifted for 1 s in the middle of the stroke
    lifted = dict(rec)
    f = rec["truth.contact_force_n"].copy()
    f[td + 2000 : td + 3000] = 0.0
    lifted["truth.contact_force_n"] = f
    j = judge_letter(lifted, ref, 0.05)
    assert not j["success"] and "in contact" in j["reason"] and not j["loose"]["success"]
    # the same letter, half as big (about the start point): far from the demonstrated path
    small = dict(rec)
    tip = rec["truth.pen_tip_m"].copy()
    tip[td:, :2] = tip[td, :2] + 0.5 * (tip[td:, :2] - tip[td, :2])
    small["truth.pen_tip_m"] = tip
    j = judge_letter(small, ref, 0.05)
    assert not j["success"] and "Fréchet" in j["reason"] and j["fidelity"]["frechet_mm"] > 4.0
    # a safety stop fails whatever was written
    j = judge_letter(rec, ref, 0.05, stop_reason="torque saturation")
    assert not j["success"] and j["reason"].startswith("stopped: torque saturation")
    assert st.duration_s == pytest.approx(ref["duration_s"], rel=0.1)


def test_letter_options_and_bad_references():
    task = get_task("letter")
    s = TeleopSettings.for_task(task, {"size_m": 0.01})
    assert isinstance(s.operator, LetterOperatorConfig) and s.operator.size_m == 0.01
    from bilateral_il.errors import UserError

    with pytest.raises(UserError, match="size_m must be between"):
        TeleopSettings.for_task(task, {"size_m": 0.5})
    with pytest.raises(ValueError, match="path_m"):
        task.reference_from_dict({"path_m": [[0, 0]], "duration_s": 6.0, "length_m": 0.08})


def test_the_study_of_the_demonstrations_runs(demos):
    """studies/issue25_demos.py (quoted by docs/tasks.md) still runs on a letter dataset."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "studies" / "issue25_demos.py"
    spec = importlib.util.spec_from_file_location("issue25_demos", path)
    study = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(study)
    row = study.letter(demos.root)
    assert row["demos"] == 4 and row["strict"] == 4 and row["frechet_mm"][1] < 2.0


def test_the_pen_lifts_off_at_the_letters_end_and_is_held_still():
    """The demonstrator ends the letter with the pen up (docs/tasks.md, "letter": the rest on
    the paper at the end point looked like the letter's own path to a policy, which wrote on);
    with ``lift_m=0`` it rests on the paper as before. The letter the judge reads is the same."""
    from bilateral_il.task import HeightSchedule
    from bilateral_il.teleop.loop import run_teleop

    task = get_task("letter")
    out = {}
    for lift in (0.015, 0.0):
        s = TeleopSettings.for_task(task, {"lift_m": lift}, duration_s=10.0)
        (rec,), _ = run_teleop([HeightSchedule.constant(45.0)], [3], s)
        out[lift] = rec
    up, flat = out[0.015], out[0.0]
    f_up, f_flat = up["truth.contact_force_n"][:, 0], flat["truth.contact_force_n"][:, 0]
    last = slice(-1000, None)  # the last second: the letter is long written
    height = up["truth.paper_height_m"][last, 0]
    gap = up["truth.pen_tip_m"][last, 2] - height
    assert np.all(f_up[last] < 0.05) and np.all(gap > 0.006)  # off the paper, several mm above it
    assert np.ptp(up["truth.pen_tip_m"][last, 2]) < 0.001  # held still up there
    assert np.all(f_flat[last] > 0.3)  # without the lift the pen still presses on the paper
    a, b = stroke(up, 0.05), stroke(flat, 0.05)
    # the stroke ends on the paper (the air's tremor writes nothing): the pause and the first,
    # still touching part of the lift add under a second to it, and the letter is the same
    assert a.contact_fraction > 0.99 and b.duration_s < a.duration_s < b.duration_s + 1.2
    assert discrete_frechet(a.path_m, b.path_m) < 1.5e-3
    with pytest.raises(ValueError, match="lift_m"):
        LetterOperatorConfig(lift_m=0.5)


def test_the_letter_study_scripts_run(demos, tmp_path, monkeypatch, capsys):
    """studies/issue25_letter.py (diag, demos, align) and issue25_letter_absolute.py, quoted by
    docs/tasks.md and docs/results/letter-2026-12-22, still run: a 1-epoch ACT on the 4
    demonstrations, its dev runs judged and written with their ink paths, the demonstrations'
    own rule and replay appended as a row."""
    import json
    import runpy
    import sys
    from pathlib import Path

    from bilateral_il.training.act_trainer import ACTTrainConfig, fit_act

    studies = Path(__file__).resolve().parents[2] / "studies"
    fit_act(ACTTrainConfig(epochs=1, steps_per_epoch=3, progress=False, device="cpu"), demos.episodes,
            tmp_path / "act")  # fmt: skip

    def run(script: str, *args: str) -> str:
        with monkeypatch.context() as m:
            m.setattr(sys, "argv", [script, *args])
            m.setattr(sys, "path", [str(studies), *sys.path])
            capsys.readouterr()
            runpy.run_path(str(studies / script), run_name="__main__")
            return capsys.readouterr().out

    run("issue25_letter.py", "diag", str(tmp_path / "act"), str(tmp_path / "diag"), "1")
    diag = json.loads((tmp_path / "diag" / "diag.json").read_text())
    assert len(diag["rows"]) == 6 and (tmp_path / "diag" / "paths.png").is_file()  # 3 dev heights x conv, fb
    assert {r["command"] for r in diag["rows"]} == {"conv", "fb"} and all(
        isinstance(r["success"], bool) and "frechet_mm" in r["fidelity"] for r in diag["rows"]
    )  # a 1-epoch model's verdicts, whatever they are, with the judge's figures
    run("issue25_letter.py", "demos", str(demos.root), "smoke", "--out", str(tmp_path / "rows.jsonl"))
    (row,) = [json.loads(line) for line in (tmp_path / "rows.jsonl").read_text().splitlines()]
    assert row["label"] == "smoke" and row["demos"] == row["demos_strict"] == 4  # they pass their own rule
    assert [(r["command"], r["strict"]) for r in row["replay"]] == [("conv", 4), ("fb", 4)]  # and replay
    out = run("issue25_letter_absolute.py", str(tmp_path / "diag" / "diag.json"), str(demos.root))
    assert "median Fréchet relative to touchdown" in out
    run(
        "issue25_letter.py", "align", str(tmp_path / "act"), "smoke", "1", "--out", str(tmp_path / "al.jsonl")
    )
    (al,) = [json.loads(line) for line in (tmp_path / "al.jsonl").read_text().splitlines()]
    assert al["runs"] == len(al["rows"]) <= 6 and {"commit", "dirty"} <= set(al["provenance"])
    for r in al["rows"]:  # a success is a stroke within 4 mm as judged; the alignments are distances
        assert not r["success"] or r["frechet_mm"] <= 4.0
        assert min(r["frechet_mm"], r["frechet_translated_mm"], r["frechet_similar_mm"]) >= 0
