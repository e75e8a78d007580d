"""The compiled loop's cache (issue 26): code only from a private folder, only a library whose
sha256 is the one recorded when it was built here; a planted, stale or damaged one is rebuilt
before anything loads it, and without a compiler the numpy loop runs (one line)."""

from __future__ import annotations

import ctypes
import os
import shutil
import subprocess

import pytest

from bilateral_il.sim import fastloop

needs_cc = pytest.mark.skipif(not (shutil.which("cc") or shutil.which("gcc")), reason="no C compiler")


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A fresh cache folder and a module that has loaded nothing yet."""
    folder = tmp_path / "cache"
    monkeypatch.setenv("BILATERAL_IL_CACHE", str(folder))
    monkeypatch.setattr(fastloop, "_lib", None)
    monkeypatch.setattr(fastloop, "_lib_error", None)
    return folder


def planted_library(tmp_path, marker) -> bytes:
    """A shared library whose constructor writes ``marker``: what an attacker would plant."""
    src = tmp_path / "evil.c"
    src.write_text(
        "#include <stdio.h>\n__attribute__((constructor)) static void run(void) "
        f'{{ FILE *f = fopen("{marker}", "w"); if (f) {{ fputs("ran", f); fclose(f); }} }}\n'
        "int fl_run_envs(void) { return 0; }\n"
    )
    so = tmp_path / "evil.so"
    subprocess.run([shutil.which("cc") or "gcc", "-shared", "-fPIC", "-o", str(so), str(src)], check=True)
    return so.read_bytes()


@needs_cc
@pytest.mark.parametrize("sidecar", ["none", "stale"])
def test_a_planted_library_is_rebuilt_not_run(cache, tmp_path, sidecar):
    marker = tmp_path / "constructor-ran"
    path = fastloop.library_path()
    cache.mkdir(mode=0o700)
    path.write_bytes(planted_library(tmp_path, marker))
    if sidecar == "stale":
        path.with_name(path.name + ".sha256").write_text("0" * 64 + "\n")
    lib = fastloop.library()
    assert not marker.exists()  # its constructor never ran
    assert isinstance(lib, ctypes.CDLL) and lib.fl_job_size() > 0  # the real loop, rebuilt
    assert fastloop.trusted_library(path)


@needs_cc
def test_the_content_hash_is_checked_before_loading(cache):
    fastloop.library()
    path = fastloop.library_path()
    assert fastloop.trusted_library(path)
    data = bytearray(path.read_bytes())
    data[-1] ^= 0xFF  # damaged (or swapped) after the build
    # swapped in as a new file (this process has the old one mapped: writing it in place
    # would corrupt the loaded code and crash the interpreter at exit)
    swapped = path.with_name(path.name + ".swap")
    swapped.write_bytes(bytes(data))
    os.replace(swapped, path)
    assert not fastloop.trusted_library(path)
    path.chmod(0o777)
    assert not fastloop.trusted_library(path)  # writable by others: not trusted either


@pytest.mark.parametrize("mode", [0o777, 0o775, 0o757])
def test_a_folder_others_can_write_is_refused_in_one_line(cache, mode, capsys):
    cache.mkdir()
    cache.chmod(mode)
    with pytest.raises(OSError, match="writable by others"):
        fastloop.library()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the Python loop runs instead" in err[0], err
    assert list(cache.iterdir()) == []  # nothing built or loaded there


def test_a_link_as_the_cache_folder_is_refused(cache, tmp_path):
    real = tmp_path / "real"
    real.mkdir(mode=0o700)
    cache.symlink_to(real)
    with pytest.raises(OSError, match="link or a file"):
        fastloop.library()


def test_a_cache_folder_is_created_private(cache):
    fastloop.check_cache_dir(cache)
    assert cache.stat().st_mode & 0o777 == 0o700


def test_without_a_compiler_the_numpy_loop_runs(cache, monkeypatch, capsys):
    from bilateral_il.task import HeightSchedule
    from bilateral_il.teleop.loop import TeleopSettings

    monkeypatch.setenv("CC", "/bin/false")
    settings = TeleopSettings(duration_s=0.05)
    why = fastloop.unsupported_reason(settings, [HeightSchedule.constant(45.0)])
    assert why and "cannot build the compiled loop" in why
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Python loop runs instead" in err[0]
    assert not [p for p in cache.iterdir() if p.suffix == ".so"]
    assert os.access(cache, os.W_OK)


@pytest.mark.skipif(os.geteuid() != 0, reason="giving a folder away needs root")
def test_a_folder_of_another_user_is_refused(cache):
    cache.mkdir(mode=0o700)
    os.chown(cache, 65534, 65534)
    with pytest.raises(OSError, match="owned by another user"):
        fastloop.library()
