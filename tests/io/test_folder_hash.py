"""One folder hash: the stages' reuse keys (tree_hash) and the Ray input cache (files_hash)."""

from __future__ import annotations

import hashlib

from bilateral_il.io import MARKER_FILE, files_hash, folder_files, tree_hash, write_marker
from bilateral_il.scaling.executors import pack_dir


def _folder(root):
    (root / "meta" / "episodes").mkdir(parents=True)
    (root / "meta" / "info.json").write_text('{"fps": 1000}')
    (root / "meta" / "episodes" / "file-000.parquet").write_bytes(bytes(range(256)) * 5)
    (root / "meta.json").write_text("{}")  # "meta.json" sorts after the folder "meta/"
    (root / ".data.123.tmp").write_bytes(b"half-written")  # an atomic write in progress
    (root / ".tmp-dir").mkdir()
    (root / ".tmp-dir" / "x.bin").write_bytes(b"inside a temporary folder")
    write_marker(root, "dataset")
    return root


def test_dot_files_and_folders_are_not_content(tmp_path):
    root = _folder(tmp_path / "a")
    assert (root / MARKER_FILE).is_file()
    assert folder_files(root) == ["meta/episodes/file-000.parquet", "meta/info.json", "meta.json"]
    before = tree_hash(root)
    (root / ".tmp-dir" / "x.bin").write_bytes(b"changed")
    (root / MARKER_FILE).write_text("{}")
    assert tree_hash(root) == before
    (root / "meta" / "info.json").write_text('{"fps": 999}')
    assert tree_hash(root) != before


def test_tree_hash_equals_files_hash_of_the_packed_folder(tmp_path):
    root = _folder(tmp_path / "a")
    assert tree_hash(root) == files_hash(pack_dir(root))


def test_tree_hash_keeps_the_digest_of_existing_run_folders(tmp_path):
    """The formula the reproduce folders on disk were keyed with: path, NUL, bytes, Path order."""
    root = _folder(tmp_path / "a")
    h = hashlib.sha256()
    for f in sorted(p for p in root.rglob("*") if p.is_file() and not p.name.startswith(".")):
        if any(part.startswith(".") for part in f.relative_to(root).parts):
            continue  # the one difference: files inside dot folders (in-progress writes)
        h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes())
    assert tree_hash(root) == h.hexdigest()
