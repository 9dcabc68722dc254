"""Headless OpenGL backend selection for MuJoCo rendering. Import-light: must run before ``import mujoco``.

EGL with Mesa's software rasterizer works without a GPU or display (Debian: ``libegl1 libgl1-mesa-dri``);
on a GPU machine the vendor's EGL is used. OSMesa (``libosmesa6``) is the fallback.
"""

from __future__ import annotations

import ctypes.util
import os

GL_HELP = ("no OpenGL backend for offscreen rendering: install Mesa's EGL (`apt-get install libegl1 "
           "libgl1-mesa-dri`, then MUJOCO_GL=egl) or OSMesa (`apt-get install libosmesa6`, MUJOCO_GL=osmesa)")


_LIBS = {"egl": "EGL", "osmesa": "OSMesa"}


def select_gl_backend() -> str | None:
    """Set MUJOCO_GL to an available headless backend (egl, then osmesa) unless the user chose one."""
    if os.environ.get("MUJOCO_GL"):
        return os.environ["MUJOCO_GL"]
    for backend, lib in _LIBS.items():
        if ctypes.util.find_library(lib):
            os.environ["MUJOCO_GL"] = backend
            if backend == "osmesa":
                os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
            else:
                os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
            return backend
    return None


def gl_unavailable() -> str | None:
    """Why rendering cannot work, checked before ``import mujoco``: ``MUJOCO_GL`` names a backend whose library is
    not installed (mujoco's import would then fail deep inside PyOpenGL). None when nothing is known to be wrong."""
    backend = os.environ.get("MUJOCO_GL", "").strip().lower()
    lib = _LIBS.get(backend)
    if lib and not ctypes.util.find_library(lib):
        return f"MUJOCO_GL={backend}, but lib{lib} is not installed; {GL_HELP}"
    return None
