"""Two Touch devices (the stand-in libHD.so) under LeRobot 0.4.4's own loop, ``lerobot-teleoperate``
with our plugins (touch_slave + touch_master, ``device=touch``): the slave follows the master, and
both devices end with force output off and zero torque, at the end of the loop and on SIGTERM; a
device that is not there is one line and exit code 2."""

from __future__ import annotations

import json
import os
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest
from fake_hd_helpers import DEVICES, HAND, read_state, wait_for_force_on

ROOT = Path(__file__).resolve().parents[2]
VENV_BIN = ROOT / ".venv-lerobot-act" / "bin"
STANDINS = ROOT / "tests" / "policies" / "lerobot_act_standins"


@pytest.fixture(autouse=True)
def _lerobot_venv() -> None:
    """Skip without .venv-lerobot-act, fail under CI, where make test builds it."""
    if not (VENV_BIN / "lerobot-teleoperate").is_file():
        if os.environ.get("CI"):
            pytest.fail(f"{VENV_BIN.parent} is missing: make test builds it (make lerobot-act)")
        pytest.skip("no .venv-lerobot-act (make lerobot-act; make test builds it)")


def _teleoperate(fake_hd_dir: Path, tmp_path: Path, seconds: float, slave: str = "slave") -> subprocess.Popen:
    env = dict(os.environ)
    env.pop("BILATERAL_IL_LIBHD", None)
    hf = tmp_path / "hf"
    env.update(LD_LIBRARY_PATH=str(fake_hd_dir), FAKE_HD_DEVICES=DEVICES, FAKE_HD_HAND=HAND,
               FAKE_HD_STATE=str(tmp_path / "state.txt"), PYTHONPATH=f"{ROOT / 'src'}{os.pathsep}{STANDINS}",
               HF_HOME=str(hf), HF_LEROBOT_HOME=str(hf / "lerobot"), HF_LEROBOT_CALIBRATION=str(hf / "cal"),
               HF_HUB_OFFLINE="1", OMP_NUM_THREADS="1")  # fmt: skip
    cmd = [str(VENV_BIN / "lerobot-teleoperate"), "--robot.type=touch_slave", "--robot.device=touch",
           f"--robot.slave={slave}", "--robot.duration_s=30", f"--robot.record_dir={tmp_path / 'session'}",
           "--teleop.type=touch_master", "--teleop.device=touch", "--teleop.master=master", "--fps=50",
           f"--teleop_time_s={seconds}"]  # fmt: skip
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # fmt: skip


@pytest.mark.parametrize("ending", ["loop end", "SIGTERM"])
def test_lerobot_teleoperate_on_two_touch_devices_ends_with_the_motors_off(fake_hd_dir, tmp_path, ending):
    p = _teleoperate(fake_hd_dir, tmp_path, 1.5 if ending == "loop end" else 60)
    state = tmp_path / "state.txt"
    wait_for_force_on(p, state)
    if ending == "SIGTERM":
        p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 0, err[-3000:]  # lerobot-teleoperate ends a KeyboardInterrupt with 0
    dev = read_state(state)
    assert set(dev) == {"master", "slave"}
    assert all(d["force"] == 0 and d["torque_mnm"] == [0, 0, 0] for d in dev.values()), dev
    summary = json.loads((tmp_path / "session" / "summary.json").read_text())
    assert summary["ended_by"] == "stopped" and summary["device"] == "touch"
    assert summary["realtime"]["servo"] == "C" and 100 < summary["ticks"] < 30000
    rec = np.load(tmp_path / "session" / "record.npz")
    m, s = rec["action"], rec["observation.state"]
    assert np.ptp(m[:, 0]) > 0.01  # the hand moved the master's base joint ...
    assert np.sqrt(np.mean((m[:, :3] - s[:, :3]) ** 2)) < 0.02  # ... and the slave followed (4ch)


@pytest.mark.no_realtime  # refused at connect, before the servo loop starts: nothing ticks
def test_a_device_that_is_not_there_is_one_line_and_exit_2(fake_hd_dir, tmp_path):
    p = _teleoperate(fake_hd_dir, tmp_path, 1, slave="nosuch")
    _, err = p.communicate(timeout=60)
    assert p.returncode == 2 and "Traceback" not in err, err[-3000:]
    assert err.strip().splitlines()[-1].startswith("error: ") and "nosuch" in err.strip().splitlines()[-1]
    state = tmp_path / "state.txt"
    assert not state.exists() or all(d["force"] == 0 for d in read_state(state).values())  # nothing moved
