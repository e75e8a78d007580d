"""Property-based fuzzing of what a user's options and files reach (issue 26).

In process, so that thousands of cases fit in CI's budget: the CLI's option parser, the
typed ``--*-option`` values, height schedules, ``meta/info.json``, ``meta/stats.json``, the
episode metadata, a checkpoint's ``config.json`` with its normalisation and references
blocks. Each case must give success or one UserError line, and leave its input file as it
was; a few whole-CLI cases run as subprocesses (test_fuzz_cli.py).
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import io as std_io
import json
import math
import shutil
from pathlib import Path

import pytest
from fuzz_helpers import CASES, examples, load_and_use, one_line_or_success
from hypothesis import given, settings
from hypothesis import strategies as st

settings.load_profile("fuzz")

# -------------------------------------------------------------------------- strategies

_leaves = (
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**70), max_value=2**70)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.sampled_from([0, 1, -1, 9, 2**31, 1e308, "", "45", "../../evil", "/etc/passwd", "nan", "\x00"])
    | st.text(max_size=8)
)
JSON = st.recursive(
    _leaves,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4),
    max_leaves=10,
)
DELETE = object()


def paths_of(obj, prefix=()) -> list[tuple]:
    """Every path (dict keys, list indices) into ``obj``, itself first."""
    out = [prefix]
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += paths_of(v, (*prefix, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj[:12]):
            out += paths_of(v, (*prefix, i))
    return out


def mutate(obj, path: tuple, value):
    """A deep copy of ``obj`` with ``value`` at ``path`` (DELETE: that entry removed)."""
    obj = copy.deepcopy(obj)
    if not path:
        return None if value is DELETE else value
    parent = obj
    for p in path[:-1]:
        parent = parent[p]
    if value is DELETE:
        del parent[path[-1]]
    else:
        parent[path[-1]] = value
    return obj


def mutations(base) -> st.SearchStrategy:
    """1 to 3 edits of ``base``: a field replaced by any JSON value, or deleted; or a list
    shortened or lengthened."""
    paths = [p for p in paths_of(base) if p]

    @st.composite
    def edited(draw):
        obj = base
        for _ in range(draw(st.integers(1, 3))):
            live = [p for p in paths if _has(obj, p)] or [()]
            path = draw(st.sampled_from(live))
            target = _get(obj, path)
            choices = [JSON, st.just(DELETE)]
            if isinstance(target, list):
                choices.append(st.builds(lambda n, t=target: t[:n], st.integers(0, max(0, len(target) - 1))))
                choices.append(st.builds(lambda x, t=target: [*t, x], _leaves))
            obj = mutate(obj, path, draw(st.one_of(*choices))) if path else obj
        return obj

    return edited()


def _get(obj, path):
    for p in path:
        obj = obj[p]
    return obj


def _has(obj, path) -> bool:
    try:
        _get(obj, path)
    except (KeyError, IndexError, TypeError):
        return False
    return True


# -------------------------------------------------------------------------- fixtures


# tiny_dataset and tiny_checkpoint: conftest.py (shared with test_fuzz_corpus.py)


# -------------------------------------------------------------------------- CLI options


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    from bilateral_il import cli

    parser = cli.build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


SUBPARSERS = _subparsers()
OPTIONS = sorted(
    (name, a.option_strings[0])
    for name, p in SUBPARSERS.items()
    for a in p._actions
    if a.option_strings and a.nargs != 0 and a.option_strings[0] not in ("-h", "--help")
)
REQUIRED = {"teleop": ["--out", "o"], "collect": ["--out", "o"], "info": ["p"], "plot": ["p", "--out", "o"],
            "train": ["--data", "d", "--out", "o"], "run": ["--model", "m", "--out", "o"],
            "evaluate": ["--model", "m", "--out", "o"], "render": ["--out", "o.mp4"],
            "reproduce": ["--out", "o"], "sweep": ["--out", "o"],
            "export-lerobot": ["--model", "m", "--out", "o"]}  # fmt: skip
VALUES = st.one_of(
    st.text(max_size=12),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-(10**20), max_value=10**20).map(str),
    st.integers(min_value=10**300, max_value=10**400).map(str),  # whole numbers no float holds
    st.sampled_from(["", "-1", "0", "1e400", "nan", "1,2", "45,31@6", "abc=1", "name=[1", "--out", "-x"]),
)


@settings(max_examples=examples(4000))
@given(option=st.sampled_from(OPTIONS), value=VALUES)
def test_cli_option_values_parse_or_give_one_line_exit_2(option, value):
    CASES["cli-options"] += 1
    command, flag = option
    argv = [*REQUIRED[command], f"{flag}={value}"]
    err = std_io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(std_io.StringIO()):
        try:
            SUBPARSERS[command].parse_args(argv)
        except SystemExit as exc:
            assert exc.code == 2, exc.code
            lines = err.getvalue().strip().splitlines()
            assert len(lines) == 1 and "error" in lines[0], lines


CONFIG_FIELDS = (
    "modulation_frac period_s contact_solref cone integrator encoder_counts_per_rev "
    "physics_dt_s torque_limit_nm mismatch correction_source hand_stiffness_n_m"
).split()


@settings(max_examples=examples(2500))
@given(
    cls=st.sampled_from(["OperatorConfig", "SimConfig"]),
    name=st.one_of(st.sampled_from(CONFIG_FIELDS), st.text(max_size=6)),
    value=st.one_of(JSON.map(lambda v: json.dumps(v)), st.text(max_size=10)),
)
def test_typed_config_options_are_typed_or_one_line(cls, name, value):
    CASES["config-options"] += 1
    from bilateral_il.operator.virtual_operator import OperatorConfig
    from bilateral_il.sim.world import SimConfig
    from bilateral_il.teleop.collect import build_config

    klass = {"OperatorConfig": OperatorConfig, "SimConfig": SimConfig}[cls]
    with one_line_or_success():
        cfg = build_config(klass, [f"{name}={value}"])
        default = klass()
        for field in ("period_s", "contact_solref", "modulation_frac"):
            got, want = getattr(cfg, field, None), getattr(default, field, None)
            if got is not None and want is not None:
                assert type(got) is type(want)


@settings(max_examples=examples(1500))
@given(text=st.one_of(st.text(max_size=16), st.from_regex(r"[0-9.,@ e+-]{0,16}", fullmatch=True)))
def test_height_schedules_parse_or_one_line(text):
    CASES["height-schedules"] += 1
    from bilateral_il.task import HeightSchedule

    with one_line_or_success():
        HeightSchedule.parse(text)


# -------------------------------------------------------------------------- dataset metadata


def _info(tiny_dataset) -> dict:
    return json.loads((tiny_dataset / "meta" / "info.json").read_text())


@pytest.fixture(scope="module")
def info_base(tiny_dataset):
    return _info(tiny_dataset)


@settings(max_examples=examples(1000))
@given(data=st.data())
def test_info_json_fields_check_or_one_line(info_base, data):
    CASES["info.json (in memory)"] += 1
    from bilateral_il.datasets import lerobot_v3 as v3
    from bilateral_il.datasets.validate import check_info

    info = data.draw(mutations(info_base))
    with one_line_or_success():
        checked = check_info(info)
        v3.recorded_columns(checked["features"])


@contextlib.contextmanager
def replaced(path: Path, text: str):
    """``path`` holding ``text`` for the block, then its own bytes again; the block must not
    change it (asserted)."""
    original = path.read_bytes()
    data = text.encode("utf-8", "surrogatepass")
    path.write_bytes(data)  # bytes both ways: read_text() would turn a '\r' into '\n'
    try:
        yield
        assert path.read_bytes() == data, f"{path} was changed"
    finally:
        path.write_bytes(original)


@settings(max_examples=examples(200))
@given(data=st.data())
def test_info_json_on_disk_loads_or_one_line_and_is_not_changed(tiny_dataset, info_base, data):
    CASES["info.json (on disk)"] += 1
    info = data.draw(mutations(info_base))
    with replaced(tiny_dataset / "meta" / "info.json", json.dumps(info)), one_line_or_success():
        load_and_use(tiny_dataset)


@settings(max_examples=examples(120))
@given(data=st.data())
def test_stats_json_on_disk_loads_or_one_line_and_is_not_changed(tiny_dataset, data):
    CASES["stats.json (on disk)"] += 1
    path = tiny_dataset / "meta" / "stats.json"
    base = json.loads(path.read_text())
    base = {k: base[k] for k in list(base)[:2]}  # two features keep the paths few
    text = data.draw(st.one_of(mutations(base).map(json.dumps), st.text(max_size=20)))
    with replaced(path, text), one_line_or_success():
        load_and_use(tiny_dataset)


@pytest.fixture(scope="module")
def meta_base(tiny_dataset):
    from bilateral_il.datasets import load_dataset

    return load_dataset(tiny_dataset).episodes[0].meta


@settings(max_examples=examples(800))
@given(data=st.data())
def test_episode_metadata_reads_or_one_line(meta_base, data):
    CASES["episode metadata"] += 1
    from bilateral_il.commands.info import episode_height_mm
    from bilateral_il.datasets.reader import Episode, episode_meta

    text = data.draw(st.one_of(mutations(meta_base).map(lambda m: json.dumps(m)), st.text(max_size=20)))
    with one_line_or_success():
        meta = episode_meta({"meta_json": text, "episode_index": 0}, "meta/episodes")
        h = episode_height_mm(Episode(index=0, columns={}, meta=meta, task="t"))
        assert h is None or math.isfinite(h)


# -------------------------------------------------------------------------- checkpoints


@pytest.fixture(scope="module")
def config_base(tiny_checkpoint):
    return json.loads((tiny_checkpoint / "config.json").read_text())


@settings(max_examples=examples(300))
@given(data=st.data())
def test_checkpoint_config_loads_or_one_line_and_is_not_changed(tiny_checkpoint, config_base, data):
    CASES["config.json (on disk)"] += 1
    from bilateral_il.policies.policy import load_policy

    cfg = data.draw(mutations(config_base))
    with replaced(tiny_checkpoint / "config.json", json.dumps(cfg)), one_line_or_success():
        policy = load_policy(tiny_checkpoint)
        assert isinstance(policy.references, dict)
        assert policy.period_steps >= 1


@settings(max_examples=examples(700))
@given(data=st.data())
def test_normalisation_blocks_check_or_one_line(config_base, data):
    CASES["normalisation"] += 1
    from bilateral_il.policies.checkpoint import check_normalization
    from bilateral_il.policies.normalization import NormStats

    block = data.draw(mutations(config_base["normalization"]))
    with one_line_or_success():
        norm = NormStats.from_dict(check_normalization(block, Path("config.json")))
        assert all(v.shape == (9,) for v in (norm.s_mean, norm.s_std, norm.m_mean, norm.m_std))
        assert (norm.s_std > 0).all() and (norm.m_std > 0).all()


@settings(max_examples=examples(600))
@given(data=st.data())
def test_references_blocks_check_or_one_line(config_base, data):
    CASES["references"] += 1
    from bilateral_il.policies.checkpoint import check_references
    from bilateral_il.policies.policy import Policy

    refs = data.draw(st.one_of(mutations(config_base["references"]), JSON))
    with one_line_or_success():
        check_references(refs, Path("config.json"))
        policy = Policy.__new__(Policy)
        policy.checkpoint_config = {"references": refs}
        for h, ref in policy.references.items():
            assert math.isfinite(h)
            assert all(isinstance(v, (int, float)) for k, v in vars(ref).items() if k != "cycle")
            assert ref.cycle_array.shape[1:] == (3,) and math.isfinite(ref.cycle_array.sum())


def test_the_fixtures_are_valid(tiny_dataset, tiny_checkpoint):
    """Without a mutation both inputs load (so the cases above test the mutations)."""
    from bilateral_il.policies.policy import load_policy

    load_and_use(tiny_dataset)
    assert load_policy(tiny_checkpoint).references
    assert shutil.which("true")
