"""Safety watchdog for autonomous episodes (DESIGN.md §8).

The watchdog is checked every control step (1 ms). It stops an environment when

1. the command or the policy's prediction is non-finite (a diverged model),
2. the measured state or the motor torque is non-finite,
3. a joint angle leaves its allowed range,
4. a motor torque stays at or above ``saturation_fraction`` of its limit for at least
   ``saturation_duration_s`` without a break (sustained saturation: the controller is
   pushing against something it cannot move, e.g. the pen driven into the desk).

Once an environment is stopped it stays stopped, and its first reason is kept. A stopped
environment should be held with :func:`damped_hold_torque` (pure damping, no stored energy
is added) instead of the controller's torque.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from bilateral_il.errors import UserError
from bilateral_il.signals import CONTROL_PERIOD_S, N_JOINTS, StopCode

__all__ = ["StopCode", "Watchdog", "WatchdogConfig", "damped_hold_torque", "stop_text"]


def _triple(name: str, value: tuple[float, ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (N_JOINTS,) or not np.all(np.isfinite(arr)):
        raise UserError(f"WatchdogConfig.{name} must be {N_JOINTS} finite numbers, got {value}")
    return arr


@dataclass(frozen=True)
class WatchdogConfig:
    """Limits of the watchdog. Joint order 1, 2, 3 (DESIGN.md §2)."""

    joint_min_rad: tuple[float, float, float] = (-1.2, -0.6, -2.7)
    """Lowest allowed joint angle per joint (rad).

    Defaults are generous for the simulated Touch's convention (``kinematics.py``: θ2 the
    upper arm's pitch above horizontal, θ3 the elbow relative to it, negative = folded
    down): they hold the whole drawing workspace (paper 10–80 mm, radius 0.12–0.20 m,
    yaw ±0.6 rad, start poses up to 0.12 m above the desk). Hardware passes its own.
    """
    joint_max_rad: tuple[float, float, float] = (1.2, 1.6, 0.3)
    """Highest allowed joint angle per joint (rad)."""
    torque_limit_nm: tuple[float, float, float] = (0.5, 0.5, 0.5)
    """Motor torque limit per joint (N m); used when :meth:`Watchdog.check` gets no limit."""
    saturation_fraction: float = 0.98
    """|τ_motor| at or above this fraction of the limit counts as saturated."""
    saturation_duration_s: float = 0.2
    """Saturation lasting this long without a break stops the episode (s)."""
    control_period_s: float = CONTROL_PERIOD_S
    """Time between two :meth:`Watchdog.check` calls (s)."""
    damping_nms: float = 0.002
    """Damping D of the safe hold torque −D·ω (N m s/rad)."""

    def __post_init__(self) -> None:
        lo = _triple("joint_min_rad", self.joint_min_rad)
        hi = _triple("joint_max_rad", self.joint_max_rad)
        if not np.all(lo < hi):
            raise UserError(
                f"WatchdogConfig.joint_min_rad {self.joint_min_rad} must be below "
                f"joint_max_rad {self.joint_max_rad} for every joint"
            )
        lim = _triple("torque_limit_nm", self.torque_limit_nm)
        if not np.all(lim > 0):
            raise UserError(f"WatchdogConfig.torque_limit_nm must be > 0, got {self.torque_limit_nm}")
        if not (0.0 < self.saturation_fraction <= 1.0):
            raise UserError(
                f"WatchdogConfig.saturation_fraction must be in (0, 1], got {self.saturation_fraction}"
            )
        if not (self.control_period_s > 0 and np.isfinite(self.control_period_s)):
            raise UserError(f"WatchdogConfig.control_period_s must be > 0, got {self.control_period_s}")
        if not (self.saturation_duration_s >= self.control_period_s):
            raise UserError(
                "WatchdogConfig.saturation_duration_s must be at least one control period "
                f"({self.control_period_s} s), got {self.saturation_duration_s}"
            )
        if not (self.damping_nms >= 0 and np.isfinite(self.damping_nms)):
            raise UserError(f"WatchdogConfig.damping_nms must be >= 0, got {self.damping_nms}")

    @property
    def saturation_steps(self) -> int:
        """Consecutive saturated checks that trigger a stop."""
        return max(1, int(round(self.saturation_duration_s / self.control_period_s)))

    def to_dict(self) -> dict:
        return asdict(self)


def damped_hold_torque(omega: np.ndarray, damping_nms: float | np.ndarray) -> np.ndarray:
    """Safe motor torque for a stopped robot: pure viscous damping ``τ = −D·ω``.

    Parameters
    ----------
    omega : ndarray, shape (B, 3)
        Measured joint velocities (rad/s).
    damping_nms : float or ndarray, shape (3,)
        Damping D (N m s/rad), per joint or one for all.

    Returns
    -------
    ndarray, shape (B, 3)
        Motor torque (N m). Non-finite velocities give zero torque.
    """
    omega = np.asarray(omega, dtype=np.float64)  # (B, 3)
    tau = -np.asarray(damping_nms, dtype=np.float64) * omega
    return np.where(np.isfinite(tau), tau, 0.0)


def stop_text(code: int, config: WatchdogConfig, joint: int = 0, value: float = 0.0) -> str:
    """The stop reason of ``code`` in words; ``joint`` (0-based) and ``value`` (the angle for
    a joint limit, the saturated steps for saturation) where the code has them ("" for NONE)."""
    code = StopCode(code)
    if code == StopCode.OVER or code == StopCode.UNDER:
        over = code == StopCode.OVER
        rel, bound = (">", config.joint_max_rad[joint]) if over else ("<", config.joint_min_rad[joint])
        return f"joint {joint + 1} limit exceeded ({value:.2f} rad {rel} {float(bound):.2f} rad)"
    if code == StopCode.SATURATION:
        return f"torque saturation on joint {joint + 1} for {value * config.control_period_s:.2f} s"
    return _STOP_WORDS[code]


_STOP_WORDS = {
    StopCode.NONE: "", StopCode.COMMAND: "non-finite command", StopCode.PREDICTION: "non-finite prediction",
    StopCode.STATE: "non-finite joint state", StopCode.TORQUE: "non-finite motor torque",
}  # fmt: skip


class Watchdog:
    """Stateful per-environment safety check, batch-first.

    Parameters
    ----------
    config : WatchdogConfig
        Limits.
    batch_size : int
        Number of environments ``B``.

    Attributes
    ----------
    reasons : ndarray of str, shape (B,)
        Stop reason per environment; ``""`` while it runs.
    stop_step : ndarray of int, shape (B,)
        Index of the check that stopped each environment (−1 while it runs).
    """

    def __init__(self, config: WatchdogConfig, batch_size: int = 1) -> None:
        self.config = config
        self._lo = np.asarray(config.joint_min_rad, dtype=np.float64)
        self._hi = np.asarray(config.joint_max_rad, dtype=np.float64)
        self.reset(batch_size)

    def reset(self, batch_size: int | None = None) -> None:
        """Clear all stops and counters (start of an episode)."""
        if batch_size is not None:
            if int(batch_size) < 1:
                raise ValueError(f"batch_size must be >= 1, got {batch_size}")
            self.batch_size = int(batch_size)
        b = self.batch_size
        self.reasons = np.full(b, "", dtype=object)
        self.stop_step = np.full(b, -1, dtype=np.int64)
        self._sat_count = np.zeros((b, N_JOINTS), dtype=np.int64)
        self._step = 0

    @property
    def stopped(self) -> np.ndarray:
        """``(B,)`` bool: which environments are stopped."""
        return self.reasons != ""

    def check(
        self,
        theta: np.ndarray,
        omega: np.ndarray,
        tau_motor: np.ndarray,
        tau_limit: np.ndarray | None = None,
        command: np.ndarray | None = None,
        prediction: np.ndarray | None = None,
    ) -> np.ndarray:
        """Check one control step and return the stop reason per environment.

        Parameters
        ----------
        theta, omega : ndarray, shape (B, 3)
            Measured joint angles (rad) and velocities (rad/s).
        tau_motor : ndarray, shape (B, 3)
            Motor torque applied this step (N m).
        tau_limit : ndarray, shape (3,) or (B, 3), optional
            Actuator torque limit (N m); ``config.torque_limit_nm`` when None.
        command : ndarray, shape (B, 9), optional
            Current slave command; None before the first one exists.
        prediction : ndarray, shape (B, k), optional
            The policy's latest prediction (e.g. ``[Ŝ, M̂]``); None before the first one.

        Returns
        -------
        ndarray of str, shape (B,)
            ``""`` for a running environment, else why it was stopped (kept from the
            step it stopped at).
        """
        b = self.batch_size
        cfg = self.config
        theta = np.asarray(theta, dtype=np.float64).reshape(b, N_JOINTS)
        omega = np.asarray(omega, dtype=np.float64).reshape(b, N_JOINTS)
        tau_motor = np.asarray(tau_motor, dtype=np.float64).reshape(b, N_JOINTS)
        limit = np.asarray(cfg.torque_limit_nm if tau_limit is None else tau_limit, np.float64)
        limit = np.broadcast_to(limit, (b, N_JOINTS))

        running = ~self.stopped  # (B,) computed once per check: this runs every 1 ms
        saturated = np.abs(tau_motor) >= cfg.saturation_fraction * limit  # (B, 3)
        self._sat_count = np.where(
            running[:, None], np.where(saturated, self._sat_count + 1, 0), self._sat_count
        )
        sustained = self._sat_count >= cfg.saturation_steps  # (B, 3)
        over = theta > self._hi  # (B, 3)
        under = theta < self._lo
        # Fast path, the usual case: nothing is wrong anywhere in the batch.
        if (
            not (sustained.any() or over.any() or under.any())
            and np.isfinite(theta).all()
            and np.isfinite(omega).all()
            and np.isfinite(tau_motor).all()
            and (command is None or np.isfinite(command).all())
            and (prediction is None or np.isfinite(prediction).all())
        ):
            self._step += 1
            return self.reasons.copy()

        new = np.full(b, "", dtype=object)

        def flag(mask: np.ndarray, reason_of: object) -> None:
            # Only the first reason of this step counts, and only for running envs.
            if not mask.any():  # the usual case, kept cheap
                return
            todo = mask & (new == "") & running
            for i in np.flatnonzero(todo):
                new[i] = reason_of(i) if callable(reason_of) else reason_of

        if command is not None:
            cmd = np.asarray(command, dtype=np.float64).reshape(b, -1)
            flag(~np.all(np.isfinite(cmd), axis=1), stop_text(StopCode.COMMAND, cfg))
        if prediction is not None:
            pred = np.asarray(prediction, dtype=np.float64).reshape(b, -1)
            flag(~np.all(np.isfinite(pred), axis=1), stop_text(StopCode.PREDICTION, cfg))
        flag(~np.all(np.isfinite(theta) & np.isfinite(omega), axis=1), stop_text(StopCode.STATE, cfg))
        flag(~np.all(np.isfinite(tau_motor), axis=1), stop_text(StopCode.TORQUE, cfg))

        def limit_reason(i: int) -> str:
            j = int(np.flatnonzero(over[i] | under[i])[0])
            return stop_text(StopCode.OVER if over[i, j] else StopCode.UNDER, cfg, j, theta[i, j])

        flag(np.any(over | under, axis=1), limit_reason)

        def saturation_reason(i: int) -> str:
            j = int(np.flatnonzero(sustained[i])[0])
            return stop_text(StopCode.SATURATION, cfg, j, self._sat_count[i, j])

        flag(np.any(sustained, axis=1), saturation_reason)

        newly = new != ""
        self.reasons[newly] = new[newly]
        self.stop_step[newly] = self._step
        self._step += 1
        return self.reasons.copy()

    def stop(self, mask: np.ndarray, reason: str) -> None:
        """Stop the running environments in ``mask`` ``(B,)`` with ``reason`` (e.g. a policy error)."""
        todo = np.asarray(mask, dtype=bool) & ~self.stopped
        self.reasons[todo] = reason
        self.stop_step[todo] = self._step

    def safe_torque(self, tau_motor: np.ndarray, omega: np.ndarray) -> np.ndarray:
        """Return ``tau_motor`` with stopped environments replaced by the damped hold torque."""
        tau_motor = np.asarray(tau_motor, dtype=np.float64)  # (B, 3)
        hold = damped_hold_torque(omega, self.config.damping_nms)
        return np.where(self.stopped[:, None], hold, tau_motor)
