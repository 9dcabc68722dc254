"""Headless OpenGL backend selection for MuJoCo rendering. Import-light: must run before ``import mujoco``.

EGL with Mesa's software rasterizer works without a GPU or display (Debian: ``libegl1 libgl1-mesa-dri``);
on a GPU machine the vendor's EGL is used. OSMesa (``libosmesa6``) is the fallback.
"""

from __future__ import annotations

import ctypes.util
import os

GL_HELP = ("no OpenGL backend for offscreen rendering: install Mesa's EGL (`apt-get install libegl1 "
           "libgl1-mesa-dri`, then MUJOCO_GL=egl) or OSMesa (`apt-get install libosmesa6`, MUJOCO_GL=osmesa)")


def select_gl_backend() -> str | None:
    """Set MUJOCO_GL to an available headless backend (egl, then osmesa) unless the user chose one."""
    if os.environ.get("MUJOCO_GL"):
        return os.environ["MUJOCO_GL"]
    for backend, lib in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if ctypes.util.find_library(lib):
            os.environ["MUJOCO_GL"] = backend
            if backend == "osmesa":
                os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
            else:
                os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
            return backend
    return None
