"""The OpenGL backend of MuJoCo's renderer when nobody chose one: EGL (else OSMesa) without a display.

MuJoCo reads `MUJOCO_GL` once, when `mujoco` is imported, and without it uses GLFW, which needs
a display: on a server or in CI, `mujoco.Renderer` (the headless video, the renderer's
reference tests) then fails. Importing `mjx_peg` first sets `MUJOCO_GL=egl` when there is no
display (Linux, neither `DISPLAY` nor `WAYLAND_DISPLAY`) and the variable is unset; a value you
set yourself is kept. EGL renders without a window (on a machine without a GPU, through Mesa's
software renderer: Debian's `libegl1 libegl-mesa0 libgl1-mesa-dri`); where no EGL library is
installed and OSMesa is (`libosmesa6`), `MUJOCO_GL=osmesa` instead. `describe_backend()` says
which is in use and why, for the programs that render to print.
"""

from __future__ import annotations

import ctypes.util
import os
import sys
from collections.abc import Callable, MutableMapping

_CHOSEN = "MJX_PEG_CHOSE_MUJOCO_GL"
"""Set beside MUJOCO_GL when this module chose it (so `describe_backend` can say so)."""


def headless_backend(
    environ: MutableMapping[str, str] = os.environ,
    platform: str = sys.platform,
    find_library: Callable[[str], str | None] = ctypes.util.find_library,
) -> str | None:
    """The backend to use when `MUJOCO_GL` is unset, on Linux without a display: "egl", or
    "osmesa" where only OSMesa's library is installed; else None (MuJoCo's own choice, GLFW)."""
    if environ.get("MUJOCO_GL") or not platform.startswith("linux"):
        return None
    if environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY"):
        return None
    if find_library("EGL") is None and find_library("OSMesa") is not None:
        return "osmesa"
    return "egl"


def apply_default_backend(environ: MutableMapping[str, str] = os.environ, platform: str = sys.platform) -> bool:
    """Sets `MUJOCO_GL` to `headless_backend()` if that names one; True if it changed anything."""
    backend = headless_backend(environ, platform)
    if backend is None:
        return False
    environ["MUJOCO_GL"] = backend
    environ[_CHOSEN] = backend
    return True


def describe_backend(environ: MutableMapping[str, str] = os.environ) -> str:
    """Which OpenGL backend MuJoCo's renderer uses, and who chose it, in a few words."""
    backend = environ.get("MUJOCO_GL")
    if backend is None:
        return "MUJOCO_GL unset: GLFW (a display)"
    if environ.get(_CHOSEN) == backend:
        return f"MUJOCO_GL={backend} (chosen by mjx_peg: no display)"
    return f"MUJOCO_GL={backend}"
