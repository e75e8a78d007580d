"""Datasets recorded below 1 kHz (LeRobot's ``lerobot-record`` at its fps) in the 1 kHz view
the trainers work in (docs/lerobot.md).

A frame of a recording at ``fps`` holds for ``1000 / fps`` ms (LeRobot's loop samples the
latest 1 kHz tick and keeps it until the next frame): :func:`hold_to_control_rate` repeats it
that many times, a zero-order hold. With a policy period that is a whole number of frames,
every 20 ms phase of the held record is the recording itself, sample for sample: nothing is
interpolated, and the 20 phases the trainers take are 20 copies of the one sequence there is.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from bilateral_il.datasets import lerobot_v3 as v3
from bilateral_il.errors import UserError
from bilateral_il.signals import STEPS_PER_POLICY


def hold_to_control_rate(episodes: list, fps: int) -> list:
    """``episodes`` (recorded at ``fps``) held to 1 kHz; the same list when ``fps`` is 1000."""
    if fps == v3.FPS:
        return episodes
    hold = v3.FPS // fps
    if v3.FPS % fps or STEPS_PER_POLICY % hold:
        raise UserError(
            f"the dataset is at {fps} fps: a {STEPS_PER_POLICY} ms policy step is no whole number of its "
            "frames; record at 50, 100, 250, 500 or 1000 fps"
        )
    return [
        replace(e, columns={c: np.repeat(v, hold, axis=0) for c, v in e.columns.items()}, fps=v3.FPS)
        for e in episodes
    ]
