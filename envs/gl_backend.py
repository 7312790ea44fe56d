"""Pick MuJoCo's OpenGL backend for headless offscreen rendering.

MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco`` is first imported, and defaults to GLFW, which needs a
display. On a machine without one (CI, servers) we choose EGL (Mesa's software EGL works without a GPU;
Debian packages libegl1 + libegl-mesa0 + libgl1-mesa-dri, present on the stock images) or, failing that,
OSMesa. A value the user has set is never changed.
"""
from __future__ import annotations

import ctypes
import os
import sys

_LIBRARIES = {"egl": ("libEGL.so.1", "libEGL.so"), "osmesa": ("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so")}


def _loadable(names) -> bool:
    for name in names:
        try:
            ctypes.CDLL(name)
            return True
        except OSError:
            continue
    return False


def choose_headless_gl_backend() -> str | None:
    """Set ``MUJOCO_GL`` (and the matching ``PYOPENGL_PLATFORM``) when there is no display.

    Returns the backend in force afterwards (``None`` when MuJoCo's own default applies). Must run before
    ``mujoco`` is imported to have an effect; later calls only report.
    """
    current = os.environ.get("MUJOCO_GL")
    if current:
        return current
    if not sys.platform.startswith("linux") or os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return None
    if "mujoco" in sys.modules:  # too late: mujoco has already chosen
        return None
    for backend, names in _LIBRARIES.items():
        if _loadable(names):
            os.environ["MUJOCO_GL"] = backend
            os.environ.setdefault("PYOPENGL_PLATFORM", backend)
            return backend
    return None
