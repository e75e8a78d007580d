"""``bilateral-il teleop`` on the command line: bad input is one line and exit code 2."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from bilateral_il.cli import main


def _errors(capsys) -> list[str]:
    return [line for line in capsys.readouterr().err.splitlines() if line.strip()]


def _main_exit_code(argv) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # argparse errors exit from inside parse_args
        return int(exc.code)


@pytest.mark.parametrize(
    ("args", "needle"),
    [(["--height-mm", "200"], "out of range"), (["--height-mm", "5"], "out of range"),
     (["--height-mm", "45,abc"], "height schedule"), (["--duration-s", "-1"], "must be a number > 0"),
     (["--duration-s", "0"], "must be a number > 0")],
)  # fmt: skip
def test_bad_numbers_are_one_line_and_exit_2(tmp_path, capsys, args, needle):
    code = _main_exit_code(["teleop", "--out", str(tmp_path / "run"), *args])
    err = _errors(capsys)
    assert code == 2
    assert len(err) == 1 and needle in err[0], err
    assert not (tmp_path / "run").exists()


def test_unwritable_out_is_one_line_and_exit_2(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("keep me")
    code = _main_exit_code(["teleop", "--duration-s", "0.1", "--out", str(blocker / "run")])
    err = _errors(capsys)
    assert code == 2 and len(err) == 1, err
    assert blocker.read_text() == "keep me"
    code = _main_exit_code(["teleop", "--duration-s", "0.1", "--out", str(blocker)])
    assert code == 2 and len(_errors(capsys)) == 1
    assert blocker.read_text() == "keep me"


def test_existing_output_is_kept_without_overwrite(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.json").write_text('{"mine": true}')
    code = _main_exit_code(["teleop", "--duration-s", "0.1", "--out", str(out)])
    err = _errors(capsys)
    assert code == 2 and len(err) == 1 and "--overwrite" in err[0], err
    assert json.loads((out / "summary.json").read_text()) == {"mine": True}
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]


def test_subprocess_run_writes_its_outputs_and_refuses_a_second_time(tmp_path):
    """End to end in a fresh interpreter: a short run, then the same --out again."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "bilateral_il.cli", "teleop", "--duration-s", "0.3",
           "--out", str(out)]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    names = {p.name for p in out.iterdir()}
    assert {"record.npz", "meta.json", "summary.json"} <= names
    before = (out / "summary.json").read_bytes()
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert again.returncode == 2
    assert len([ln for ln in again.stderr.splitlines() if ln.strip()]) == 1, again.stderr
    assert (out / "summary.json").read_bytes() == before
    bad = subprocess.run([*cmd[:4], "--height-mm", "200", "--out", str(tmp_path / "x")],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1, bad.stderr
