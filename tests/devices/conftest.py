"""The stand-in libHD.so: compiled from fake_hd/fake_hd.c with the system compiler, once per session."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
from fake_hd_helpers import DEVICES, HAND, SOURCE, FakeHD


@pytest.fixture(scope="session")
def fake_hd_dir(tmp_path_factory) -> Path:
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler for the stand-in libHD.so")
    out = tmp_path_factory.mktemp("fake_hd")
    subprocess.run([cc, "-shared", "-fPIC", "-O2", "-Wall", "-Werror", "-o", str(out / "libHD.so"),
                    str(SOURCE), "-lpthread", "-lm"], check=True)  # fmt: skip
    return out


@pytest.fixture
def fake_hd(fake_hd_dir, monkeypatch) -> FakeHD:
    """A fresh stand-in with devices ``master`` and ``slave`` and a hand on the master."""
    monkeypatch.setenv("FAKE_HD_DEVICES", DEVICES)
    monkeypatch.setenv("FAKE_HD_HAND", HAND)
    for var in (
        "FAKE_HD_UNCALIBRATED",
        "FAKE_HD_MOVING",
        "FAKE_HD_STATE",
        "FAKE_HD_JITTER_US",
        "FAKE_HD_DEAD",
        "FAKE_HD_STALL_MS",
    ):
        monkeypatch.delenv(var, raising=False)
    fake = FakeHD(fake_hd_dir / "libHD.so")
    fake.reset()
    yield fake
    fake.reset()
