"""The stand-in libHD.so's test API and its state file (used by conftest.py and the CLI tests)."""

from __future__ import annotations

import ctypes
import subprocess
import time
from pathlib import Path

SOURCE = Path(__file__).with_name("fake_hd") / "fake_hd.c"
DEVICES = "master,slave"
#: The operator's hand on the master's base joint: 0.3 rad at 0.5 Hz through a spring-damper.
HAND = "master,0,0.3,0.5,0.2,0.005"


class FakeHD:
    """The stand-in's test API (``fakehd_*``), through the same loaded library."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)
        self.lib = ctypes.CDLL(self.path)  # the same handle the runtime's HDLibrary gets
        self.lib.fakehd_force_enabled.restype = ctypes.c_int
        self.lib.fakehd_frames.restype = ctypes.c_long
        self.lib.fakehd_errors.restype = ctypes.c_long
        self.lib.fakehd_force_enabled_at.restype = ctypes.c_long

    def reset(self) -> None:
        self.lib.fakehd_reset()

    def force_enabled(self, name: str) -> bool:
        return bool(self.lib.fakehd_force_enabled(name.encode()))

    def last_torque_mnm(self, name: str) -> list[float]:
        out = (ctypes.c_double * 3)()
        self.lib.fakehd_last_torque_mnm(name.encode(), out)
        return list(out)

    def set_joint_angles(self, name: str, q) -> None:
        self.lib.fakehd_set_joint_angles(name.encode(), (ctypes.c_double * 3)(*q))

    def frames(self, name: str) -> int:
        return int(self.lib.fakehd_frames(name.encode()))

    def force_enabled_at(self, name: str) -> int:
        """Frames the device had closed when force output was last enabled (-1: never)."""
        return int(self.lib.fakehd_force_enabled_at(name.encode()))

    def errors(self, name: str) -> int:
        return int(self.lib.fakehd_errors(name.encode()))

    def assert_off(self, *names: str) -> None:
        for n in names:
            assert not self.force_enabled(n), f"{n}: force output still enabled"
            assert self.last_torque_mnm(n) == [0.0, 0.0, 0.0], f"{n}: last torque {self.last_torque_mnm(n)}"


def read_state(path: Path) -> dict[str, dict]:
    """The stand-in's FAKE_HD_STATE file: per device force flag, last torque, frames, errors."""
    out = {}
    for line in path.read_text().splitlines():
        name, force, t1, t2, t3, frames, errors = line.split()
        out[name] = {"force": int(force), "torque_mnm": [float(t1), float(t2), float(t3)],
                     "frames": int(frames), "errors": int(errors)}  # fmt: skip
    return out


def wait_for_force_on(p: subprocess.Popen, state: Path) -> None:
    """Until both stand-in devices have force output on (the session is running), then 0.3 s."""
    deadline = time.monotonic() + 30

    def forces_on() -> bool:  # the stand-in writes its state when force output is enabled
        try:
            dev = read_state(state)
        except (OSError, ValueError):
            return False
        return len(dev) == 2 and all(d["force"] == 1 for d in dev.values())

    while not forces_on() and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert forces_on(), "the session never switched force on"  # else the signal would test the priming
    time.sleep(0.3)
