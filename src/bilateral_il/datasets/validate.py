"""Checks of a dataset on disk; each raises one :class:`UserError` naming the file and field.

Messages read ``<file relative to the dataset root>: <what is wrong>``, for example
``data/chunk-000/file-000.parquet: column 'action' has shape (8,), expected (9,)``.
The first problem found is reported; nothing is repaired.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from bilateral_il.datasets import lerobot_v3 as v3
from bilateral_il.errors import UserError
from bilateral_il.signals import COLUMNS


def _first_line(exc: BaseException, limit: int = 160) -> str:
    text = str(exc).strip().splitlines()
    line = text[0] if text else type(exc).__name__
    return line if len(line) <= limit else line[: limit - 3] + "..."


def _shape(shape: Any) -> str:
    return str(tuple(shape))


def read_json_file(root: Path, rel: str) -> Any:
    """Parse ``root/rel`` as JSON, or raise a one-line UserError."""
    path = root / rel
    if not path.is_file():
        raise UserError(f"{rel}: file is missing")
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UserError(f"{rel}: not valid JSON ({_first_line(exc)})") from None


def read_parquet_file(root: Path, rel: str) -> pa.Table:
    """Read ``root/rel`` as a parquet table, or raise a one-line UserError."""
    path = root / rel
    if not path.is_file():
        raise UserError(f"{rel}: file is missing")
    try:
        table = pq.read_table(path)
        table.column_names  # noqa: B018 -- decoded lazily: a damaged name raises here, not later
        table.validate(full=True)  # string columns valid UTF-8, offsets inside their buffers
        return table
    except (pa.ArrowException, OSError, ValueError) as exc:  # UnicodeDecodeError is a ValueError
        raise UserError(
            f"{rel}: cannot read parquet ({_first_line(exc)}); the file is truncated or corrupt"
        ) from None


def check_info(info: Any) -> dict[str, Any]:
    """Check ``meta/info.json``: version, fps, data path and every feature's dtype/shape/names."""
    rel = v3.INFO_PATH
    if not isinstance(info, dict):
        raise UserError(f"{rel}: expected a JSON object, got {type(info).__name__}")
    for key in ("codebase_version", "fps", "features", "data_path"):
        if key not in info:
            raise UserError(f"{rel}: field '{key}' is missing")
    if info["codebase_version"] != v3.CODEBASE_VERSION:
        raise UserError(
            f"{rel}: field 'codebase_version' is {info['codebase_version']!r}, "
            f"expected {v3.CODEBASE_VERSION!r}"
        )
    fps = info["fps"]
    if isinstance(fps, bool) or not isinstance(fps, int) or not 1 <= fps <= v3.FPS or v3.FPS % fps:
        raise UserError(f"{rel}: field 'fps' is {fps!r}, expected {v3.FPS} (ours) or a divisor of it "
                        "(a lerobot-record recording at e.g. 50 fps; docs/lerobot.md)")  # fmt: skip
    if info["data_path"] != v3.DATA_PATH:
        raise UserError(f"{rel}: field 'data_path' is {info['data_path']!r}, expected {v3.DATA_PATH!r}")
    features = info["features"]
    if not isinstance(features, dict) or not features:
        raise UserError(f"{rel}: field 'features' must be a non-empty object")
    for name, ft in features.items():
        check_feature(name, ft)
    for name in v3.DEFAULT_FEATURES:
        if name not in features:
            raise UserError(f"{rel}: feature '{name}' is missing")
    if not v3.recorded_columns(features):
        raise UserError(f"{rel}: field 'features' holds no recorded column")
    return info


def check_feature(name: str, ft: Any) -> None:
    """Check one ``meta/info.json`` feature against :data:`bilateral_il.signals.COLUMNS`."""
    rel = v3.INFO_PATH
    if name in v3.DEFAULT_FEATURES:
        expected = v3.DEFAULT_FEATURES[name]
    elif name in COLUMNS:
        expected = v3.column_feature(name)
    else:
        raise UserError(f"{rel}: unknown feature '{name}' (not in bilateral_il.signals.COLUMNS)")
    if not isinstance(ft, dict):
        raise UserError(f"{rel}: feature '{name}' must be an object")
    for key in ("dtype", "shape", "names"):
        if key not in ft:
            raise UserError(f"{rel}: feature '{name}' has no '{key}'")
    lerobot_recorded = name in v3.FLOAT32_ALLOWED and ft["dtype"] == "float32"  # lerobot-record's dtype
    if ft["dtype"] != expected["dtype"] and not lerobot_recorded:
        raise UserError(f"{rel}: feature '{name}' has dtype {ft['dtype']!r}, expected {expected['dtype']!r}")
    shape = ft["shape"]
    if not isinstance(shape, list) or shape != list(expected["shape"]):
        shown = _shape(shape) if isinstance(shape, list) else repr(shape)[:40]
        raise UserError(f"{rel}: feature '{name}' has shape {shown}, expected {_shape(expected['shape'])}")
    names = ft["names"]
    if expected["names"] is not None and (not isinstance(names, list) or names != expected["names"]):
        raise UserError(f"{rel}: feature '{name}' has names {repr(names)[:80]}, expected {expected['names']}")


def check_episodes_table(table: pa.Table, rel: str) -> list[dict[str, Any]]:
    """Check the episodes index table; return its rows sorted by episode index."""
    for col in v3.EPISODE_INDEX_COLUMNS:
        if col not in table.column_names:
            raise UserError(f"{rel}: column '{col}' is missing")
    for col in v3.EPISODE_INDEX_COLUMNS:
        if col != "tasks" and table.column(col).null_count:
            raise UserError(f"{rel}: column '{col}' has null values")
    rows = sorted(table.to_pylist(), key=lambda r: r["episode_index"])
    start = 0
    for i, row in enumerate(rows):
        if row["episode_index"] != i:
            raise UserError(
                f"{rel}: column 'episode_index' is not 0..{len(rows) - 1} "
                f"(found {row['episode_index']} at position {i})"
            )
        if row["length"] < 1:
            raise UserError(f"{rel}: column 'length' is {row['length']} for episode {i}")
        if row["dataset_from_index"] != start or row["dataset_to_index"] != start + row["length"]:
            raise UserError(
                f"{rel}: columns 'dataset_from_index'/'dataset_to_index' of episode {i} are "
                f"{row['dataset_from_index']}..{row['dataset_to_index']}, "
                f"expected {start}..{start + row['length']}"
            )
        start += row["length"]
    return rows


def check_data_columns(
    table: pa.Table, features: dict[str, dict[str, Any]], rel: str
) -> dict[str, np.ndarray]:
    """Check a data table's columns against ``features``; return each as ``(T, k)`` numpy."""
    out: dict[str, np.ndarray] = {}
    for name, ft in features.items():
        if name not in table.column_names:
            raise UserError(f"{rel}: column '{name}' is missing")
        col = table.column(name)
        if col.null_count:
            raise UserError(f"{rel}: column '{name}' has null values")
        col = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
        expected_base = pa.from_numpy_dtype(np.dtype(ft["dtype"]))
        shape = tuple(ft["shape"])
        typ = col.type
        if pa.types.is_fixed_size_list(typ) or pa.types.is_list(typ):
            if typ.value_type != expected_base:
                raise UserError(f"{rel}: column '{name}' holds {typ.value_type}, expected {expected_base}")
            if col.flatten().null_count:
                raise UserError(f"{rel}: column '{name}' has null values")
            if pa.types.is_fixed_size_list(typ):
                got = (typ.list_size,)
            else:
                lengths = np.unique(col.value_lengths().to_numpy(zero_copy_only=False))
                if len(lengths) > 1:
                    raise UserError(
                        f"{rel}: column '{name}' has rows of different lengths "
                        f"{lengths.tolist()}, expected {shape}"
                    )
                got = (int(lengths[0]),) if len(lengths) else shape
        else:
            if typ != expected_base:
                raise UserError(f"{rel}: column '{name}' has type {typ}, expected {expected_base}")
            got = (1,)
        if got != shape:
            raise UserError(f"{rel}: column '{name}' has shape {got}, expected {shape}")
        out[name] = v3.column_values(col, ft)
    return out


def check_finite(values: np.ndarray, name: str, rel: str, *, frame0: int = 0) -> None:
    """Raise if ``values`` ``(T, k)`` holds NaN/inf (NaN only is allowed in prediction columns)."""
    bad = np.isinf(values) if name in v3.NAN_ALLOWED else ~np.isfinite(values)
    if bad.any():
        frame, channel = (int(i) for i in np.argwhere(bad)[0])
        names = COLUMNS[name].names if name in COLUMNS else ()
        label = names[channel] if channel < len(names) else str(channel)
        raise UserError(
            f"{rel}: column '{name}' has a non-finite value ({values[frame, channel]}) "
            f"at frame {frame - frame0}, channel '{label}'"
        )
