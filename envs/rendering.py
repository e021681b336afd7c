"""Headless OpenGL back-end selection for MuJoCo offscreen rendering.

MuJoCo reads ``MUJOCO_GL`` once, when it is first imported, and PyOpenGL fixes its platform on first
import, so the choice must be made before ``import mujoco``: ``envs`` calls :func:`configure_gl_backend`
first thing. With ``MUJOCO_GL`` unset it picks EGL when ``libEGL`` loads, else OSMesa when ``libOSMesa``
loads; :func:`make_renderer` turns a failure into one clear error.
"""

from __future__ import annotations

import ctypes
import os

_LIBRARIES = {"egl": ("libEGL.so.1", "libEGL.so"), "osmesa": ("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so")}
INSTALL_HINT = "install EGL (Debian: libegl1 libegl-mesa0) or OSMesa (libosmesa6), or set MUJOCO_GL"


def _loads(names: tuple[str, ...]) -> bool:
    for name in names:
        try:
            ctypes.CDLL(name)
            return True
        except OSError:
            continue
    return False


def configure_gl_backend() -> str | None:
    """Set ``MUJOCO_GL``/``PYOPENGL_PLATFORM`` to the first loadable headless back-end; return it."""
    if os.environ.get("MUJOCO_GL"):
        return os.environ["MUJOCO_GL"]
    for backend, names in _LIBRARIES.items():
        if _loads(names):
            os.environ["MUJOCO_GL"] = backend
            os.environ.setdefault("PYOPENGL_PLATFORM", backend)
            return backend
    return None


def make_renderer(model, height: int, width: int):
    """A ``mujoco.Renderer``, or a RuntimeError that names the back-end tried and how to fix it."""
    import mujoco

    backend = os.environ.get("MUJOCO_GL")
    if not backend:
        raise RuntimeError(f"offscreen rendering: neither EGL nor OSMesa could be loaded; {INSTALL_HINT}")
    try:
        return mujoco.Renderer(model, height, width)
    except Exception as err:  # mujoco raises FatalError / ImportError / ctypes errors
        raise RuntimeError(f"offscreen rendering failed with MUJOCO_GL={backend}: {err}; {INSTALL_HINT}") from err
