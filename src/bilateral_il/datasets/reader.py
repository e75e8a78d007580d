"""Load a LeRobot v3 dataset into numpy, validating it on the way.

``meta/episodes/`` is the source of truth: a data file that no episode row names (left
by a writer killed between writing its data file and committing the episode) is ignored.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from bilateral_il.datasets import lerobot_v3 as v3
from bilateral_il.datasets.validate import (
    check_data_columns,
    check_episodes_table,
    check_finite,
    check_info,
    read_json_file,
    read_parquet_file,
)
from bilateral_il.errors import UserError, is_finite_number
from bilateral_il.io import check_inside


@dataclass
class Episode:
    """One recorded episode.

    Attributes
    ----------
    index : int
        Episode index in the dataset (0, 1, ...).
    columns : dict[str, np.ndarray]
        The episode record: recorded column name -> ``(T, k)`` float64, bit for bit as written.
    meta : dict
        Episode metadata as given to ``add_episode`` (JSON round trip: tuples become lists,
        NaN/inf become None).
    task : str
        The episode's task string.
    task_name : str or None
        The registered task of its dataset (``meta/info.json`` ``bilateral_il.task``;
        None where the dataset records none: :func:`bilateral_il.tasks.task_for_episodes`).
    """

    index: int
    columns: dict[str, np.ndarray]
    meta: dict[str, Any]
    task: str = v3.DEFAULT_TASK
    fps: int = v3.FPS
    """Frames per second of the dataset (1000 ours; a lerobot-record recording's, e.g. 50)."""
    task_name: str | None = None

    @property
    def length(self) -> int:
        """Number of frames ``T``."""
        return len(next(iter(self.columns.values())))

    @property
    def duration_s(self) -> float:
        """``T / fps`` in seconds."""
        return self.length / self.fps


@dataclass
class Dataset:
    """A loaded dataset: its ``meta/info.json``, tasks, stats and episodes."""

    root: Path
    info: dict[str, Any]
    episodes: list[Episode]
    tasks: list[str] = field(default_factory=list)
    stats: dict[str, Any] = field(default_factory=dict)

    @property
    def fps(self) -> int:
        """Frames per second (1000 ours; lower for a lerobot-record recording)."""
        return int(self.info["fps"])

    @property
    def columns(self) -> list[str]:
        """Recorded column names (without LeRobot's index columns), in storage order."""
        return v3.recorded_columns(self.info["features"])

    def __len__(self) -> int:
        return len(self.episodes)


@dataclass
class DatasetIndex:
    """What ``meta/`` says, without the frames (used by the writer and ``info``)."""

    root: Path
    info: dict[str, Any]
    rows: list[dict[str, Any]]
    tasks: list[str]
    episodes_table: pa.Table


def is_dataset(root: str | Path) -> bool:
    """Whether ``root`` looks like a dataset (has ``meta/info.json``)."""
    return (Path(root) / v3.INFO_PATH).is_file()


def read_tasks(root: Path) -> list[str]:
    """Task strings by task index from ``meta/tasks.parquet``."""
    rel = v3.TASKS_PATH
    table = read_parquet_file(root, rel)
    name = next((c for c in ("__index_level_0__", "task") if c in table.column_names), None)
    if name is None or "task_index" not in table.column_names:
        raise UserError(f"{rel}: columns 'task_index' and 'task' (the index) are required")
    indices = table.column("task_index").to_pylist()
    pairs = sorted(zip(indices, table.column(name).to_pylist(), strict=True))
    if [i for i, _ in pairs] != list(range(len(pairs))):
        raise UserError(f"{rel}: column 'task_index' is not 0..{len(pairs) - 1}")
    return [t for _, t in pairs]


def read_index(root: str | Path) -> DatasetIndex:
    """Read and check ``meta/`` (info, episodes, tasks) of the dataset at ``root``."""
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"{root}: no such dataset folder")
    if not is_dataset(root):
        raise UserError(f"{root}: not a dataset ({v3.INFO_PATH} is missing)")
    check_inside(root, "dataset")
    info = check_info(read_json_file(root, v3.INFO_PATH))
    paths = sorted((root / v3.EPISODES_DIR).glob("chunk-*/file-*.parquet"))
    if not paths:
        raise UserError(f"{v3.EPISODES_PATH}: file is missing")
    tables = [read_parquet_file(root, p.relative_to(root).as_posix()) for p in paths]
    rel = paths[0].relative_to(root).as_posix() if len(paths) == 1 else v3.EPISODES_DIR
    try:
        table = pa.concat_tables(tables, promote_options="default")
    except pa.ArrowException as exc:
        raise UserError(f"{v3.EPISODES_DIR}: files have different columns ({exc})") from None
    rows = check_episodes_table(table, rel)
    tasks = read_tasks(root)
    for row in rows:
        for task in row["tasks"] or []:
            if task not in tasks:
                raise UserError(
                    f"{rel}: episode {row['episode_index']} names task {task!r}, which {v3.TASKS_PATH} lacks"
                )
    return DatasetIndex(root=root, info=info, rows=rows, tasks=tasks, episodes_table=table)


def episode_meta(row: dict[str, Any], rel: str) -> dict[str, Any]:
    """The metadata dict of one episodes-file row."""
    text = row.get("meta_json")
    if text is None:
        meta: dict[str, Any] = {}
    else:
        try:
            meta = json.loads(text)
        except json.JSONDecodeError as exc:
            raise UserError(
                f"{rel}: column 'meta_json' of episode {row['episode_index']} is not valid JSON ({exc.msg})"
            ) from None
        if not isinstance(meta, dict):
            raise UserError(f"{rel}: column 'meta_json' of episode {row['episode_index']} is not an object")
        return _checked_meta(meta, row, rel)
    for key in ("paper_height_mm", "seed", "package_version"):  # no meta_json column
        if row.get(key) is not None:
            meta[key] = row[key]
    return meta


#: Fields of an episode's metadata that code reads as numbers (and never as paths).
_NUMERIC_META = ("paper_height_mm", "seed", "trial")


def _checked_meta(meta: dict[str, Any], row: dict[str, Any], rel: str) -> dict[str, Any]:
    """``meta`` with its numeric fields checked: a finite number (or null), else one line."""
    for key in _NUMERIC_META:
        v = meta.get(key)
        ok = v is None or is_finite_number(v)
        if not ok:
            shown = repr(v) if len(repr(v)) <= 40 else repr(v)[:37] + "..."
            raise UserError(
                f"{rel}: meta_json.{key} of episode {row['episode_index']} must be a number, got {shown}"
            )
    return meta


def _episode_rows(table: pa.Table, row: dict[str, Any], rel: str) -> pa.Table:
    """The rows of ``table`` that belong to the episode ``row`` describes."""
    if "episode_index" not in table.column_names:
        raise UserError(f"{rel}: column 'episode_index' is missing")
    ep = row["episode_index"]
    col = table.column("episode_index")
    if table.num_rows and pc.all(pc.equal(col, ep)).as_py():
        part = table
    else:
        part = table.filter(pc.equal(col, ep))
    if part.num_rows != row["length"]:
        raise UserError(
            f"{rel}: episode {ep} has {part.num_rows} frames, {v3.EPISODES_DIR} says {row['length']}"
        )
    return part


def _check_index_columns(values: dict[str, np.ndarray], row: dict[str, Any], rel: str) -> None:
    n = row["length"]
    ep = row["episode_index"]
    frame = np.arange(n)
    if not np.array_equal(values["frame_index"][:, 0], frame):
        raise UserError(f"{rel}: column 'frame_index' of episode {ep} is not 0..{n - 1}")
    if not np.array_equal(values["index"][:, 0], frame + row["dataset_from_index"]):
        raise UserError(
            f"{rel}: column 'index' of episode {ep} is not "
            f"{row['dataset_from_index']}..{row['dataset_to_index'] - 1}"
        )


def load_dataset(root: str | Path) -> Dataset:
    """Load and validate the dataset at ``root``.

    Parameters
    ----------
    root : str or Path
        Dataset folder (the one holding ``meta/`` and ``data/``).

    Returns
    -------
    Dataset
        Episodes in index order, each column ``(T, k)`` float64 exactly as recorded.

    Raises
    ------
    UserError
        On the first problem found (missing or corrupt file, wrong shape, non-finite value,
        wrong fps, unknown feature), naming the file and the field in one line.
    """
    idx = read_index(root)
    root = idx.root
    features = idx.info["features"]
    recorded = v3.recorded_columns(features)
    stats = read_json_file(root, v3.STATS_PATH)
    if not isinstance(stats, dict):
        raise UserError(f"{v3.STATS_PATH}: expected a JSON object")
    rel_ep = v3.EPISODES_DIR
    block = idx.info.get("bilateral_il")
    task_name = block.get("task") if isinstance(block, dict) else None
    if task_name is not None and not (isinstance(task_name, str) and task_name):
        raise UserError(f"{v3.INFO_PATH}: bilateral_il.task must be a task name, got {task_name!r}")
    episodes: list[Episode] = []
    cache: dict[str, pa.Table] = {}
    for row in idx.rows:
        rel = v3.DATA_PATH.format(chunk_index=row["data/chunk_index"], file_index=row["data/file_index"])
        if rel not in cache:
            cache.clear()  # one file in memory at a time (episodes are stored in order)
            cache[rel] = read_parquet_file(root, rel)
        part = _episode_rows(cache[rel], row, rel)
        values = check_data_columns(part, features, rel)
        _check_index_columns(values, row, rel)
        for name in recorded:
            check_finite(values[name], name, rel)
        tasks = row["tasks"] or [v3.DEFAULT_TASK]
        episodes.append(
            Episode(
                index=row["episode_index"],
                columns={name: np.array(values[name], dtype=np.float64, copy=True) for name in recorded},
                meta=episode_meta(row, rel_ep),
                task=tasks[0],
                fps=int(idx.info["fps"]),
                task_name=task_name,
            )
        )
    return Dataset(root=root, info=idx.info, episodes=episodes, tasks=idx.tasks, stats=stats)
