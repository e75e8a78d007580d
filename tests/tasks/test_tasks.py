"""The task interface: the arcs change nothing, the registry refuses what it cannot use."""

from __future__ import annotations

import pytest

from bilateral_il.datasets import DatasetWriter, load_dataset
from bilateral_il.datasets.reader import Episode
from bilateral_il.errors import UserError
from bilateral_il.evaluation.protocols import PROTOCOLS
from bilateral_il.execution.runner import RunSettings
from bilateral_il.task import TRAIN_HEIGHTS_MM, DrawingTask
from bilateral_il.tasks import Task, get_task, task_for_episodes, task_names, task_of_checkpoint
from bilateral_il.tasks.base import check_task_class
from bilateral_il.teleop.collect import TASK_TEXT
from bilateral_il.teleop.loop import TeleopSettings
from bilateral_il.training.synthetic import synthetic_episodes


def test_the_arcs_are_the_pipeline_of_before():
    arcs = get_task()
    assert arcs.name == "arcs" and "arcs" in task_names()
    assert arcs.description == TASK_TEXT
    assert arcs.heights_mm("train") == TRAIN_HEIGHTS_MM
    for name, proto in PROTOCOLS.items():
        assert arcs.protocol(name) == proto  # the same heights and run seeds
    # the settings every command builds are the defaults the commands used before
    assert TeleopSettings.for_task(arcs, duration_s=13.0) == TeleopSettings()
    assert RunSettings.for_task(arcs, command="fb") == RunSettings(command="fb")
    assert TeleopSettings.for_task(arcs, {"modulation_frac": 0.05}).operator.modulation_frac == 0.05


def test_unknown_names_and_bad_tasks_are_one_line():
    with pytest.raises(UserError, match="unknown task 'mop'; choose one of arcs, letter, wipe"):
        get_task("mop")
    with pytest.raises(UserError, match="unknown split"):
        get_task().heights_mm("validation")

    class NoText(Task):
        name = "no-text"
        train_heights_mm = dev_heights_mm = test_heights_mm = (45.0,)

    class Mislabelled(NoText):
        description = "something"

    class TooHigh(Mislabelled):
        name = "too-high"
        test_heights_mm = (95.0,)

    with pytest.raises(UserError, match="needs a description"):
        check_task_class(NoText, "no-text")
    with pytest.raises(UserError, match="registered as 'other' but names itself 'no-text'"):
        check_task_class(Mislabelled, "other")
    with pytest.raises(UserError, match="out of range"):
        check_task_class(TooHigh, "too-high")
    with pytest.raises(UserError, match="not a bilateral_il.tasks.Task subclass"):
        check_task_class(DrawingTask, "drawing")


def test_datasets_and_checkpoints_record_their_task(tmp_path):
    ep = synthetic_episodes(1, duration_s=1.0, seed=0)[0]
    with DatasetWriter(tmp_path / "d", task_name="arcs") as w:
        w.add_episode(ep.columns, dict(ep.meta), task=TASK_TEXT)
    ds = load_dataset(tmp_path / "d")
    assert ds.info["bilateral_il"]["task"] == "arcs" and ds.episodes[0].task_name == "arcs"
    assert task_for_episodes(ds.episodes).name == "arcs"
    # the episodes of one task do not go into a dataset of another
    with pytest.raises(UserError, match="a dataset of task 'arcs'; episodes of task 'wipe'"):
        DatasetWriter(tmp_path / "d", append=True, task_name="wipe")
    assert len(load_dataset(tmp_path / "d").episodes) == 1
    # older checkpoints are the arcs; a damaged block is one line
    assert task_of_checkpoint({}) == "arcs"
    assert task_of_checkpoint({"task": {"name": "short-arcs", "description": "x"}}) == "short-arcs"
    with pytest.raises(UserError, match="config.json 'task' must be"):
        task_of_checkpoint({"task": "arcs"})


def test_task_of_episodes_without_a_recorded_name():
    arcs = Episode(index=0, columns={}, meta={}, task=TASK_TEXT)
    other = Episode(index=1, columns={}, meta={}, task="pick the pen up")  # e.g. recorded elsewhere
    assert task_for_episodes([arcs, other]).name == "arcs"
    tagged = Episode(index=2, columns={}, meta={}, task="x", task_name="short-arcs")
    with pytest.raises(UserError, match="unknown task 'short-arcs'"):
        task_for_episodes([tagged])
    two = [Episode(index=0, columns={}, meta={}, task_name="arcs"), tagged]
    with pytest.raises(UserError, match="several tasks"):
        task_for_episodes(two)


def test_quick_preset_on_another_task_trains_one_configuration_per_family():
    """The arcs keep the paper's eight configurations (Table II's N sweep); the wipe and the
    letter, which have no such table, train one per family in the quick preset, and take the
    task's heights and surfaces; presets without task_configs keep theirs on every task."""
    from bilateral_il.experiments.presets import PRESETS, Config

    quick = PRESETS["quick"]
    assert quick.for_task("arcs") is quick and len(quick.configs) == 8
    for name in ("wipe", "letter"):
        p = quick.for_task(name)
        assert p.configs == (Config("s2m", 1), Config("sm2sm", 5), Config("s2sm", 5), Config("act", 10))
        assert {c.model for c in p.configs} == {c.model for c in quick.configs}  # every family
        assert p.train_heights_mm == get_task(name).heights_mm("train")
    assert PRESETS["paper"].for_task("wipe").configs == PRESETS["paper"].configs
    assert PRESETS["tiny"].for_task("wipe").configs == PRESETS["tiny"].configs
