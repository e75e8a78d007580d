"""Write episodes to a LeRobot v3 dataset, one atomic commit per episode.

Design (docs/datasets.md has the long version):

- Every episode gets its own data file ``data/chunk-CCC/file-FFF.parquet`` (file number
  = episode number, 1000 files per chunk folder) and its own episodes file
  ``meta/episodes/chunk-CCC/file-FFF.parquet`` (its one row: length, indices, stats,
  metadata). Both are written once, atomically, and never appended to or rewritten: the
  episodes file's rename, after the data file is in place, is the commit. An episode's
  write cost does not grow with the dataset (the aggregate stats are merged incrementally,
  :class:`~bilateral_il.datasets.stats.RunningStats`).
- ``meta/stats.json`` and ``meta/info.json`` follow; a reader trusts ``meta/episodes``.
- The first episode of a new dataset is written into a hidden staging folder beside
  ``root`` which is then renamed onto ``root``: a dataset folder exists only once it holds
  a complete episode.
- An overwritten dataset is built whole in the staging folder and swapped in (one
  ``renameat2`` exchange) when the writer closes without an error: until then, and for
  good if the writer is interrupted or killed, the old dataset stays as it was.
- A lock file ``.<name>.lock`` beside ``root`` keeps a second writer out (the lock every
  command that writes a folder takes, :func:`bilateral_il.io.acquire_lock`).
- Every path of the dataset resolves inside it: a symbolic link that leads out of it is
  refused (:func:`bilateral_il.io.check_inside`), so an episode is never written elsewhere.
- Opening an existing dataset for appending tidies what a killed writer may have left:
  temporary files, a data file no episode names, stale info/stats.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from bilateral_il import __version__
from bilateral_il.datasets import lerobot_v3 as v3
from bilateral_il.datasets import stats as st
from bilateral_il.datasets.reader import is_dataset, read_index
from bilateral_il.errors import UserError
from bilateral_il.io import (
    _exchange,
    acquire_lock,
    atomic_path,
    check_inside,
    check_replaceable,
    release_lock,
    write_json_atomic,
    write_marker,
)
from bilateral_il.signals import COLUMNS

_HINT = "pass --overwrite to replace it or --append to add episodes to it"


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _write_parquet_atomic(path: Path, table: pa.Table) -> None:
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="snappy")


#: Data-file columns that keep parquet's page statistics (min/max): readers filter on them
#: (LeRobot's ``episodes=[...]`` pushes ``episode_index`` down). Float signals skip them.
_INDEX_COLUMNS = ["timestamp", "frame_index", "episode_index", "index", "task_index"]


def _write_frames_atomic(path: Path, table: pa.Table) -> None:
    """An episode's data file, without dictionary encoding (float signals rarely repeat, so
    trying it costs 4x the write time and makes the file larger) and with page statistics
    only on the index columns (docs/performance.md)."""
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="snappy", use_dictionary=False,
                       write_statistics=[c for c in _INDEX_COLUMNS if c in table.column_names])  # fmt: skip


def _episodes_schema(stat_names: list[str]) -> pa.Schema:
    fields = [
        pa.field("episode_index", pa.int64()),
        pa.field("tasks", pa.list_(pa.string())),
        pa.field("length", pa.int64()),
        pa.field("data/chunk_index", pa.int64()),
        pa.field("data/file_index", pa.int64()),
        pa.field("dataset_from_index", pa.int64()),
        pa.field("dataset_to_index", pa.int64()),
        pa.field("meta/episodes/chunk_index", pa.int64()),
        pa.field("meta/episodes/file_index", pa.int64()),
        pa.field("paper_height_mm", pa.float64()),
        pa.field("seed", pa.int64()),
        pa.field("package_version", pa.string()),
        pa.field("meta_json", pa.string()),
    ]
    fields += [pa.field(n, pa.list_(pa.float64())) for n in stat_names]
    return pa.schema(fields)


def check_record(record: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], int]:
    """Check an episode record; return it as ``(T, k)`` float64 arrays and ``T``.

    Raises ``ValueError`` (a caller's bug, not a user's) for unknown columns, wrong shapes,
    unequal lengths or non-finite values (NaN is allowed in prediction columns).
    """
    if not isinstance(record, dict) or not record:
        raise ValueError("record must be a non-empty dict of column name -> (T, k) array")
    out: dict[str, np.ndarray] = {}
    length = None
    for name, values in record.items():
        if name not in COLUMNS:
            raise ValueError(f"record column {name!r} is not in bilateral_il.signals.COLUMNS")
        arr = np.asarray(values)
        if not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
            raise ValueError(f"record column {name!r} has dtype {arr.dtype}, expected float64")
        shape = COLUMNS[name].shape
        if arr.ndim == 1 and shape == (1,):
            arr = arr[:, None]
        if arr.ndim != 2 or arr.shape[1:] != shape:
            raise ValueError(f"record column {name!r} has shape {arr.shape}, expected (T, {shape[0]})")
        if length is None:
            length = arr.shape[0]
        elif arr.shape[0] != length:
            raise ValueError(f"record column {name!r} has {arr.shape[0]} frames, others {length}")
        arr = np.ascontiguousarray(arr, dtype=np.float64)
        bad = np.isinf(arr) if name in v3.NAN_ALLOWED else ~np.isfinite(arr)
        if bad.any():
            frame, ch = (int(i) for i in np.argwhere(bad)[0])
            raise ValueError(
                f"record column {name!r} has a non-finite value at frame {frame}, "
                f"channel {COLUMNS[name].names[ch]!r}"
            )
        out[name] = arr
    if not length:
        raise ValueError("record has no frames")
    return out, int(length)


class DatasetWriter:
    """Write episodes to the dataset at ``root`` (LeRobot v3 layout), one commit each.

    Parameters
    ----------
    root : str or Path
        Dataset folder. It must not exist (or be empty) unless ``overwrite`` or ``append``.
    overwrite : bool
        Replace an existing dataset; the new one is built beside it and swapped in when the
        writer closes without an error (an interrupted writer leaves the old one whole).
    append : bool
        Add episodes to an existing dataset (its fps and features must match); a missing
        folder starts a new dataset.
    task_name : str, optional
        The registered task (:mod:`bilateral_il.tasks`) whose episodes these are, recorded in
        ``meta/info.json`` (``bilateral_il.task``); appending episodes of another task to a
        dataset is refused. None records no name (the arcs, for readers).

    Examples
    --------
    >>> with DatasetWriter("demos") as w:  # doctest: +SKIP
    ...     w.add_episode(record, meta)
    """

    def __init__(self, root: str | os.PathLike[str], *, overwrite: bool = False, append=False,
                 task_name: str | None = None):  # fmt: skip
        if overwrite and append:
            raise UserError("choose one of --overwrite and --append, not both")
        self.root = Path(root)
        self.task_name = task_name
        self.overwrite = bool(overwrite)
        self.append = bool(append)
        self._closed = False
        self._lock_key: str | None = None
        self._dest = self.root  # where episodes go: ``root``, or the staging folder of an overwrite
        self._staging: Path | None = None  # the new dataset of an overwrite, swapped in on close
        self._features: dict[str, dict[str, Any]] | None = None
        self._tasks: list[str] = []
        self._episodes = 0
        self._stats = st.RunningStats()
        self._total_frames = 0
        self._next_file = 0
        self._live = False  # True once ``root`` is the dataset we write to
        self._acquire_lock()
        try:
            self._open()
        except BaseException:
            self._release_lock()
            raise

    # -- opening ---------------------------------------------------------------------
    def _acquire_lock(self) -> None:
        if not str(self.root).strip():
            raise UserError("dataset: give a folder name (got '')")
        self._lock_key = acquire_lock(self.root, "dataset")

    def _release_lock(self) -> None:
        if self._lock_key is not None:
            release_lock(self._lock_key)
            self._lock_key = None

    def _open(self) -> None:
        root = self.root
        self._remove_stale_siblings()
        if root.is_symlink():
            raise UserError(f"{root}: is a symbolic link; give the dataset folder itself")
        if root.exists() and not root.is_dir():
            raise UserError(f"{root}: exists and is not a folder; choose another path")
        if root.is_dir():
            check_inside(root, "dataset")
        if is_dataset(root):
            if self.append:
                self._load_existing()
                self._live = True
                self._repair()
            elif not self.overwrite:
                raise UserError(f"{root}: a dataset already exists; {_HINT}")
            else:
                check_replaceable(root, "dataset")
            return
        if root.is_dir() and any(root.iterdir()):
            raise UserError(
                f"{root}: folder is not empty and holds no dataset ({v3.INFO_PATH}); choose another path"
            )

    def _remove_stale_siblings(self) -> None:
        """Remove staging folders of writers that died before their first commit."""
        parent = self.root.parent
        for p in parent.glob(f".{self.root.name}.staging-*"):
            shutil.rmtree(p, ignore_errors=True)
        if self.root.exists():
            for p in parent.glob(f".{self.root.name}.old-*"):
                shutil.rmtree(p, ignore_errors=True)

    def _load_existing(self) -> None:
        idx = read_index(self.root)
        if idx.info["fps"] != v3.FPS:  # the reader takes a lerobot-record recording; we append 1 kHz
            raise UserError(f"{v3.INFO_PATH}: field 'fps' is {idx.info['fps']!r}, expected {v3.FPS} "
                            "(episodes are appended at 1 kHz)")  # fmt: skip
        block = idx.info.get("bilateral_il")
        had = block.get("task") if isinstance(block, dict) else None
        if self.task_name is None:
            self.task_name = had
        elif (had or "arcs") != self.task_name:
            raise UserError(f"{self.root}: a dataset of task {had or 'arcs'!r}; episodes of task "
                            f"{self.task_name!r} go into a dataset of their own")  # fmt: skip
        self._features = idx.info["features"]
        self._tasks = list(idx.tasks)
        self._episodes = len(idx.rows)
        for r in idx.rows:
            self._stats.add(st.stats_from_row(r, self._features))
        self._total_frames = idx.rows[-1]["dataset_to_index"] if idx.rows else 0
        self._next_file = 1 + max(
            (r["data/chunk_index"] * v3.CHUNKS_SIZE + r["data/file_index"] for r in idx.rows),
            default=-1,
        )

    def _repair(self) -> None:
        """Tidy after a killed writer: temp files, uncommitted data files, stale info/stats."""
        root = self.root
        for pattern in ("data/*/.*.tmp", "meta/.*.tmp", "meta/*/*/.*.tmp"):
            for p in root.glob(pattern):
                p.unlink(missing_ok=True)
        for p in root.glob("data/chunk-*/file-*.parquet"):
            try:
                number = int(p.parent.name[6:]) * v3.CHUNKS_SIZE + int(p.stem[5:])
            except ValueError:
                continue
            if number >= self._next_file:  # written, never committed
                p.unlink()
        self._write_info_and_stats(root)

    # -- writing ---------------------------------------------------------------------
    def add_episode(self, record: dict[str, np.ndarray], meta: dict, task: str = v3.DEFAULT_TASK) -> int:
        """Commit one episode atomically and return its index.

        Parameters
        ----------
        record : dict[str, np.ndarray]
            Column name (from ``signals.COLUMNS``) -> ``(T, k)`` array; all columns share ``T``.
        meta : dict
            JSON-able episode metadata (paper height, seeds, operator, controller, ...).
        task : str
            Task description stored in ``meta/tasks.parquet``.

        Returns
        -------
        int
            The new episode's index.
        """
        if self._closed:
            raise RuntimeError("DatasetWriter is closed")
        if not isinstance(meta, dict):
            raise ValueError("meta must be a dict")
        if not isinstance(task, str) or not task:
            raise ValueError("task must be a non-empty string")
        values, length = check_record(record)
        features = v3.make_features(list(values))
        if self._features is None:
            self._features = features
        elif list(self._features) != list(features):
            have = set(v3.recorded_columns(self._features))
            got = set(values)
            raise UserError(
                f"{self.root}: episode columns differ from the dataset's "
                f"(missing {sorted(have - got)}, extra {sorted(got - have)})"
            )
        index = self._episodes
        new_task = task not in self._tasks
        if new_task:
            self._tasks.append(task)
        task_index = self._tasks.index(task)
        start = self._total_frames
        columns = v3.frame_columns(values, self._features, episode_index=index, global_start=start,
                                   task_index=task_index)  # fmt: skip
        table = v3.data_table(columns, self._features)
        stats = st.episode_stats(columns)
        chunk, file = v3.data_location(self._next_file)
        row = {
            "episode_index": index,
            "tasks": [task],
            "length": length,
            "data/chunk_index": chunk,
            "data/file_index": file,
            "dataset_from_index": self._total_frames,
            "dataset_to_index": self._total_frames + length,
            "meta/episodes/chunk_index": chunk,
            "meta/episodes/file_index": file,
            "paper_height_mm": _float_or_none(meta.get("paper_height_mm")),
            "seed": _int_or_none(meta.get("seed")),
            "package_version": str(meta.get("package_version", __version__)),
            "meta_json": v3.meta_to_json(meta),
            **st.stats_columns(stats),
        }
        schema = _episodes_schema([k for k in row if k.startswith("stats/")])
        new_row = pa.Table.from_pylist([row], schema=schema)
        try:
            self._commit(table, new_row, stats, new_task)
        except BaseException:
            if new_task:
                self._tasks.pop()
            raise
        self._episodes += 1
        self._stats.add(stats)
        self._total_frames += length
        self._next_file += 1
        self._write_info_and_stats(self._dest)
        return index

    def _commit(self, table: pa.Table, row: pa.Table, stats: st.Stats, new_task: bool) -> None:
        if self._live:
            self._write_episode_files(self._dest, table, row, new_task)
            return
        parent = self.root.parent
        staging = Path(tempfile.mkdtemp(prefix=f".{self.root.name}.staging-", dir=parent))
        try:
            self._write_episode_files(staging, table, row, True)
            first = st.RunningStats()
            first.add(stats)
            self._write_meta(staging, 1, table.num_rows, first)
            write_marker(staging, "dataset")
            _fsync_dir(staging)
            if self.root.is_dir() and is_dataset(self.root):  # overwrite: the rest goes here too
                self._staging = self._dest = staging
            else:  # new dataset (``root`` missing or an empty folder)
                os.replace(staging, self.root)
                _fsync_dir(parent)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        self._live = True

    def _swap_in(self) -> None:
        """An overwrite's end: the whole new dataset replaces the old in one step."""
        staging, self._staging, self._dest = self._staging, None, self.root
        if staging is None:
            return
        try:
            _fsync_dir(staging)
            if _exchange(staging, self.root):
                shutil.rmtree(staging, ignore_errors=True)  # staging now holds the old dataset
            else:  # no renameat2: old aside, new in (a kill between leaves .NAME.old-*/dataset)
                old = Path(tempfile.mkdtemp(prefix=f".{self.root.name}.old-", dir=self.root.parent))
                os.replace(self.root, old / "dataset")
                os.replace(staging, self.root)
                shutil.rmtree(old, ignore_errors=True)
            _fsync_dir(self.root.parent)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise

    def _write_episode_files(self, root: Path, table: pa.Table, row: pa.Table, new_task: bool) -> None:
        data = root / v3.data_path(self._next_file)
        _write_frames_atomic(data, table)
        _fsync_dir(data.parent)  # the data file's name is on disk before the commit names it
        if new_task:
            _write_parquet_atomic(root / v3.TASKS_PATH, v3.tasks_table(self._tasks))
        index = root / v3.episodes_path(self._next_file)
        _write_parquet_atomic(index, row)  # the commit
        _fsync_dir(index.parent)

    def _write_info_and_stats(self, root: Path) -> None:
        """``meta/stats.json`` and ``meta/info.json`` of the committed episodes."""
        self._write_meta(root, self._episodes, self._total_frames, self._stats)

    def _write_meta(self, root: Path, episodes: int, frames: int, stats: st.RunningStats) -> None:
        if self._features is None:
            return
        if episodes:
            write_json_atomic(root / v3.STATS_PATH, st.stats_to_json(stats.result()), indent=None)
        info = v3.make_info(self._features)
        info["total_episodes"] = episodes
        info["total_frames"] = int(frames)
        info["total_tasks"] = len(self._tasks)
        info["splits"] = {"train": f"0:{episodes}"}
        if self.task_name is not None:
            info["bilateral_il"]["task"] = self.task_name
        write_json_atomic(root / v3.INFO_PATH, info)

    # -- closing ---------------------------------------------------------------------
    def close(self, commit: bool = True) -> None:
        """Finish: stats and info are already current after each episode; an overwrite's new
        dataset replaces the old (``commit``) or is dropped (not ``commit``: the writer was
        interrupted, the old dataset stays whole); release the lock."""
        if self._closed:
            return
        self._closed = True
        try:
            if commit:
                self._swap_in()
            elif self._staging is not None:
                shutil.rmtree(self._staging, ignore_errors=True)
                self._staging = None
        finally:
            self._release_lock()

    @property
    def num_episodes(self) -> int:
        """Episodes in the dataset so far (committed ones)."""
        return self._episodes

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close(commit=exc_type is None)

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self._release_lock()


def _float_or_none(x: Any) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if np.isfinite(v) else None


def _int_or_none(x: Any) -> int | None:
    if isinstance(x, bool):
        return None
    try:
        return int(x) if x is not None and float(x) == int(x) else None
    except (TypeError, ValueError, OverflowError):
        return None
