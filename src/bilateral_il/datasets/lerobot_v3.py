"""The LeRobot v3.0 layout: paths, ``meta/info.json`` features, Arrow schemas and stats.

Everything here is pure (no file system): the writer and the reader share it so the
two cannot drift apart. The layout follows ``lerobot.datasets.utils`` of LeRobot 0.4.4
(``CODEBASE_VERSION = "v3.0"``):

- a feature of shape ``(1,)`` is stored as a scalar column (``datasets.Value``);
- a feature of shape ``(k,)`` is stored as ``fixed_size_list<float64>[k]``
  (``datasets.Sequence(length=k)``), so float64 values round-trip bit for bit;
- ``timestamp`` is float32, ``frame_index``/``episode_index``/``index``/``task_index``
  are int64, as in LeRobot's ``DEFAULT_FEATURES``.
"""

from __future__ import annotations

import contextlib
import json
import math
import warnings
from collections.abc import Iterator
from typing import Any

import numpy as np
import pyarrow as pa

from bilateral_il import __version__
from bilateral_il.signals import COLUMNS, CONTROL_PERIOD_S

CODEBASE_VERSION = "v3.0"
FPS = round(1.0 / CONTROL_PERIOD_S)  # 1000
ROBOT_TYPE = "touch_bilateral_pair"
DEFAULT_TASK = "draw arcs through A and B"

CHUNKS_SIZE = 1000  # files per chunk folder, as LeRobot's DEFAULT_CHUNK_SIZE
DATA_FILES_SIZE_IN_MB = 100
VIDEO_FILES_SIZE_IN_MB = 200

INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_DIR = "meta/episodes"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
DATA_DIR = "data"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"

#: LeRobot's standard per-frame columns (``lerobot.datasets.utils.DEFAULT_FEATURES``).
DEFAULT_FEATURES: dict[str, dict[str, Any]] = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}

#: Columns whose values may be NaN (autonomous runs: no prediction before the first one).
NAN_ALLOWED = frozenset({"prediction.slave", "prediction.master"})

#: Quantiles LeRobot 0.4.4 stores beside min/max/mean/std/count.
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}

#: Required columns of ``meta/episodes/*.parquet`` (LeRobot's own, then ours).
EPISODE_INDEX_COLUMNS = (
    "episode_index",
    "tasks",
    "length",
    "data/chunk_index",
    "data/file_index",
    "dataset_from_index",
    "dataset_to_index",
    "meta/episodes/chunk_index",
    "meta/episodes/file_index",
)
EPISODE_META_COLUMNS = ("paper_height_mm", "seed", "package_version", "meta_json")


def data_path(episode_file: int) -> str:
    """Relative path of the ``episode_file``-th data file (one episode per file)."""
    chunk, file = divmod(episode_file, CHUNKS_SIZE)
    return DATA_PATH.format(chunk_index=chunk, file_index=file)


def data_location(episode_file: int) -> tuple[int, int]:
    """``(chunk_index, file_index)`` of the ``episode_file``-th data file."""
    return divmod(episode_file, CHUNKS_SIZE)


def column_feature(name: str) -> dict[str, Any]:
    """The ``meta/info.json`` feature entry of a recorded column of :data:`COLUMNS`."""
    col = COLUMNS[name]
    return {"dtype": "float64", "shape": list(col.shape), "names": list(col.names)}


def make_features(columns: list[str]) -> dict[str, dict[str, Any]]:
    """Features for ``columns`` in :data:`COLUMNS` storage order, then LeRobot's defaults."""
    ordered = [c for c in COLUMNS if c in columns]
    features = {c: column_feature(c) for c in ordered}
    features.update({k: dict(v) for k, v in DEFAULT_FEATURES.items()})
    return features


def make_info(features: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """A fresh ``meta/info.json`` (no episodes yet), as ``create_empty_dataset_info`` writes."""
    return {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": ROBOT_TYPE,
        "total_episodes": 0,
        "total_frames": 0,
        "total_tasks": 0,
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILES_SIZE_IN_MB,
        "video_files_size_in_mb": VIDEO_FILES_SIZE_IN_MB,
        "fps": FPS,
        "splits": {},
        "data_path": DATA_PATH,
        "video_path": None,
        "features": features,
        "bilateral_il": {
            "package_version": __version__,
            "layout": "one episode per data file; meta/episodes/chunk-000/file-000.parquet "
            "is rewritten atomically after each episode and is the source of truth",
        },
    }


def recorded_columns(features: dict[str, dict[str, Any]]) -> list[str]:
    """The recorded (non-LeRobot-default) column names of ``features``, in order."""
    return [k for k in features if k not in DEFAULT_FEATURES]


def arrow_type(feature: dict[str, Any]) -> pa.DataType:
    """Arrow type LeRobot's reader expects for a feature entry."""
    base = pa.from_numpy_dtype(np.dtype(feature["dtype"]))
    shape = tuple(feature["shape"])
    if shape == (1,):
        return base
    if len(shape) != 1:
        raise ValueError(f"only 1-d features are supported, got shape {shape}")
    return pa.list_(base, shape[0])


def data_schema(features: dict[str, dict[str, Any]]) -> pa.Schema:
    """Schema of a data file for ``features``."""
    return pa.schema([pa.field(k, arrow_type(v), nullable=False) for k, v in features.items()])


def data_table(
    record: dict[str, np.ndarray],
    features: dict[str, dict[str, Any]],
    *,
    episode_index: int,
    global_start: int,
    task_index: int,
) -> pa.Table:
    """The Arrow table of one episode (``T`` rows) in LeRobot's data-file layout."""
    n = len(next(iter(record.values())))
    frame = np.arange(n, dtype=np.int64)
    defaults = {
        "timestamp": (frame / FPS).astype(np.float32),
        "frame_index": frame,
        "episode_index": np.full(n, episode_index, dtype=np.int64),
        "index": frame + global_start,
        "task_index": np.full(n, task_index, dtype=np.int64),
    }
    arrays = []
    for name, ft in features.items():
        if name in defaults:
            arrays.append(pa.array(defaults[name], type=arrow_type(ft)))
            continue
        values = np.ascontiguousarray(record[name], dtype=np.float64)
        if tuple(ft["shape"]) == (1,):
            arrays.append(pa.array(values.reshape(n), type=pa.float64()))
        else:
            flat = pa.array(values.reshape(-1), type=pa.float64())
            arrays.append(pa.FixedSizeListArray.from_arrays(flat, ft["shape"][0]))
    return pa.Table.from_arrays(arrays, schema=data_schema(features))


def _nan_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """Per-channel stats over the finite values of ``values`` ``(T, k)``."""
    with _quiet_nan():
        if np.isnan(values).any():
            quantiles = {k: np.nanquantile(values, q, axis=0) for k, q in QUANTILES.items()}
        else:  # the same values as nanquantile (one partition per column), 10x faster
            q = np.quantile(values, list(QUANTILES.values()), axis=0)  # (5, k)
            quantiles = dict(zip(QUANTILES, q, strict=True))
        return {
            "min": np.nanmin(values, axis=0),
            "max": np.nanmax(values, axis=0),
            "mean": np.nanmean(values, axis=0),
            "std": np.nanstd(values, axis=0),
            **quantiles,
        }


@contextlib.contextmanager
def _quiet_nan() -> Iterator[None]:
    """Silence numpy's 'All-NaN slice' warnings inside the nan-aware reductions."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        yield


def episode_stats(table: pa.Table, features: dict[str, dict[str, Any]]) -> dict[str, dict[str, np.ndarray]]:
    """LeRobot-style stats of one episode: per feature min/max/mean/std/count/quantiles.

    Each value has the feature's shape (``(1,)`` for scalars); ``count`` is ``[T]``.
    NaN (allowed in prediction columns) is left out of the reductions.
    """
    out: dict[str, dict[str, np.ndarray]] = {}
    n = table.num_rows
    for name, ft in features.items():
        values = column_values(table.column(name), ft).astype(np.float64)
        stats = _nan_stats(values)
        stats["count"] = np.array([n], dtype=np.int64)
        out[name] = stats
    return out


def aggregate_stats(stats_list: list[dict[str, dict[str, np.ndarray]]]) -> dict[str, dict]:
    """Combine per-episode stats as ``lerobot.datasets.compute_stats.aggregate_stats`` does."""
    out: dict[str, dict[str, np.ndarray]] = {}
    keys = [k for k in stats_list[0]] if stats_list else []
    for key in keys:
        items = [s[key] for s in stats_list if key in s]
        counts = np.stack([np.asarray(s["count"], dtype=np.float64) for s in items])  # (E, 1)
        means = np.stack([s["mean"] for s in items])
        var = np.stack([s["std"] ** 2 for s in items])
        total = counts.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"), _quiet_nan():
            mean = np.nansum(means * counts, axis=0) / total
            variance = np.nansum((var + (means - mean) ** 2) * counts, axis=0) / total
            agg = {
                "min": np.nanmin(np.stack([s["min"] for s in items]), axis=0),
                "max": np.nanmax(np.stack([s["max"] for s in items]), axis=0),
                "mean": mean,
                "std": np.sqrt(variance),
                "count": total.astype(np.int64),
            }
            for q in QUANTILES:
                agg[q] = np.nansum(np.stack([s[q] for s in items]) * counts, axis=0) / total
        out[key] = agg
    return out


def stats_to_json(stats: dict[str, dict[str, np.ndarray]]) -> dict[str, dict[str, list]]:
    """Stats as JSON lists; a value with no finite data becomes ``null``."""

    def clean(v: np.ndarray) -> list:
        return [
            None if isinstance(x, float) and not math.isfinite(x) else x
            for x in np.asarray(v).reshape(-1).tolist()
        ]

    return {k: {s: clean(v) for s, v in d.items()} for k, d in stats.items()}


def stats_columns(stats: dict[str, dict[str, np.ndarray]]) -> dict[str, list[float]]:
    """Flatten episode stats to ``stats/<feature>/<stat>`` columns (LeRobot's episodes file)."""
    return {
        f"stats/{k}/{s}": np.asarray(v, dtype=np.float64).reshape(-1).tolist()
        for k, d in stats.items()
        for s, v in d.items()
    }


def stats_from_row(row: dict[str, Any], features: dict[str, dict[str, Any]]) -> dict:
    """Inverse of :func:`stats_columns` for one episodes-file row."""
    out: dict[str, dict[str, np.ndarray]] = {}
    for key in features:
        d = {}
        for s in ("min", "max", "mean", "std", "count", *QUANTILES):
            v = row.get(f"stats/{key}/{s}")
            if v is None:
                break
            d[s] = np.asarray(v, dtype=np.float64)
        else:
            out[key] = d
    return out


def column_values(column: pa.ChunkedArray | pa.Array, feature: dict[str, Any]) -> np.ndarray:
    """A data-file column as a ``(T, k)`` numpy array (no copy of the float64 bits)."""
    if isinstance(column, pa.ChunkedArray):
        column = column.combine_chunks()
    shape = tuple(feature["shape"])
    if pa.types.is_fixed_size_list(column.type) or pa.types.is_list(column.type):
        flat = column.flatten().to_numpy(zero_copy_only=False)
        return flat.reshape(len(column), shape[0] if len(column) else 0)
    return column.to_numpy(zero_copy_only=False).reshape(-1, 1)


def json_safe(obj: Any) -> Any:
    """``obj`` with numpy values made plain and non-finite floats made ``None``."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, np.generic):
        return json_safe(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if obj is None or isinstance(obj, bool | int | float | str):
        return obj
    return str(obj)


def meta_to_json(meta: dict[str, Any]) -> str:
    """Episode metadata as compact, strict JSON (NaN/inf become null)."""
    return json.dumps(json_safe(meta), separators=(",", ":"), allow_nan=False)


def tasks_table(tasks: list[str]) -> pa.Table:
    """``meta/tasks.parquet`` as pandas writes LeRobot's task DataFrame (index = task)."""
    table = pa.table(
        {
            "task_index": pa.array(range(len(tasks)), type=pa.int64()),
            "__index_level_0__": pa.array(tasks, type=pa.string()),
        }
    )
    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": {"encoding": "UTF-8"},
            }
        ],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {
                "name": None,
                "field_name": "__index_level_0__",
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
        "attributes": {},
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    return table.replace_schema_metadata({"pandas": json.dumps(pandas_meta)})
