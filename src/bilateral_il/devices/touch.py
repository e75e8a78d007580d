"""A real 3D Systems Touch, B = 1, through OpenHaptics' HD API (``libHD.so``, ctypes).

Joint map (HD ↔ ours). OpenHaptics reports ``HD_CURRENT_JOINT_ANGLES`` q = (base,
shoulder, elbow) in rad, the elbow as its absolute pitch through the parallelogram, the
base positive the other way round from ours. Our joints (DESIGN.md §2) are::

    θ1 = −q1,   θ2 = q2,   θ3 = q3 − q2          θ = A q   (A = JOINT_MAP)

Torques do work on the same motion, τᵀ dθ = τ_hdᵀ dq, so ``τ_hd = Aᵀ τ``; the HD API
takes ``HD_CURRENT_JOINT_TORQUE`` in mN m, hence ``τ_hd [mN m] = 1000 · Aᵀ τ [N m]``.
Limits are enforced twice: in our joints (``torque_limit_nm``, what the controller
knows) and after the map in the device's own units (``device_limit_mnm`` per motor), so a
mapped combination can never exceed what a motor may get. What was really applied is
mapped back (``A⁻ᵀ``) and returned, as the device interface asks (devices/base.py).

Only the servo loop (:mod:`bilateral_il.runtime.clocks`) calls :meth:`get_observation`
and :meth:`send_action`, between :meth:`begin_frame` and :meth:`end_frame` of the HD
scheduler's callback; force output stays off until :meth:`enable_force`.
NOT RUN ON HARDWARE here (no Touch on the build machines): the joint signs follow what
Touch users report; docs/hardware.md says how to check them on your device.
"""

from __future__ import annotations

import ctypes

import numpy as np

from bilateral_il.devices import hdapi
from bilateral_il.devices.base import DEVICES, Device
from bilateral_il.errors import UserError

#: θ = A q (our joints from the HD joints).
JOINT_MAP = np.array([[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 1.0]])
#: τ_hd = Aᵀ τ (HD joint torques from ours; both in N m before the ×1000).
TORQUE_MAP = JOINT_MAP.T.copy()
_TORQUE_MAP_INV = np.linalg.inv(TORQUE_MAP)
MNM_PER_NM = 1000.0

#: hdCheckCalibration's answers in words.
CALIBRATION = {
    hdapi.HD_CALIBRATION_OK: "ok",
    hdapi.HD_CALIBRATION_NEEDS_UPDATE: "needs an update (put the stylus in the inkwell)",
    hdapi.HD_CALIBRATION_NEEDS_MANUAL_INPUT: "needs manual calibration (run Touch Diagnostic)",
}


def hd_to_ours(q_hd: np.ndarray) -> np.ndarray:
    """Our joint angles ``(3,)`` [rad] from HD joint angles ``(3,)`` [rad]."""
    return JOINT_MAP @ np.asarray(q_hd, dtype=float)


def ours_to_hd_mnm(tau_nm: np.ndarray) -> np.ndarray:
    """HD joint torques ``(3,)`` [mN m] from our joint torques ``(3,)`` [N m]."""
    return MNM_PER_NM * (TORQUE_MAP @ np.asarray(tau_nm, dtype=float))


def hd_mnm_to_ours(tau_hd_mnm: np.ndarray) -> np.ndarray:
    """Our joint torques ``(3,)`` [N m] from HD joint torques ``(3,)`` [mN m]."""
    return _TORQUE_MAP_INV @ (np.asarray(tau_hd_mnm, dtype=float) / MNM_PER_NM)


def calibration_problem(name: str, code: int) -> str:
    """The refusal for device ``name`` whose ``hdCheckCalibration`` said ``code`` ("" if ok)."""
    if code == hdapi.HD_CALIBRATION_OK:
        return ""
    state = CALIBRATION.get(code, f"unknown calibration state 0x{code:04x}")
    return f"Touch device {name!r} is not calibrated: {state}"


@DEVICES.register("touch")
class TouchDevice(Device):
    """One Touch opened by its configuration name (Touch Setup's "Device Name").

    Parameters
    ----------
    name : str
        Name passed to ``hdInitDevice``.
    lib : HDLibrary, optional
        The loaded HD API; default ``HDLibrary()`` (``libHD.so`` by name).
    torque_limit_nm : float
        Limit per joint in our joints [N m].
    device_limit_mnm : float
        Limit per motor in HD units [mN m], applied after the joint map.
    """

    def __init__(
        self, name: str, lib: hdapi.HDLibrary | None = None, torque_limit_nm: float = 0.35,
        device_limit_mnm: float = 350.0,
    ) -> None:  # fmt: skip
        self.name = name
        self.lib = lib
        self.batch_size = 1
        self.torque_limit_nm = np.full(3, float(torque_limit_nm))
        self.device_limit_mnm = float(device_limit_mnm)
        self.force_scale = 1.0
        """Factor on every torque sent (the runtime's ramp-in, 0 → 1)."""
        self.handle: int | None = None
        self.last_sent_mnm = np.zeros(3)
        self._q = (ctypes.c_double * 3)()
        self._tau = (ctypes.c_double * 3)()

    # -- outside the servo loop ---------------------------------------------------------
    def connect(self) -> None:
        """``hdInitDevice(name)``, force output off; one line when the device is not found."""
        if self.handle is not None:
            return
        if self.lib is None:
            self.lib = hdapi.HDLibrary()
        lib = self.lib
        handle = lib.hdInitDevice(self.name.encode())
        err = lib.error()
        if handle == hdapi.HD_INVALID_HANDLE or err is not None:
            code = f"HD error 0x{err.errorCode:04x}" if err is not None else "invalid handle"
            raise UserError(
                f"Touch device {self.name!r} not found (hdInitDevice: {code}); check that it is "
                "plugged in and that the name matches Touch Setup's device name"
            )
        self.handle = int(handle)
        lib.hdMakeCurrentDevice(self.handle)
        lib.hdDisable(hdapi.HD_FORCE_OUTPUT)

    def calibration_code(self) -> int:
        """``hdCheckCalibration``'s answer (``HD_CALIBRATION_*``)."""
        self._current()
        return int(self.lib.hdCheckCalibration())

    def calibration(self) -> str:
        """``hdCheckCalibration`` in words: ``"ok"`` or what is needed."""
        code = self.calibration_code()
        return CALIBRATION.get(code, f"unknown calibration state 0x{code:04x}")

    def disconnect(self) -> None:
        """Motors off (``hdDisable(HD_FORCE_OUTPUT)``), then ``hdDisableDevice``."""
        if self.handle is None:
            return
        self.disable_force()
        self.lib.hdDisableDevice(self.handle)
        self.handle = None

    # -- force output ---------------------------------------------------------------------
    def enable_force(self) -> None:
        self._current()
        self.lib.hdEnable(hdapi.HD_FORCE_OUTPUT)

    def disable_force(self) -> None:
        self._current()
        self.lib.hdDisable(hdapi.HD_FORCE_OUTPUT)

    def force_enabled(self) -> bool:
        self._current()
        return bool(self.lib.hdIsEnabled(hdapi.HD_FORCE_OUTPUT))

    # -- inside the servo callback ----------------------------------------------------------
    def begin_frame(self) -> None:
        self.lib.hdBeginFrame(self.handle)

    def end_frame(self) -> None:
        self.lib.hdEndFrame(self.handle)

    def get_observation(self) -> np.ndarray:
        """Joint angles ``(1, 3)`` [rad] in our convention (``HD_CURRENT_JOINT_ANGLES``)."""
        self._current()
        self.lib.hdGetDoublev(hdapi.HD_CURRENT_JOINT_ANGLES, self._q)
        return hd_to_ours(np.frombuffer(self._q, dtype=np.float64))[None, :]

    def send_action(self, tau_motor_nm: np.ndarray) -> np.ndarray:
        """Clip, scale by :attr:`force_scale`, map to mN m, clip per motor, send; return applied [N m]."""
        applied = self.clip(np.asarray(tau_motor_nm, dtype=float).reshape(1, 3))[0] * self.force_scale
        tau_hd = np.clip(ours_to_hd_mnm(applied), -self.device_limit_mnm, self.device_limit_mnm)
        self._send_mnm(tau_hd)
        return hd_mnm_to_ours(tau_hd)[None, :]

    def send_zero(self) -> None:
        """Zero torque on every motor (inside a frame)."""
        self._send_mnm(np.zeros(3))

    def _send_mnm(self, tau_hd_mnm: np.ndarray) -> None:
        self._current()
        self._tau[:] = [float(v) for v in tau_hd_mnm]
        self.lib.hdSetDoublev(hdapi.HD_CURRENT_JOINT_TORQUE, self._tau)
        self.last_sent_mnm = np.asarray(tau_hd_mnm, dtype=float).copy()

    def _current(self) -> None:
        if self.handle is None:
            raise RuntimeError(f"Touch device {self.name!r} is not connected")
        self.lib.hdMakeCurrentDevice(self.handle)
