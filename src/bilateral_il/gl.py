"""Which OpenGL backend MuJoCo renders with, and one clear error when none opens.

MuJoCo picks its offscreen backend from ``MUJOCO_GL`` once, when ``mujoco`` is first
imported. :func:`set_default_backend` (run by ``import bilateral_il``, before anything
imports ``mujoco``) fills it in when it is unset, on Linux only: ``egl`` when an EGL library
is installed (a GPU, or Mesa's llvmpipe on the CPU), else ``osmesa`` when OSMesa is; with
neither it stays unset (MuJoCo's GLFW default, which needs a display: rendering then fails
with :class:`RenderUnavailable`, and nothing else needs GL). A value the user set is kept.
See docs/videos.md.
"""

from __future__ import annotations

import ctypes.util
import os
import platform
import sys

from bilateral_il.errors import UserError

#: How to get a backend, for the one-line error (Debian/Ubuntu package names).
INSTALL_HINT = (
    "install EGL (apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri) "
    "or OSMesa (apt-get install libosmesa6, then MUJOCO_GL=osmesa)"
)
_VALID = ("egl", "osmesa", "glx", "glfw", "", "disable", "disabled", "off", "false", "0",
          "enable", "enabled", "on", "true", "1")  # fmt: skip


class RenderUnavailable(UserError):
    """No OpenGL context could be opened for offscreen rendering (exit code 2)."""


def set_default_backend(environ: os._Environ | dict | None = None) -> str | None:
    """Set ``MUJOCO_GL`` when it is unset (Linux): egl, else osmesa where only OSMesa exists.

    Returns the value now in effect (None: MuJoCo's own default is kept).
    """
    env = os.environ if environ is None else environ
    if env.get("MUJOCO_GL"):
        return env["MUJOCO_GL"]
    if platform.system() != "Linux" or (environ is None and "mujoco" in sys.modules):
        return None  # too late: mujoco has read MUJOCO_GL already
    # a backend whose library is missing can make ``import mujoco`` itself fail: only name one
    # that is installed
    for backend, library in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if ctypes.util.find_library(library) is not None:
            env["MUJOCO_GL"] = backend
            return backend
    return None


def check_backend_setting(environ: os._Environ | dict | None = None) -> None:
    """Refuse, in one line, a ``MUJOCO_GL`` that would make ``import mujoco`` itself fail.

    An unknown value raises in MuJoCo's import, and ``osmesa`` without libOSMesa crashes
    PyOpenGL's import: either would break every command, not only rendering.
    """
    env = os.environ if environ is None else environ
    value = env.get("MUJOCO_GL", "").lower().strip()
    if value not in _VALID and not (platform.system() != "Linux" and value in ("wgl", "cgl")):
        raise UserError(f"MUJOCO_GL={value!r} is not a backend MuJoCo knows; use egl, osmesa or glfw")
    if value == "egl" and ctypes.util.find_library("EGL") is None:
        raise UserError("MUJOCO_GL=egl but libEGL is not installed (apt-get install libegl1 libegl-mesa0)")
    if value == "osmesa" and ctypes.util.find_library("OSMesa") is None:
        raise UserError("MUJOCO_GL=osmesa but libOSMesa is not installed (apt-get install libosmesa6), "
                        "or use MUJOCO_GL=egl")  # fmt: skip


def backend() -> str:
    """The backend MuJoCo chose at its import (``MUJOCO_GL`` then), for messages."""
    try:
        from mujoco.rendering.classic import gl_context
    except ImportError:
        return os.environ.get("MUJOCO_GL", "") or "unset"
    return getattr(gl_context, "_MUJOCO_GL", "") or "unset"


def open_renderer(model, height: int, width: int):
    """A ``mujoco.Renderer`` of ``width`` x ``height`` pixels, or one line naming what to install.

    Raises
    ------
    RenderUnavailable
        When no OpenGL context opens (no EGL/OSMesa library, no device, rendering disabled).
    """
    import mujoco

    try:
        return mujoco.Renderer(model, height=height, width=width)
    except ValueError:
        raise  # a size beyond the offscreen buffer: a programming error, keep its traceback
    except Exception as exc:  # ImportError, RuntimeError, FatalError, EGL errors, ...
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0][:160]
        used, now = backend(), os.environ.get("MUJOCO_GL", "") or "unset"
        late = f" (mujoco was imported before MUJOCO_GL={now} was set)" if used != now else ""
        raise RenderUnavailable(
            f"cannot open an OpenGL context for rendering (MUJOCO_GL={used}{late}: {reason}); {INSTALL_HINT}"
        ) from None
