"""Offscreen rendering for the tabletop: one headless GL renderer per env."""

from __future__ import annotations

import mujoco

from sa_moe.plugins.envs.base import EnvError


def make_renderer(model: mujoco.MjModel, size: int) -> mujoco.Renderer:
    """An offscreen renderer: the MUJOCO_GL backend (EGL by default), then EGL, then OSMesa.

    The backend is set explicitly, so a process that imported mujoco before MUJOCO_GL was set
    (and so got GLFW, which needs a display) still renders headless; else a clear error.
    """
    import os

    from mujoco.rendering.classic import gl_context

    wanted = os.environ.get("MUJOCO_GL", "egl").lower()
    order = [b for b in dict.fromkeys([wanted, "egl", "osmesa"]) if b in ("egl", "osmesa", "glfw")]
    errors = []
    for backend in order:
        try:
            module = __import__(f"mujoco.{backend}", fromlist=["GLContext"])
            if getattr(gl_context, "GLContext", None) is not module.GLContext:
                gl_context.GLContext = module.GLContext
            return mujoco.Renderer(model, size, size)
        except Exception as e:  # noqa: BLE001 - GL backends raise many kinds of errors
            errors.append(f"{backend}: {e}")
    raise EnvError(
        "tabletop: cannot create an offscreen OpenGL context ("
        + "; ".join(errors)
        + "). Install EGL (libegl1) or OSMesa (apt-get install libosmesa6; MUJOCO_GL=osmesa "
        "PYOPENGL_PLATFORM=osmesa), or pass image_size=None for the state-only mode"
    )
