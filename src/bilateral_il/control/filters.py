"""Discrete first-order filters used by the 1 kHz controllers (batch-first, in place).

Both are the backward-Euler discretisation of the continuous filter, s → (1 − z⁻¹)/T,
which is what scipy.signal.cont2discrete(..., method="backward_diff") gives:

    low-pass  g/(s + g):      y[k] = (y[k−1] + gT·u[k]) / (1 + gT)
    pseudo-derivative g s/(s + g):  ω[k] = (ω[k−1] + g·(θ[k] − θ[k−1])) / (1 + gT)

The updates allocate nothing (they run 1000 times per simulated second per robot batch);
``out`` lets an owner place a filter's state inside a larger array (a view), so a whole
robot state can be copied in one go.
"""

from __future__ import annotations

import numpy as np


class LowPass:
    """First-order low-pass ``g/(s+g)`` on arrays of shape ``shape``."""

    def __init__(
        self, cutoff_rad_s: float, period_s: float, shape: tuple[int, ...],
        out: np.ndarray | None = None,
    ) -> None:  # fmt: skip
        gt = cutoff_rad_s * period_s
        self._a = 1.0 / (1.0 + gt)
        self._b = gt / (1.0 + gt)
        self.y = np.zeros(shape) if out is None else out
        self._tmp = np.zeros(shape)

    @property
    def coefficients(self) -> tuple[float, float]:
        """``(a, b)`` of the discrete update ``y ← a·y + b·u`` (for the compiled loops)."""
        return self._a, self._b

    def reset(self, value: np.ndarray | float = 0.0) -> None:
        self.y[...] = value

    def update(self, u: np.ndarray) -> np.ndarray:
        """Advance one period with input ``u``; returns the filter's state (do not keep it)."""
        np.multiply(u, self._b, out=self._tmp)
        self.y *= self._a
        self.y += self._tmp
        return self.y


class PseudoDerivative:
    """Velocity from measured angles, ``ω = g s/(s + g) θ`` (DESIGN.md §2)."""

    def __init__(
        self, cutoff_rad_s: float, period_s: float, shape: tuple[int, ...],
        out: np.ndarray | None = None,
    ) -> None:  # fmt: skip
        gt = cutoff_rad_s * period_s
        self._a = 1.0 / (1.0 + gt)
        self._g = cutoff_rad_s * self._a
        self.omega = np.zeros(shape) if out is None else out
        self._theta_prev = np.zeros(shape)
        self._tmp = np.zeros(shape)

    @property
    def coefficients(self) -> tuple[float, float]:
        """``(a, g)`` of the discrete update ``ω ← a·ω + g·(θ − θ_prev)`` (for the compiled loops)."""
        return self._a, self._g

    @property
    def theta_prev(self) -> np.ndarray:
        """The last measured angle (a copy)."""
        return self._theta_prev.copy()

    def reset(self, theta: np.ndarray) -> None:
        self._theta_prev[...] = theta
        self.omega[...] = 0.0

    def update(self, theta: np.ndarray) -> np.ndarray:
        """Advance one period with the measured angle ``theta``; returns ω (do not keep it)."""
        np.subtract(theta, self._theta_prev, out=self._tmp)
        self._tmp *= self._g
        self.omega *= self._a
        self.omega += self._tmp
        self._theta_prev[...] = theta
        return self.omega
