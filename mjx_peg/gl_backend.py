"""The OpenGL backend of MuJoCo's renderer when nobody chose one: EGL on a machine without a display.

MuJoCo reads `MUJOCO_GL` once, when `mujoco` is imported, and without it uses GLFW, which needs
a display: on a server or in CI, `mujoco.Renderer` (the headless video, the renderer's
reference tests) then fails. Importing `mjx_peg` first sets `MUJOCO_GL=egl` when there is no
display (Linux, neither `DISPLAY` nor `WAYLAND_DISPLAY`) and the variable is unset; a value you
set yourself is kept. EGL renders without a window (on a machine without a GPU, through Mesa's
software renderer: Debian's `libegl1 libegl-mesa0 libgl1-mesa-dri`).
"""

from __future__ import annotations

import os
import sys
from collections.abc import MutableMapping


def headless_backend(environ: MutableMapping[str, str] = os.environ, platform: str = sys.platform) -> str | None:
    """The backend to use when `MUJOCO_GL` is unset: "egl" on Linux without a display, else None (MuJoCo's own)."""
    if environ.get("MUJOCO_GL") or not platform.startswith("linux"):
        return None
    if environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"):
        return None
    return "egl"


def apply_default_backend(environ: MutableMapping[str, str] = os.environ, platform: str = sys.platform) -> bool:
    """Sets `MUJOCO_GL` to `headless_backend()` if that names one; True if it changed anything."""
    backend = headless_backend(environ, platform)
    if backend is None:
        return False
    environ["MUJOCO_GL"] = backend
    return True
