"""What the LeRobot plugin tests share: the venv with LeRobot's tools and an offline environment."""

from __future__ import annotations

import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
#: ``.venv-lerobot-act`` (``make lerobot-act``, built by ``make test``): LeRobot 0.4.4 and our plugins.
VENV_BIN = ROOT / ".venv-lerobot-act" / "bin"
STANDINS = ROOT / "tests" / "policies" / "lerobot_act_standins"
#: This checkout's plugins, put before the installed (editable) ones, which may point at another
#: checkout (a git worktree shares the venvs of the checkout that built them).
PLUGINS = sorted(str(p) for p in (ROOT / "lerobot_plugins").glob("lerobot_*") if p.is_dir())


def lerobot_env(tmp_path: Path) -> dict[str, str]:
    """No network, no hub, caches and calibration files under ``tmp_path``, one torch thread."""
    hf = tmp_path / "hf"
    return dict(
        os.environ,
        PYTHONPATH=os.pathsep.join([*PLUGINS, str(ROOT / "src"), str(STANDINS)]),
        HF_HOME=str(hf),
        HF_LEROBOT_HOME=str(hf / "lerobot"),
        HF_LEROBOT_CALIBRATION=str(hf / "calibration"),
        HF_HUB_OFFLINE="1",
        HF_DATASETS_OFFLINE="1",
        WANDB_MODE="disabled",
        OMP_NUM_THREADS="1",
    )


def require_lerobot_venv() -> None:
    """Skip without ``.venv-lerobot-act`` (a bare checkout), but fail under CI (``CI`` set), where
    ``make test`` builds it: no LeRobot test may skip there (issue 27)."""
    import pytest

    if (VENV_BIN / "lerobot-record").is_file():
        return
    if os.environ.get("CI"):
        pytest.fail(f"{VENV_BIN.parent} is missing: make test builds it (make lerobot-act)")
    pytest.skip("no .venv-lerobot-act (make lerobot-act; make test builds it)")
