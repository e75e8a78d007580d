"""OpenHaptics' HD API (``libHD.so``) through ctypes: the few calls a joint-space loop needs.

Constant values and C signatures are those of OpenHaptics 3.x ``HD/hd.h`` and
``HD/hdDefines.h`` (the same values pyOpenHaptics 1.0.1 carries in ``hd_define.py``)::

    HHD            hdInitDevice(HDstring pConfigName);          HHD = unsigned int
    void           hdDisableDevice(HHD hHD);
    void           hdMakeCurrentDevice(HHD hHD);
    void           hdBeginFrame(HHD hHD);   void hdEndFrame(HHD hHD);
    void           hdEnable(HDenum cap);    void hdDisable(HDenum cap);
    HDboolean      hdIsEnabled(HDenum cap);                      HDboolean = unsigned char
    void           hdGetDoublev(HDenum pname, HDdouble *params);
    void           hdSetDoublev(HDenum pname, const HDdouble *params);
    HDErrorInfo    hdGetError(void);        struct {HDerror errorCode; int internalErrorCode; HHD hHD;}
    HDenum         hdCheckCalibration(void);
    void           hdStartScheduler(void);  void hdStopScheduler(void);
    HDSchedulerHandle hdScheduleAsynchronous(HDSchedulerCallback cb, void *pUserData,
                                             HDushort nPriority);   handle = unsigned long
    void           hdUnschedule(HDSchedulerHandle h);
    typedef HDCallbackCode (*HDSchedulerCallback)(void *pUserData);  HDCallbackCode = unsigned int

We call ``libHD.so`` directly rather than through pyOpenHaptics: that wrapper has no
``hdMakeCurrentDevice`` (needed for two devices in one servo loop), no
``hdCheckCalibration`` and no joint-torque setter, prints on every init, and loads the
library at import. The library is loaded by its name, ``libHD.so``, so the dynamic linker
finds OpenHaptics' copy (``/usr/lib``, ``LD_LIBRARY_PATH``); ``BILATERAL_IL_LIBHD`` or an
explicit path (``--libhd``) point elsewhere, e.g. at the test stand-in.
"""

from __future__ import annotations

import ctypes
import os

from bilateral_il.errors import UserError

LIBRARY_NAME = "libHD.so"
LIBRARY_ENV = "BILATERAL_IL_LIBHD"

# hdDefines.h
HD_SUCCESS = 0x0000
HD_INVALID_HANDLE = 0xFFFFFFFF
HD_CALLBACK_DONE = 0
HD_CALLBACK_CONTINUE = 1
HD_CURRENT_JOINT_ANGLES = 0x2100
"""3 doubles [rad]: base, shoulder ("thigh"), elbow (absolute, through the parallelogram)."""
HD_CURRENT_JOINT_TORQUE = 0x2703
"""3 doubles [mN m] set inside a frame: base, shoulder, elbow motor torques."""
HD_NOMINAL_MAX_TORQUE_CONTINUOUS_FORCE = 0x2623
HD_DEVICE_MODEL_TYPE = 0x2501
HD_DEVICE_SERIAL_NUMBER = 0x2504
HD_FORCE_OUTPUT = 0x4000
HD_MAX_SCHEDULER_PRIORITY = (1 << 16) - 1
HD_CALIBRATION_OK = 0x5000
HD_CALIBRATION_NEEDS_UPDATE = 0x5001
HD_CALIBRATION_NEEDS_MANUAL_INPUT = 0x5002

HHD = ctypes.c_uint
HDenum = ctypes.c_uint
HDSchedulerHandle = ctypes.c_ulong
#: The servo-loop callback type ``HDCallbackCode (*)(void *)``.
HDSchedulerCallback = ctypes.CFUNCTYPE(ctypes.c_uint, ctypes.c_void_p)


class HDErrorInfo(ctypes.Structure):
    _fields_ = [("errorCode", ctypes.c_uint), ("internalErrorCode", ctypes.c_int), ("hHD", HHD)]


class HDError(RuntimeError):
    """An HD call reported an error (``hdGetError``)."""

    def __init__(self, where: str, code: int, internal: int) -> None:
        super().__init__(f"{where}: HD error 0x{code:04x} (internal {internal})")
        self.code = code


_SIGNATURES: dict[str, tuple[list, object]] = {
    "hdInitDevice": ([ctypes.c_char_p], HHD),
    "hdDisableDevice": ([HHD], None),
    "hdMakeCurrentDevice": ([HHD], None),
    "hdBeginFrame": ([HHD], None),
    "hdEndFrame": ([HHD], None),
    "hdEnable": ([HDenum], None),
    "hdDisable": ([HDenum], None),
    "hdIsEnabled": ([HDenum], ctypes.c_ubyte),
    "hdGetDoublev": ([HDenum, ctypes.POINTER(ctypes.c_double)], None),
    "hdSetDoublev": ([HDenum, ctypes.POINTER(ctypes.c_double)], None),
    "hdGetError": ([], HDErrorInfo),
    "hdCheckCalibration": ([], HDenum),
    "hdStartScheduler": ([], None),
    "hdStopScheduler": ([], None),
    "hdScheduleAsynchronous": ([HDSchedulerCallback, ctypes.c_void_p, ctypes.c_ushort], HDSchedulerHandle),
    "hdUnschedule": ([HDSchedulerHandle], None),
}


class HDLibrary:
    """``libHD.so`` with its argument and return types declared.

    Parameters
    ----------
    path : str, optional
        Library to load; default ``$BILATERAL_IL_LIBHD``, else ``"libHD.so"`` by name.

    Raises
    ------
    UserError
        When the library cannot be loaded or lacks a function we call.
    """

    def __init__(self, path: str | None = None) -> None:
        self.path = path or os.environ.get(LIBRARY_ENV) or LIBRARY_NAME
        try:
            self.lib = ctypes.CDLL(self.path)
        except OSError as exc:
            raise UserError(
                f"cannot load {self.path} (OpenHaptics HD API): {exc}; install OpenHaptics "
                f"(docs/hardware.md) or point {LIBRARY_ENV} / --libhd at libHD.so"
            ) from None
        for name, (argtypes, restype) in _SIGNATURES.items():
            try:
                fn = getattr(self.lib, name)
            except AttributeError:
                raise UserError(f"{self.path} has no {name}; is it OpenHaptics' libHD.so?") from None
            fn.argtypes = argtypes
            fn.restype = restype
            setattr(self, name, fn)

    def error(self) -> HDErrorInfo | None:
        """The pending error (``hdGetError``), None when there is none."""
        info = self.hdGetError()
        return None if info.errorCode == HD_SUCCESS else info

    def check(self, where: str) -> None:
        """Raise :class:`HDError` if an HD call since the last check failed."""
        info = self.error()
        if info is not None:
            raise HDError(where, info.errorCode, info.internalErrorCode)
