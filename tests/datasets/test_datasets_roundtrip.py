"""Writing and reading datasets: bit-exact round trip, LeRobot metadata, append, overwrite."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from bilateral_il.datasets import DatasetWriter, load_dataset
from bilateral_il.errors import UserError
from bilateral_il.signals import COLUMNS, DEMO_COLUMNS

T = 500


def demo_record(seed: int, length: int = T) -> dict[str, np.ndarray]:
    """Random values in every demonstration column, spanning many binades (bit-exactness)."""
    rng = np.random.default_rng(seed)
    rec = {}
    for c in DEMO_COLUMNS:
        shape = (length, *COLUMNS[c].shape)
        rec[c] = rng.standard_normal(shape) * 10.0 ** rng.integers(-300, 300, size=shape)
    return rec


def demo_meta(seed: int, height: float = 45.0) -> dict:
    return {
        "paper_height_mm": height,
        "duration_s": T / 1000,
        "seed": seed,
        "operator": {"stroke_period_s": 1.7 + seed, "tremor": [0.1, 0.2]},
        "controller": {"kp": 400.0, "kd": 40.0, "kf": 1.0},
        "task": {"arc_radius_m": 0.16},
        "package_version": "0.1.0",
        "metrics": {"sync_position_rms_rad": 0.001 * (seed + 1)},
    }


def write(root: Path, seeds: list[int], **kw) -> list[dict[str, np.ndarray]]:
    records = [demo_record(s) for s in seeds]
    with DatasetWriter(root, **kw) as w:
        for s, rec in zip(seeds, records, strict=True):
            w.add_episode(rec, demo_meta(s))
    return records


def assert_same(ds_episode, record) -> None:
    assert set(ds_episode.columns) == set(record)
    for c, want in record.items():
        got = ds_episode.columns[c]
        assert got.dtype == np.float64 and got.shape == want.shape, c
        assert got.tobytes() == want.tobytes(), c


def test_round_trip_is_bit_exact_with_meta_and_task(tmp_path: Path) -> None:
    root = tmp_path / "demos"
    records = [demo_record(1), demo_record(2, length=321)]
    with DatasetWriter(root) as w:
        assert w.add_episode(records[0], demo_meta(1)) == 0
        assert w.add_episode(records[1], demo_meta(2, 19.0), task="press harder") == 1
    ds = load_dataset(root)
    assert ds.fps == 1000 and len(ds.episodes) == 2
    for ep, rec in zip(ds.episodes, records, strict=True):
        assert_same(ep, rec)
    assert ds.episodes[0].meta == json.loads(json.dumps(demo_meta(1)))
    assert ds.episodes[1].meta["paper_height_mm"] == 19.0
    assert [e.task for e in ds.episodes] == ["draw arcs through A and B", "press harder"]
    assert ds.episodes[1].length == 321 and ds.episodes[1].duration_s == pytest.approx(0.321)


def test_files_follow_lerobot_v3_layout(tmp_path: Path) -> None:
    root = tmp_path / "demos"
    records = write(root, [3, 4])
    info = json.loads((root / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 1000
    assert info["total_episodes"] == 2 and info["total_frames"] == 2 * T
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    for c in DEMO_COLUMNS:
        ft = info["features"][c]
        assert ft == {"dtype": "float64", "shape": list(COLUMNS[c].shape),
                      "names": list(COLUMNS[c].names)}  # fmt: skip
    for c in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert c in info["features"]
    data = pq.read_table(root / "data/chunk-000/file-001.parquet")
    typ = data.schema.field("action").type
    assert pa.types.is_fixed_size_list(typ) and typ.list_size == 9
    assert typ.value_type == pa.float64()
    assert str(data.schema.field("truth.contact_force_n").type) == "double"  # shape (1,)
    assert data.column("index").to_pylist() == list(range(T, 2 * T))  # global frame index
    assert data.column("timestamp").to_numpy()[1] == np.float32(0.001)
    # one episodes file per episode, numbered as its data file, each written once
    files = sorted((root / "meta/episodes").rglob("*.parquet"))
    assert [f.relative_to(root).as_posix() for f in files] == [
        "meta/episodes/chunk-000/file-000.parquet", "meta/episodes/chunk-000/file-001.parquet"]  # fmt: skip
    eps = [r for f in files for r in pq.read_table(f).to_pylist()]
    assert [(e["dataset_from_index"], e["dataset_to_index"]) for e in eps] == [(0, T), (T, 2 * T)]
    assert [e["data/file_index"] for e in eps] == [0, 1] and eps[1]["seed"] == 4
    assert [e["meta/episodes/file_index"] for e in eps] == [0, 1]
    tasks = pq.read_table(root / "meta/tasks.parquet").to_pydict()
    assert tasks["__index_level_0__"] == ["draw arcs through A and B"]
    # stats.json: per channel over all frames of all episodes, as LeRobot aggregates them
    stats = json.loads((root / "meta/stats.json").read_text())
    allv = np.concatenate([r["observation.state"] for r in records])
    s = stats["observation.state"]
    assert s["count"] == [2 * T]
    np.testing.assert_array_equal(s["min"], allv.min(0))
    np.testing.assert_array_equal(s["max"], allv.max(0))
    small = np.concatenate([r["truth.paper_height_m"] for r in records])  # finite range
    np.testing.assert_allclose(stats["truth.paper_height_m"]["mean"], small.mean(0), rtol=1e-9)


def test_stats_mean_std_match_numpy(tmp_path: Path) -> None:
    root = tmp_path / "d"
    rng = np.random.default_rng(5)
    recs = [{"observation.state": rng.normal(0.3, 2.0, (n, 9))} for n in (200, 500, 50)]
    with DatasetWriter(root) as w:
        for r in recs:
            w.add_episode(r, {"paper_height_mm": 45.0})
    stats = json.loads((root / "meta/stats.json").read_text())["observation.state"]
    allv = np.concatenate([r["observation.state"] for r in recs])
    np.testing.assert_allclose(stats["mean"], allv.mean(0), rtol=1e-12)
    np.testing.assert_allclose(stats["std"], allv.std(0), rtol=1e-10)
    assert stats["count"] == [750]


def test_prediction_columns_may_hold_nan(tmp_path: Path) -> None:
    rec = {c: np.ones((60, 9)) for c in ("observation.state", "command.state", "prediction.slave")}
    rec["prediction.slave"][:20] = np.nan  # before the first policy step
    with DatasetWriter(tmp_path / "auto") as w:
        w.add_episode(rec, {"paper_height_mm": 31.0})
    got = load_dataset(tmp_path / "auto").episodes[0].columns["prediction.slave"]
    assert np.isnan(got[:20]).all() and (got[20:] == 1).all()
    bad = {"observation.state": np.full((5, 9), np.nan)}  # NaN elsewhere: refused
    with DatasetWriter(tmp_path / "other") as w:
        with pytest.raises(ValueError, match="'observation.state' has a non-finite value"):
            w.add_episode(bad, {})


def test_bad_records_are_refused_before_writing(tmp_path: Path) -> None:
    root = tmp_path / "d"
    with DatasetWriter(root) as w:
        with pytest.raises(ValueError, match="shape"):
            w.add_episode({"action": np.zeros((10, 8))}, {})
        with pytest.raises(ValueError, match="not in"):
            w.add_episode({"actions": np.zeros((10, 9))}, {})
        with pytest.raises(ValueError, match="frames"):
            w.add_episode({"action": np.zeros((10, 9)), "observation.state": np.zeros((9, 9))}, {})
    assert not root.exists()  # nothing committed, nothing left behind


def test_append_adds_episodes_and_checks_features(tmp_path: Path) -> None:
    root = tmp_path / "demos"
    records = write(root, [1, 2])
    records += write(root, [3], append=True)
    ds = load_dataset(root)
    assert [e.index for e in ds.episodes] == [0, 1, 2]
    for ep, rec in zip(ds.episodes, records, strict=True):
        assert_same(ep, rec)
    info = json.loads((root / "meta/info.json").read_text())
    assert info["total_episodes"] == 3 and info["total_frames"] == 3 * T
    stats = json.loads((root / "meta/stats.json").read_text())
    assert stats["action"]["count"] == [3 * T]
    with DatasetWriter(root, append=True) as w, pytest.raises(UserError, match="differ"):
        w.add_episode({"observation.state": np.zeros((10, 9))}, {})
    assert len(load_dataset(root).episodes) == 3


def test_append_refuses_other_fps(tmp_path: Path) -> None:
    root = tmp_path / "demos"
    write(root, [1])
    info_path = root / "meta/info.json"
    info = json.loads(info_path.read_text())
    info["fps"] = 50
    info_path.write_text(json.dumps(info))
    with pytest.raises(UserError, match=r"meta/info.json: field 'fps' is 50, expected 1000"):
        DatasetWriter(root, append=True)


def test_existing_dataset_is_not_overwritten_without_flag(tmp_path: Path) -> None:
    root = tmp_path / "demos"
    write(root, [1])
    before = {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}
    with pytest.raises(UserError) as err:
        DatasetWriter(root)
    msg = str(err.value)
    assert "already exists" in msg and "--overwrite" in msg and "--append" in msg
    assert "\n" not in msg
    assert {p: p.read_bytes() for p in root.rglob("*") if p.is_file()} == before
    with pytest.raises(UserError, match="not both"):
        DatasetWriter(root, overwrite=True, append=True)


def test_non_dataset_folder_is_never_touched(tmp_path: Path) -> None:
    root = tmp_path / "mine"
    root.mkdir()
    (root / "notes.txt").write_text("precious")
    for kw in ({}, {"overwrite": True}, {"append": True}):
        with pytest.raises(UserError, match="not empty"):
            DatasetWriter(root, **kw)
    assert (root / "notes.txt").read_text() == "precious"


def test_overwrite_keeps_old_data_until_the_new_dataset_is_whole(tmp_path: Path) -> None:
    root = tmp_path / "demos"
    old = write(root, [1, 2])
    with DatasetWriter(root, overwrite=True) as w:
        assert_same(load_dataset(root).episodes[1], old[1])  # still the old dataset
        new = [demo_record(9, length=100), demo_record(8, length=50)]
        w.add_episode(new[0], demo_meta(9))
        w.add_episode(new[1], demo_meta(8))
        assert len(load_dataset(root).episodes) == 2  # the old one, whole, until the writer closes
        assert_same(load_dataset(root).episodes[1], old[1])
    ds = load_dataset(root)
    assert len(ds.episodes) == 2
    assert_same(ds.episodes[0], new[0])
    assert_same(ds.episodes[1], new[1])
    with DatasetWriter(root, overwrite=True):
        pass  # a writer that writes nothing changes nothing
    assert len(load_dataset(root).episodes) == 2
    assert not [p for p in tmp_path.iterdir() if "staging" in p.name or ".old-" in p.name]


def test_an_interrupted_overwrite_leaves_the_old_dataset_whole(tmp_path: Path) -> None:
    root = tmp_path / "demos"
    old = write(root, [1, 2])
    with pytest.raises(KeyboardInterrupt), DatasetWriter(root, overwrite=True) as w:
        w.add_episode(demo_record(9, length=100), demo_meta(9))
        w.add_episode(demo_record(8, length=100), demo_meta(8))
        raise KeyboardInterrupt
    ds = load_dataset(root)
    assert len(ds.episodes) == 2
    assert_same(ds.episodes[0], old[0])
    assert_same(ds.episodes[1], old[1])
    assert not [p for p in tmp_path.iterdir() if "staging" in p.name]


def test_second_writer_is_locked_out(tmp_path: Path) -> None:
    root = tmp_path / "demos"
    with DatasetWriter(root), pytest.raises(UserError, match="another writer"):
        DatasetWriter(root, append=True)
    DatasetWriter(root, append=True).close()  # lock released on close


def test_an_episode_writes_new_files_and_rewrites_only_info_stats(tmp_path: Path) -> None:
    """Append-only: a later episode leaves every earlier data and episodes file untouched."""
    root = tmp_path / "demos"
    with DatasetWriter(root) as w:
        w.add_episode(demo_record(1), demo_meta(1))
        w.add_episode(demo_record(2), demo_meta(2))
        before = {p: (p.stat().st_ino, p.read_bytes()) for p in root.rglob("*.parquet")}
        w.add_episode(demo_record(3), demo_meta(3))
    after = {p: (p.stat().st_ino, p.read_bytes()) for p in root.rglob("*.parquet")}
    assert {p: after[p] for p in before} == before  # same inode, same bytes
    new = sorted(p.relative_to(root).as_posix() for p in set(after) - set(before))
    assert new == ["data/chunk-000/file-002.parquet", "meta/episodes/chunk-000/file-002.parquet"]
    assert json.loads((root / "meta/info.json").read_text())["total_episodes"] == 3


def test_a_dataset_with_one_episodes_file_is_read_and_appended_to(tmp_path: Path) -> None:
    """Datasets written before the one-file-per-episode index: every row in file-000."""
    root = tmp_path / "demos"
    records = write(root, [1, 2])
    files = sorted((root / "meta/episodes").rglob("*.parquet"))
    table = pa.concat_tables([pq.read_table(f) for f in files])
    for f in files:
        f.unlink()
    pq.write_table(table.set_column(table.schema.get_field_index("meta/episodes/file_index"),
                                    "meta/episodes/file_index", pa.array([0, 0], pa.int64())),
                   root / "meta/episodes/chunk-000/file-000.parquet")  # fmt: skip
    assert len(load_dataset(root).episodes) == 2
    records += write(root, [3], append=True)
    ds = load_dataset(root)
    assert [e.meta["seed"] for e in ds.episodes] == [1, 2, 3]
    for ep, rec in zip(ds.episodes, records, strict=True):
        assert_same(ep, rec)
    assert (root / "meta/episodes/chunk-000/file-002.parquet").is_file()
