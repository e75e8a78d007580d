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

import json
import math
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
EPISODES_FILE = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = EPISODES_FILE.format(chunk_index=0, file_index=0)  # the first episode's row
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

#: Columns LeRobot's own recorder (``lerobot-record`` with our plugins) stores as float32;
#: the reader gives them as float64 like every column (docs/lerobot.md).
FLOAT32_ALLOWED = frozenset({"observation.state", "action"})

#: Columns whose values may be NaN (autonomous runs: no prediction before the first one).
NAN_ALLOWED = frozenset({"prediction.slave", "prediction.master"})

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


def episodes_path(episode_file: int) -> str:
    """Relative path of the episodes file (one row) of the ``episode_file``-th data file."""
    chunk, file = divmod(episode_file, CHUNKS_SIZE)
    return EPISODES_FILE.format(chunk_index=chunk, file_index=file)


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
            "layout": "one episode per data file and one row per episodes file "
            "(meta/episodes/chunk-CCC/file-FFF.parquet, numbered as the data file), each "
            "written once, atomically; the episodes files are the source of truth",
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


def frame_columns(
    record: dict[str, np.ndarray],
    features: dict[str, dict[str, Any]],
    *,
    episode_index: int,
    global_start: int,
    task_index: int,
) -> dict[str, np.ndarray]:
    """Every column of one episode's data file as numpy: the record's, then LeRobot's index columns."""
    n = len(next(iter(record.values())))
    frame = np.arange(n, dtype=np.int64)
    defaults = {
        "timestamp": (frame / FPS).astype(np.float32),
        "frame_index": frame,
        "episode_index": np.full(n, episode_index, dtype=np.int64),
        "index": frame + global_start,
        "task_index": np.full(n, task_index, dtype=np.int64),
    }
    return {
        name: defaults[name] if name in defaults else np.ascontiguousarray(record[name], dtype=np.float64)
        for name in features
    }


_NUMPY_OF = {pa.float64(): np.float64, pa.float32(): np.float32, pa.int64(): np.int64}


def _numeric_array(values: np.ndarray, typ: pa.DataType) -> pa.Array:
    """A numpy vector as an Arrow array without a copy (and without pyarrow's pandas probe)."""
    values = np.ascontiguousarray(values, dtype=_NUMPY_OF[typ])
    return pa.Array.from_buffers(typ, len(values), [None, pa.py_buffer(values)])


def data_table(columns: dict[str, np.ndarray], features: dict[str, dict[str, Any]]) -> pa.Table:
    """The Arrow table of one episode (``T`` rows) in LeRobot's data-file layout.

    ``columns``: :func:`frame_columns`.
    """
    arrays = []
    for name, ft in features.items():
        typ = arrow_type(ft)
        values = columns[name]
        if pa.types.is_fixed_size_list(typ):
            flat = _numeric_array(values.reshape(-1), typ.value_type)
            arrays.append(pa.FixedSizeListArray.from_arrays(flat, typ.list_size))
        else:
            arrays.append(_numeric_array(values.reshape(-1), typ))
    return pa.Table.from_arrays(arrays, schema=data_schema(features))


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
