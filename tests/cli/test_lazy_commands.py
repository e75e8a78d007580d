"""The command line imports only the command it runs (torch for train, run, evaluate costs ~2.5 s)."""

from __future__ import annotations

import subprocess
import sys

from bilateral_il import cli

PROBE = """
import sys
from bilateral_il import cli
code = cli.main(sys.argv[1:])
print("torch" in sys.modules, "bilateral_il.commands.train" in sys.modules, code, file=sys.stderr)
"""


def _probe(*argv: str) -> tuple[list[str], str]:
    proc = subprocess.run([sys.executable, "-c", PROBE, *argv], capture_output=True, text=True, timeout=120)
    lines = proc.stderr.strip().splitlines()
    return lines[-1].split(), "\n".join(lines[:-1])


def test_a_command_loads_only_its_own_module():
    (torch, train, code), err = _probe("collect", "--no-such-option")
    assert (torch, train, code) == ("False", "False", "2")
    assert err.count("\n") == 0 and err.startswith("bilateral-il collect: error:")  # one line
    (torch, train, code), _ = _probe("--version")
    assert (torch, train, code) == ("False", "False", "0")
    (torch, train, code), _ = _probe("train", "--data")  # the command that needs torch loads it
    assert (train, code) == ("True", "2")


def test_help_and_unknown_commands_still_see_every_command(capsys):
    names = {"teleop", "collect", "info", "plot", "train", "run", "evaluate", "render", "reproduce",
             "sweep", "export-lerobot"}  # fmt: skip
    assert set(cli.build_parser()._subparsers._group_actions[0].choices) == names
    assert set(cli.build_parser(["--help"])._subparsers._group_actions[0].choices) == names
    assert set(cli.build_parser(["run", "--help"])._subparsers._group_actions[0].choices) == {"run"}
    assert cli.main(["no-such-command"]) == 2
    assert "choose from 'teleop', 'collect'" in capsys.readouterr().err
    assert cli.main(["export-lerobot", "--help"]) == 0 and "pretrained_model" in capsys.readouterr().out
