"""Atomic file writes: a reader never sees a half-written file, a crash never loses the old one."""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path in the same folder; on success rename it onto ``path``.

    On an exception (including KeyboardInterrupt) the temporary file is removed and
    ``path`` is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        with open(tmp_path, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp_path, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def safetensors_bytes(tensors: dict[str, Any], metadata: dict[str, str] | None = None) -> bytes:
    """``safetensors.torch.save(tensors, metadata)`` with its metadata in sorted key order.

    safetensors (0.8.0) writes the metadata from a hash map whose order changes from call to
    call, so equal tensors would give files that differ in bytes and in hash (a checkpoint's
    content key). The header is rewritten with the metadata's keys sorted: the same keys and
    values, so the same length and the same data offsets.
    """
    from safetensors.torch import save

    blob = save(tensors, metadata=metadata)
    n = int.from_bytes(blob[:8], "little")
    header = json.loads(blob[8 : 8 + n])
    if not header.get("__metadata__"):
        return blob
    header["__metadata__"] = dict(sorted(header["__metadata__"].items()))
    text = json.dumps(header, separators=(",", ":"), ensure_ascii=False).encode()
    if len(text) > n:  # (cannot happen for the same keys and values; keep the library's bytes)
        return blob
    return blob[:8] + text + b" " * (n - len(text)) + blob[8 + n :]


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def write_json_atomic(path: str | os.PathLike[str], obj: Any, indent: int | None = 2) -> None:
    """Write ``obj`` as JSON to ``path`` atomically (numpy values allowed); ``indent=None``:
    one line, with the C encoder (several times faster for large objects)."""
    text = json.dumps(obj, indent=indent, default=_json_default, allow_nan=False)
    write_bytes_atomic(path, (text + "\n").encode())


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one step (Linux ``renameat2(RENAME_EXCHANGE)``); False where unsupported."""
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    return renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0


def _old_of(path: Path) -> Path:
    return path.with_name(f".{path.name}.old")


def recover_dir(path: str | os.PathLike[str]) -> Path:
    """Put back a folder that a kill between the two renames of :func:`atomic_dir` left aside.

    Only where ``renameat2`` is missing does :func:`atomic_dir` replace a folder in two steps
    (old aside, new in); a SIGKILL between them leaves ``.NAME.old`` and no ``NAME``. This
    renames it back; it is called before every replacement and by readers of checkpoints.
    """
    path = Path(path)
    old = _old_of(path)
    if old.is_dir() and not path.exists():
        os.replace(old, path)
    return path


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike[str], marker: str | None = None) -> Iterator[Path]:
    """Yield a temporary folder beside ``path``; on success it replaces ``path``.

    Used for artefacts made of several files (a checkpoint, an episode's outputs):
    either the complete folder appears or nothing does. An existing ``path`` is swapped
    with the new folder in one atomic step (``renameat2(RENAME_EXCHANGE)`` on Linux) and
    removed only after that, so a reader or a SIGKILL at any moment finds the old folder
    or the new one, complete. ``marker`` (a kind such as ``"run"``) marks the new folder as
    this tool's (:func:`write_marker`), so a later ``--overwrite`` may replace it.
    """
    path = recover_dir(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        yield tmp
        if marker is not None:
            write_marker(tmp, marker)
        if path.exists() and _exchange(tmp, path):
            shutil.rmtree(tmp)  # tmp now holds the old folder
        elif path.exists():
            old = _old_of(path)
            if old.exists():
                shutil.rmtree(old)
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


#: File that marks a folder as made by this tool; ``--overwrite`` replaces only such folders.
MARKER_FILE = ".bilateral-il.json"


def write_marker(folder: str | os.PathLike[str], kind: str) -> None:
    """Mark ``folder`` as a ``kind`` output of bilateral-il (teleop, run, train, dataset, …)."""
    from bilateral_il import __version__

    path = Path(folder) / MARKER_FILE
    if not path.is_file():
        write_json_atomic(path, {"tool": "bilateral-il", "kind": kind, "version": __version__})


def read_marker(folder: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The marker of ``folder`` (``{"tool", "kind", "version"}``), or None if it has none."""
    path = Path(folder) / MARKER_FILE
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("tool") == "bilateral-il" else None


def check_replaceable(folder: str | os.PathLike[str], what: str = "output", kind: str | None = None) -> None:
    """Refuse (UserError) to replace a non-empty ``folder`` that this tool did not make, or
    (with ``kind``) one it made as another kind of output (a dataset, a checkpoint, ...)."""
    from bilateral_il.errors import UserError

    folder = Path(folder)
    if not (folder.is_dir() and any(folder.iterdir())):
        return
    marker = read_marker(folder)
    if marker is None:
        raise UserError(
            f"{what} {folder} was not made by bilateral-il (no {MARKER_FILE}); refusing to replace it, "
            "choose another folder or remove it yourself"
        )
    if kind is not None and marker.get("kind") != kind:
        raise UserError(
            f"{what} {folder} is a bilateral-il {marker.get('kind')!r} folder, not a {kind!r} one; "
            "refusing to replace it, choose another folder"
        )


# --------------------------------------------------------------------------- locks and inputs

#: Locks this process holds: lock file -> fd; released by :func:`release_lock(s) <release_locks>`.
_LOCKS: dict[str, int] = {}


def lock_path(folder: str | os.PathLike[str]) -> Path:
    """The lock file of ``folder``: ``.NAME.lock`` beside it (the one every writer takes)."""
    folder = Path(folder).absolute()
    return folder.parent / f".{folder.name}.lock"


def acquire_lock(folder: str | os.PathLike[str], what: str = "output") -> str:
    """Take the exclusive lock of ``folder`` (``fcntl.flock`` on :func:`lock_path`), or refuse
    (UserError) when another writer (another process, or another writer in this one) holds it;
    returns the key for :func:`release_lock`. The lock goes with the process, so a killed
    writer leaves none."""
    from bilateral_il.errors import UserError

    lock = lock_path(folder)
    key = str(lock)
    busy = UserError(
        f"{folder}: another writer is using this {what} (bilateral-il running on it); "
        "wait for it to finish or choose another folder"
    )
    if key in _LOCKS:
        raise busy
    try:
        lock.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
    except OSError as exc:
        raise UserError(f"cannot write {what} {folder}: {exc.strerror or exc}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise busy from None
    _LOCKS[key] = fd
    return key


def release_lock(key: str) -> None:
    """Give back a lock taken by :func:`acquire_lock`."""
    fd = _LOCKS.pop(key, None)
    if fd is not None:
        with contextlib.suppress(OSError):
            fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


def release_locks() -> None:
    """Give back every lock this process holds (the CLI does, at the end of each command)."""
    for key in list(_LOCKS):
        release_lock(key)


def _within(inner: Path, outer: Path) -> bool:
    return inner == outer or outer in inner.parents


def check_apart(out: str | os.PathLike[str], inputs: dict[str, Any], what: str = "--out") -> None:
    """Refuse (UserError) an output that is, holds or lies inside one of ``inputs``
    (option name -> path, None skipped): a command never writes over what it reads."""
    from bilateral_il.errors import UserError

    o = Path(out).resolve()
    for name, path in inputs.items():
        if path in (None, ""):
            continue
        i = Path(path).resolve()
        if _within(o, i) or _within(i, o):
            rel = "is" if o == i else ("lies inside" if _within(o, i) else "contains")
            raise UserError(
                f"{what} {out} {rel} the input {name} {path}; a command never writes over what it "
                "reads: choose another output folder"
            )


def check_inside(root: str | os.PathLike[str], what: str = "dataset") -> None:
    """Refuse (UserError) a symbolic link in ``root``'s tree that leads out of ``root``: every
    path of a dataset or checkpoint resolves inside it (so a writer never writes elsewhere)."""
    from bilateral_il.errors import UserError

    root = Path(root)
    if root.is_symlink():
        return  # the folder itself may be reached through a link; its contents may not leave it
    base = root.resolve()
    for top, dirs, files in os.walk(root):
        for name in dirs + files:
            p = Path(top) / name
            if p.is_symlink():
                target = p.resolve()
                if not _within(target, base):
                    raise UserError(
                        f"{what} {root}: {p.relative_to(root)} is a symbolic link to {target}, outside "
                        f"the {what}; refusing to follow it (replace the link with the files)"
                    )


def os_error_line(exc: OSError) -> str | None:
    """One line for an OSError a user's machine causes (disk full, permissions, read-only
    file system, quota), or None for others (a bug: the traceback stays)."""
    codes = {errno.ENOSPC: "no space left on the device", errno.EDQUOT: "disk quota exceeded",
             errno.EACCES: "permission denied", errno.EPERM: "operation not permitted",
             errno.EROFS: "read-only file system", errno.EMFILE: "too many open files",
             errno.ENAMETOOLONG: "file name too long", errno.EIO: "input/output error"}  # fmt: skip
    what = codes.get(exc.errno)
    if what is None:
        return None
    where = f": {exc.filename}" if exc.filename else ""
    return f"{what}{where}; nothing already on disk was lost (free space or fix the permissions, then rerun)"


# --------------------------------------------------------------------------- content hashes


def content_key(obj: Any) -> str:
    """sha256 of the canonical JSON of ``obj``: the identity of a stage's inputs."""
    text = json.dumps(obj, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def folder_files(root: str | os.PathLike[str]) -> list[str]:
    """The files of a folder that make its content: relative POSIX paths, sorted.

    Every path with a part that starts with ``.`` is left out: the temporary files and
    folders of an atomic write (``.name.*.tmp``) and :data:`MARKER_FILE`, which says who
    made the folder, not what it holds. :func:`tree_hash`, :func:`files_hash` and
    ``scaling.executors.pack_dir`` all use this one rule.
    """
    root = Path(root)
    rels = (f.relative_to(root) for f in root.rglob("*") if f.is_file())
    kept = (r.as_posix() for r in rels if not any(part.startswith(".") for part in r.parts))
    return sorted(kept, key=_path_order)


def _path_order(rel: str) -> list[str]:
    """Sort key: folder by folder (``a/b`` before ``a.b``), as ``sorted()`` orders Paths."""
    return rel.split("/")


def tree_hash(root: str | os.PathLike[str]) -> str:
    """sha256 over the :func:`folder_files` of ``root`` (relative path, NUL, bytes), in sorted order.

    Read in blocks, so a large dataset is hashed without holding it in memory; equal to
    :func:`files_hash` of the same folder packed into memory.
    """
    root = Path(root)
    h = hashlib.sha256()
    for rel in folder_files(root):
        h.update(rel.encode() + b"\0")
        with open(root / rel, "rb") as fh:
            for block in iter(lambda fh=fh: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def files_hash(files: dict[str, bytes]) -> str:
    """:func:`tree_hash` of a folder held in memory (relative POSIX path -> bytes)."""
    h = hashlib.sha256()
    for rel in sorted(files, key=_path_order):
        h.update(rel.encode() + b"\0")
        h.update(files[rel])
    return h.hexdigest()


def read_keyed_json(path: str | os.PathLike[str]) -> tuple[str | None, Any]:
    """``(key, payload)`` of a stage's keyed result file; ``(None, None)`` if absent or unreadable."""
    try:
        d = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None, None
    return (d.get("key"), d) if isinstance(d, dict) else (None, None)
