"""The wipe task: surfaces of other stiffness, its judge, demonstrations that pass their own rule."""

from __future__ import annotations

import numpy as np
import pytest

from bilateral_il.errors import UserError
from bilateral_il.execution.diagnostics import replay_baseline
from bilateral_il.task import HeightSchedule
from bilateral_il.tasks import get_task
from bilateral_il.tasks.base import references_of
from bilateral_il.tasks.wipe import FORCE_BAND_N, judge_wipe, region_cells
from bilateral_il.teleop.collect import collect
from bilateral_il.teleop.loop import TeleopSettings, run_teleop


def test_surfaces_in_schedules():
    sc = HeightSchedule.parse("45/sponge")
    assert (sc.initial_mm, sc.surface, sc.label()) == (45.0, "sponge", "45/sponge")
    assert HeightSchedule.parse("45,31@6").surface is None and HeightSchedule.parse("45").label() == "45"
    with pytest.raises(UserError, match="unknown surface 'mud'"):
        HeightSchedule.parse("45/mud")


def test_softer_surfaces_give_way_and_a_mixed_batch_runs_each_surface_alone():
    settings = TeleopSettings.for_task(get_task("wipe"), duration_s=4.0)
    scs = [HeightSchedule.constant(45.0, sf) for sf in ("board", "foam", "sponge")]
    recs, metas = run_teleop(scs, [3, 3, 3], settings)
    depth = []
    for r in recs:
        late = slice(2500, None)  # pressing steadily (the operator holds about 1 N by feel)
        f = r["truth.contact_force_n"][late, 0]
        assert 0.7 < f.mean() < 1.6
        depth.append(float(np.mean(r["truth.paper_height_m"][late, 0] - r["truth.pen_tip_m"][late, 2])))
    assert depth[0] < depth[1] - 1e-3 < depth[2] - 3e-3  # board < foam (+1 mm) < sponge (+3 mm)
    assert [m["surface"] for m in metas] == ["board", "foam", "sponge"]
    alone, _ = run_teleop([scs[2]], [3], settings)
    for k in recs[2]:
        np.testing.assert_array_equal(recs[2][k], alone[0][k])


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    from bilateral_il.datasets import load_dataset

    out = tmp_path_factory.mktemp("wipe") / "data"
    collect(str(out), [70.0, 19.0], 1, 13.0, 0, quiet=True, task=get_task("wipe"))
    return load_dataset(out)


def test_demonstrations_wipe_and_replay_on_their_surfaces(demos):
    task = get_task("wipe")
    assert [(e.meta["paper_height_mm"], e.meta["surface"]) for e in demos.episodes] == [
        (70.0, "board"), (70.0, "sponge"), (19.0, "board"), (19.0, "sponge")]  # fmt: skip
    refs = references_of({"references": task.references(demos.episodes), "task": task.to_dict()})
    for e in demos.episodes:
        j = judge_wipe(e.columns, refs[e.meta["paper_height_mm"]], task.geometry())
        assert j["success"], j["reason"]
        assert j["fidelity"]["coverage"] > 0.95
    rows = replay_baseline(demos.episodes, refs, ("conv", "fb"), task=task)
    assert [(r.command, r.strict) for r in rows] == [("conv", 4), ("fb", 4)]


def test_the_judge_names_what_a_wipe_lacks(demos):
    task = get_task("wipe")
    refs = references_of({"references": task.references(demos.episodes), "task": task.to_dict()})
    rec = dict(demos.episodes[0].columns)
    ref = refs[70.0]
    hard = dict(rec, **{"truth.contact_force_n": rec["truth.contact_force_n"] * 2.0})
    j = judge_wipe(hard, ref, task.geometry())
    assert not j["success"] and j["strict"]["failed"] == ["force"]
    assert f"{FORCE_BAND_N[0]:g}-{FORCE_BAND_N[1]:g} N" in j["reason"]
    # the same rubbing on one line (no radial sweep): a strip of the region stays dirty
    tip = rec["truth.pen_tip_m"].copy()
    r = np.linalg.norm(tip[:, :2], axis=1, keepdims=True)
    tip[:, :2] *= task.geometry().arc_radius_m / r
    j = judge_wipe(dict(rec, **{"truth.pen_tip_m": tip}), ref, task.geometry())
    assert not j["success"] and "coverage" in j["strict"]["failed"] and j["fidelity"]["coverage"] < 0.6
    assert len(region_cells(task.geometry())) == 4 * 12


def test_the_study_of_the_demonstrations_runs(demos):
    """studies/issue25_demos.py (quoted by docs/tasks.md) still runs on a dataset of each task."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "studies" / "issue25_demos.py"
    spec = importlib.util.spec_from_file_location("issue25_demos", path)
    study = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(study)
    row = study.wipe(demos.root)
    assert row["demos"] == 4 and row["strict"] == 4 and row["coverage"][0] > 0.95
    assert row["replay_strict"] == {"conv": [4, 4], "fb": [4, 4]}  # the replay baseline, on their surfaces
    d = study.depths()
    assert d["board"]["depth_mm"] < d["foam"]["depth_mm"] < d["sponge"]["depth_mm"]


def test_a_run_that_never_touches_is_judged_and_written_as_valid_json(demos):
    """A policy that never reaches the surface (seen: SM2SM on the wipe's test protocol) is a
    failed run with its figures undefined (None), not NaN, so evaluate's results.json is
    valid JSON; any task's judge goes through the same guard."""
    import json

    from bilateral_il.tasks.base import json_safe

    task = get_task("wipe")
    refs = references_of({"references": task.references(demos.episodes), "task": task.to_dict()})
    rec = dict(demos.episodes[0].columns)
    air = dict(rec, **{"truth.contact_force_n": np.zeros_like(rec["truth.contact_force_n"])})
    j = judge_wipe(air, refs[70.0], task.geometry())
    assert not j["success"] and j["strict"]["failed"] == ["no_touchdown"]
    assert j["fidelity"]["force_mean_n"] is None and j["fidelity"]["coverage"] == 0.0
    json.dumps(j, allow_nan=False)
    assert json_safe({"a": [1.0, float("nan")], "b": np.float64("inf"), "c": "x"}) == {
        "a": [1.0, None], "b": None, "c": "x"}  # fmt: skip
