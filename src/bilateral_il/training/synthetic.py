"""A small synthetic demonstration set for tests and benchmarks (no simulator needed).

Not physics: a periodic arc-drawing-like motion with the structure the models must learn
(the slave follows the master with a lag, τ_m ≈ −τ_s, the posture and pressing torque depend
on the paper height). Shapes, names and rates match real demonstrations (DESIGN.md §2, §6).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bilateral_il.signals import CONTROL_PERIOD_S

PAPER_HEIGHTS_MM = (70.0, 45.0, 19.0)


@dataclass
class SyntheticEpisode:
    """Has the attributes of ``bilateral_il.datasets.Episode`` that training reads."""

    index: int
    columns: dict[str, np.ndarray]
    meta: dict[str, Any] = field(default_factory=dict)


def _state(theta: np.ndarray, tau: np.ndarray) -> np.ndarray:
    omega = np.gradient(theta, CONTROL_PERIOD_S, axis=0)  # (T, 3) rad/s
    return np.concatenate([theta, omega, tau], axis=1)  # (T, 9)


def _master_motion(w: np.ndarray, amp_rad: float, drop: float) -> tuple[np.ndarray, np.ndarray]:
    """Joint angles ``(T, 3)`` and hand torques ``(T, 3)`` at stroke phase ``w`` (rad)."""
    theta1 = amp_rad * np.sin(w)  # the stroke: mostly a swing of joint 1
    theta2 = 0.3 + 2.0 * drop + 0.03 * np.sin(2 * w)
    theta3 = -0.6 - 1.5 * drop + 0.02 * np.cos(2 * w)
    press = 0.08 + 0.5 * drop  # pressing torque grows as the paper gets lower
    tau1 = 0.03 * np.tanh(5 * np.cos(w))  # friction-like drag of the stroke
    tau2 = press + 0.01 * np.sin(2 * w)
    tau3 = 0.5 * press + 0.005 * np.cos(w)
    return np.stack([theta1, theta2, theta3], axis=1), np.stack([tau1, tau2, tau3], axis=1)


def synthetic_episodes(
    n_episodes: int = 15,
    duration_s: float = 13.0,
    *,
    heights_mm: tuple[float, ...] = PAPER_HEIGHTS_MM,
    seed: int = 0,
    noise: float = 1e-3,
) -> list[SyntheticEpisode]:
    """Episodes of ``duration_s`` at 1 kHz, heights cycling through ``heights_mm``.

    Each episode draws its stroke period (1.6–2.4 s), amplitude (0.25–0.40 rad), phase and
    lag from ``seed``. ``observation.state`` (S) and ``action`` (M) are ``(T, 9)``.
    """
    rng = np.random.default_rng(seed)
    t_s = np.arange(round(duration_s / CONTROL_PERIOD_S)) * CONTROL_PERIOD_S  # (T,)
    episodes = []
    for i in range(n_episodes):
        h_mm = float(heights_mm[i % len(heights_mm)])
        period_s = rng.uniform(1.6, 2.4)
        amp_rad = rng.uniform(0.25, 0.40)
        phi = rng.uniform(0, 2 * np.pi)
        lag_s = rng.uniform(0.02, 0.04)
        drop = (70.0 - h_mm) / 1000.0  # lower paper → arm reaches further down

        w_m = 2 * np.pi * t_s / period_s + phi
        w_s = w_m - 2 * np.pi * lag_s / period_s  # the slave follows the master with a lag
        theta_m, tau_m = _master_motion(w_m, amp_rad, drop)
        theta_s, tau_hand = _master_motion(w_s, amp_rad, drop)
        m = _state(theta_m, tau_m) + noise * rng.standard_normal((t_s.size, 9))
        s = _state(theta_s, -tau_hand) + noise * rng.standard_normal((t_s.size, 9))
        episodes.append(
            SyntheticEpisode(
                index=i,
                columns={"observation.state": s, "action": m},
                meta={
                    "paper_height_mm": h_mm,
                    "duration_s": duration_s,
                    "seed": seed,
                    "synthetic": True,
                },
            )
        )
    return episodes
