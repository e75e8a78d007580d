"""Optional parts degrade (issue 20 item 6): clips without PyAV/GL, and --no-progress everywhere."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from bilateral_il import progress
from bilateral_il.cli import build_parser, main
from bilateral_il.commands import reproduce as reproduce_cmd
from bilateral_il.errors import UserError
from bilateral_il.experiments import reproduce as reproduce_mod
from bilateral_il.render import clip

LONG_COMMANDS = ("collect", "train", "run", "evaluate", "reproduce", "sweep", "teleop")


@pytest.fixture
def fake_reproduce(monkeypatch, tmp_path):
    """reproduce() replaced by a recorder: the test is about what the command asks of it."""
    calls = []

    def record(out_dir, preset, **kw):
        calls.append(kw)
        return tmp_path / "report.md", tmp_path / "report.html", reproduce_mod.StageTimes()

    monkeypatch.setattr(reproduce_mod, "reproduce", record)
    return calls


def _no_pyav(monkeypatch):
    def missing():
        raise UserError("rendering video needs PyAV: pip install 'bilateral-il[video]' (av==18.1.1)")

    monkeypatch.setattr(clip, "require_av", missing)


def test_without_pyav_reproduce_skips_the_clips_in_one_line(monkeypatch, fake_reproduce, tmp_path, capsys):
    _no_pyav(monkeypatch)
    assert main(["reproduce", "--preset", "tiny", "--out", str(tmp_path / "r")]) == 0
    assert fake_reproduce == [fake_reproduce[0]] and fake_reproduce[0]["video"] is False
    notes = [line for line in capsys.readouterr().out.splitlines() if "clips" in line]
    assert len(notes) == 1 and "skipped" in notes[0] and "pip install 'bilateral-il[video]'" in notes[0]


def test_without_gl_reproduce_skips_the_clips_in_one_line(monkeypatch, fake_reproduce, tmp_path, capsys):
    class NoContext:
        def __init__(self, *a, **k):
            raise UserError("cannot open an OpenGL context for rendering (MUJOCO_GL=egl: no device)")

    monkeypatch.setattr(clip, "ClipRenderer", NoContext)
    assert main(["reproduce", "--preset", "tiny", "--out", str(tmp_path / "r")]) == 0
    assert fake_reproduce[0]["video"] is False
    assert "skipped: cannot open an OpenGL context" in capsys.readouterr().out


def test_video_makes_the_clips_required(monkeypatch, fake_reproduce, tmp_path, capsys):
    _no_pyav(monkeypatch)
    assert main(["reproduce", "--preset", "tiny", "--out", str(tmp_path / "r"), "--video"]) == 2
    err = capsys.readouterr().err
    assert fake_reproduce == [] and err.count("\n") == 1 and "PyAV" in err and "--video" in err


def test_clips_are_rendered_where_they_can_be(monkeypatch, fake_reproduce, tmp_path, capsys):
    monkeypatch.setattr(reproduce_cmd, "video_unavailable", lambda: None)
    assert main(["reproduce", "--preset", "tiny", "--out", str(tmp_path / "r")]) == 0
    assert fake_reproduce[0]["video"] is True and "skipped" not in capsys.readouterr().out
    assert main(["reproduce", "--preset", "tiny", "--out", str(tmp_path / "r"), "--no-video"]) == 0
    assert fake_reproduce[1]["video"] is False


@pytest.mark.parametrize("command", LONG_COMMANDS)
def test_every_long_command_takes_no_progress(command):
    sub = build_parser()._subparsers._group_actions[0].choices[command]
    assert "--no-progress" in sub._option_string_actions


def test_collect_no_progress_hides_the_bars_and_only_them(tmp_path: Path, capsys):
    base = ["collect", "--heights-mm", "45", "--trials-per-height", "1", "--duration-s", "0.05"]
    assert main([*base, "--out", str(tmp_path / "a")]) == 0
    shown = capsys.readouterr()
    assert "trials 1-1/1" in shown.err  # the bar (tqdm writes to stderr)
    assert main([*base, "--out", str(tmp_path / "b"), "--no-progress"]) == 0
    hidden = capsys.readouterr()
    assert "trials 1-1/1" not in hidden.err and "collected 1 episodes" in hidden.out
    assert progress.ENV not in os.environ  # restored after the command
