"""The communication link between the two sides of a bilateral pair: a fixed delay (numpy only).

On a real master-slave pair each side runs its own 1 kHz controller and receives the other
side's state over a link (a bus, a network) that delays it. :class:`DelayLine` is that
delay: a ring buffer of whole control periods, the same in both directions. With a delay
of 0 periods it returns its input unchanged and nothing else in the loop changes (the
loops skip it then, so their records stay bit-identical). See docs/simulation.md.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from bilateral_il.errors import UserError

#: Longest link delay accepted [ms]: far beyond the 5 ms of a slow fieldbus; more is a typo.
MAX_DELAY_MS = 100.0


@dataclass(frozen=True)
class LinkConfig:
    """The master-slave (teleoperation) or policy-slave (autonomous) link."""

    delay_ms: float = 0.0
    """One-way delay [ms], the same in both directions; a whole number of control periods."""
    control_period_s: float = 0.001

    def __post_init__(self) -> None:
        d = self.delay_ms
        if not (np.isfinite(d) and 0.0 <= d <= MAX_DELAY_MS):
            raise UserError(f"link delay must be between 0 and {MAX_DELAY_MS:g} ms, got {d:g} ms")
        periods = d * 1e-3 / self.control_period_s
        if abs(periods - round(periods)) > 1e-9:
            raise UserError(
                f"link delay {d:g} ms must be a whole number of {self.control_period_s * 1e3:g} ms "
                "control periods"
            )

    @property
    def delay_steps(self) -> int:
        """The delay in control periods."""
        return int(round(self.delay_ms * 1e-3 / self.control_period_s))

    def to_dict(self) -> dict:
        return asdict(self)


class DelayLine:
    """``y[k] = x[k − d]`` for arrays of a fixed shape; before ``d`` pushes, the reset value.

    Parameters
    ----------
    delay_steps : d, in calls of :meth:`push` (control periods).
    shape : shape of the signal, e.g. ``(3, 2, B, 3)`` for the 4ch state.
    """

    def __init__(self, delay_steps: int, shape: tuple[int, ...]) -> None:
        if delay_steps < 0:
            raise ValueError(f"delay_steps must be >= 0, got {delay_steps}")
        self.delay_steps = delay_steps
        self._buf = np.zeros((delay_steps + 1,) + tuple(shape))
        self._k = 0

    def reset(self, value: np.ndarray | float) -> None:
        """Fill the line with ``value``: what the far side knew before the first message."""
        self._buf[...] = value
        self._k = 0

    def push(self, x: np.ndarray) -> np.ndarray:
        """Send ``x`` and receive what was sent ``d`` pushes ago (a view, valid until the next push)."""
        n = len(self._buf)
        self._buf[self._k % n] = x
        self._k += 1
        return self._buf[self._k % n]
