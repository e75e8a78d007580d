"""A generated corpus of damaged datasets and checkpoints (issue 26).

Each case damages one or two files of the tiny dataset or checkpoint: truncated, bytes
flipped (anywhere, or in the first or last 512 bytes where the parquet footer and the
safetensors header live), emptied, replaced by garbage or by another file of the folder,
deleted, a folder in its place, its whole folder deleted, or a symbolic link to a copy
outside. Reading it (``info`` through the CLI's own ``main``, then what train does with a
dataset; ``load_policy`` for a checkpoint) must give success or exit 2 with one line, never
another exception, and leave every file, the damaged ones included, as the case left them.
"""

from __future__ import annotations

import contextlib
import io as std_io
import os
import shutil
from pathlib import Path

import pytest
from fuzz_helpers import CASES, examples, load_and_use, one_line_or_success, restore, snapshot
from hypothesis import given, settings
from hypothesis import strategies as st

settings.load_profile("fuzz")

OPS = ("truncate", "flip", "empty", "garbage", "swap", "delete", "folder", "rmdir", "link-out")
#: A byte's offset: anywhere (a fraction of the size), or from the start or the end.
OFFSETS = st.one_of(
    st.floats(0, 1, exclude_max=True),
    st.integers(0, 511),
    st.integers(-512, -1),
)


def files_of(root: Path) -> list[str]:
    return sorted(rel for rel, entry in snapshot(root).items() if isinstance(entry, bytes))


@st.composite
def damages(draw, files: list[str]):
    """One or two ``(file, op, argument)``."""
    out = []
    for _ in range(draw(st.integers(1, 2))):
        rel, op = draw(st.sampled_from(files)), draw(st.sampled_from(OPS))
        arg = {
            "truncate": st.floats(0, 1, exclude_max=True),
            "flip": st.lists(st.tuples(OFFSETS, st.integers(1, 255)), min_size=1, max_size=6),
            "garbage": st.binary(max_size=64),
            "swap": st.sampled_from(files),
        }.get(op, st.none())
        out.append((rel, op, draw(arg)))
    return out


def _offset(at, n: int) -> int:
    return int(at * n) if isinstance(at, float) else at % n


def apply(root: Path, original: dict, damage, outside: Path) -> None:
    """Damage ``root`` as ``damage`` says (a file already gone is left alone)."""
    for rel, op, arg in damage:
        p = root / rel
        if not (p.is_file() and not p.is_symlink()):
            continue
        data = p.read_bytes()
        if op == "truncate":
            p.write_bytes(data[: int(len(data) * arg)])
        elif op == "flip" and data:
            buf = bytearray(data)
            for at, x in arg:
                buf[_offset(at, len(buf))] ^= x
            p.write_bytes(bytes(buf))
        elif op == "empty":
            p.write_bytes(b"")
        elif op == "garbage":
            p.write_bytes(arg)
        elif op == "swap" and isinstance(original.get(arg), bytes):
            p.write_bytes(original[arg])
        elif op == "delete":
            p.unlink()
        elif op == "folder":
            p.unlink()
            p.mkdir()
        elif op == "rmdir" and p.parent != root:
            shutil.rmtree(p.parent)
        elif op == "link-out":
            target = outside / rel.replace("/", "_")
            target.write_bytes(data)
            p.unlink()
            p.symlink_to(target)


@contextlib.contextmanager
def damaged(root: Path, damage, outside: Path):
    """``root`` damaged for the block; the block may change nothing in it or in ``outside``
    (asserted); then ``root`` is whole again."""
    original = snapshot(root)
    try:
        apply(root, original, damage, outside)
        before, before_out = snapshot(root), snapshot(outside)
        yield any(isinstance(entry, tuple) for entry in before.values())  # a link was made
        assert snapshot(root) == before, f"{root} was changed by a reader"
        assert snapshot(outside) == before_out, f"{outside} was changed by a reader"
    finally:
        restore(root, original)
        for f in outside.iterdir():
            f.unlink()


def main_gives_success_or_one_line(argv: list[str]) -> int:
    """``bilateral_il.cli.main(argv)`` in this process: 0, or 2 with one stderr line."""
    from bilateral_il.cli import main

    err = std_io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(std_io.StringIO()):
        rc = main(argv)
    lines = err.getvalue().strip().splitlines()
    if rc == 0:
        return rc
    assert rc == 2, (rc, lines)
    assert len(lines) == 1 and "error" in lines[0] and "Traceback" not in lines[0], lines
    return rc


@pytest.fixture(scope="module")
def outside(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("outside")


@settings(max_examples=examples(200))
@given(data=st.data())
def test_damaged_datasets_give_one_line_and_are_not_changed(tiny_dataset, outside, data):
    CASES["damaged datasets"] += 1
    damage = data.draw(damages(files_of(tiny_dataset)))
    with damaged(tiny_dataset, damage, outside) as linked:
        rc = main_gives_success_or_one_line(["info", str(tiny_dataset)])
        assert rc == 2 or not linked, "a link out of the dataset was followed"
        if rc == 0:
            with one_line_or_success():
                load_and_use(tiny_dataset)


@settings(max_examples=examples(500))
@given(data=st.data())
def test_damaged_checkpoints_give_one_line_and_are_not_changed(tiny_checkpoint, outside, data):
    CASES["damaged checkpoints"] += 1
    from bilateral_il.policies.policy import load_policy

    damage = data.draw(damages(files_of(tiny_checkpoint)))
    with damaged(tiny_checkpoint, damage, outside) as linked, one_line_or_success():
        policy = load_policy(tiny_checkpoint)
        assert not linked, "a link out of the checkpoint was followed"
        assert isinstance(policy.references, dict) and policy.period_steps >= 1
        policy.reset(1)
        s_hat, m_hat = policy.step(_state(policy))
        assert m_hat.shape == (1, 9)


def _state(policy):
    import numpy as np

    return np.asarray(policy.model.s_mean.numpy(), dtype=np.float64)[None, :]


def test_the_corpus_damages_what_it_says(tiny_dataset, outside):
    """A truncated data file and a link out are each refused (so the cases above are damage)."""
    rel = next(f for f in files_of(tiny_dataset) if f.startswith("data/"))
    for op in ("truncate", "link-out"):
        with damaged(tiny_dataset, [(rel, op, 0.5)], outside) as linked:
            assert linked == (op == "link-out")
            assert main_gives_success_or_one_line(["info", str(tiny_dataset)]) == 2
    assert main_gives_success_or_one_line(["info", str(tiny_dataset)]) == 0
    assert os.listdir(outside) == []
