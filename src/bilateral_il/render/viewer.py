"""``--viewer``: watch ``teleop`` or ``run`` live in MuJoCo's passive viewer (needs a display).

The viewer window shows the simulator's own model and data (every environment of the
batch, 1 m apart). :class:`LiveViewer` is the loops' ``on_step`` hook: every
:data:`FRAME_PERIOD_S` of simulated time it copies the state to the window
(``Handle.sync``) and sleeps until the wall clock has caught up with the simulation, so
the scene moves at real time (a simulation slower than real time is shown as it comes).
Closing the window lets the episode finish and be recorded as usual.

Not tested here: the project's machines have no display, and ``launch_passive`` opens a
GLFW window. What is tested is the refusal without a display (one line, exit code 2).
"""

from __future__ import annotations

import os
import platform
import time

from bilateral_il.errors import UserError
from bilateral_il.signals import CONTROL_PERIOD_S

FRAME_PERIOD_S = 1 / 60


def check_display() -> None:
    """Refuse ``--viewer`` in one line where no window can open."""
    if platform.system() == "Linux" and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise UserError("--viewer needs a display (DISPLAY is not set); on a machine without one, "
                        "record the episode and use: bilateral-il render OUT --out clip.mp4")  # fmt: skip
    try:
        import mujoco.viewer  # noqa: F401  (GLFW)
    except (ImportError, RuntimeError) as exc:
        raise UserError(f"--viewer cannot load MuJoCo's viewer ({exc})") from None


class LiveViewer:
    """An ``on_step(world, k)`` hook that shows the simulation in real time."""

    def __init__(self, frame_period_s: float = FRAME_PERIOD_S) -> None:
        check_display()
        self._every = max(1, int(round(frame_period_s / CONTROL_PERIOD_S)))
        self._handle = None
        self._t0 = 0.0

    def __call__(self, world, k: int) -> None:
        if self._handle is None:
            import mujoco.viewer

            self._handle = mujoco.viewer.launch_passive(world.model, world.data)
            self._t0 = time.perf_counter()
        if (k + 1) % self._every or not self._handle.is_running():
            return
        self._handle.sync()
        ahead = (k + 1) * CONTROL_PERIOD_S - (time.perf_counter() - self._t0)
        if ahead > 0:
            time.sleep(ahead)

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None
