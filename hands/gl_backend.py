"""Choosing MuJoCo's OpenGL back end for offscreen rendering, only when something renders.

MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco`` is first imported, and a back end whose libraries
are missing (``MUJOCO_GL=egl`` on a machine without libEGL) then breaks ``import mujoco`` itself.
Planning needs no GL at all, so nothing in this project sets ``MUJOCO_GL`` at import time. A
command that renders calls :func:`choose_gl_backend` BEFORE anything imports ``mujoco``: it keeps a
``MUJOCO_GL`` the user set, else tries each candidate (EGL, then OSMesa) in a short subprocess that
creates a tiny ``mujoco.Renderer``, and sets the first that works. If none works it sets
``MUJOCO_GL=disable`` (``import mujoco`` then skips GL entirely) and rendering falls back to
matplotlib (:func:`hands.render.render_hand`) with one message.

This module must not import ``mujoco`` (that would fix the back end before it is chosen).
"""

from __future__ import annotations

import os
import subprocess
import sys

CANDIDATES = ("egl", "osmesa")
PROBE_TIMEOUT_S = 60.0
_PROBE = ("import mujoco\n"
          "model = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom size=\"0.1\"/></worldbody></mujoco>')\n"
          "renderer = mujoco.Renderer(model, 16, 16)\n"
          "renderer.update_scene(mujoco.MjData(model))\n"
          "renderer.render()\n"
          "renderer.close()\n")


def probe(backend: str, timeout: float = PROBE_TIMEOUT_S) -> bool:
    """Whether MuJoCo can render offscreen with ``MUJOCO_GL=backend`` (checked in a subprocess)."""
    env = dict(os.environ, MUJOCO_GL=backend)
    if backend == "egl":
        env.setdefault("PYOPENGL_PLATFORM", "egl")
    elif backend == "osmesa":
        env.setdefault("PYOPENGL_PLATFORM", "osmesa")
    try:
        done = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, timeout=timeout)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return done.returncode == 0


def choose_gl_backend(candidates=CANDIDATES) -> str | None:
    """Set ``MUJOCO_GL`` for this process (module docstring) and return it; ``None`` when it is too
    late to choose (``mujoco`` already imported) and the user set nothing."""
    if os.environ.get("MUJOCO_GL"):
        return os.environ["MUJOCO_GL"]
    if "mujoco" in sys.modules:
        return None
    for backend in candidates:
        if probe(backend):
            os.environ["MUJOCO_GL"] = backend
            return backend
    os.environ["MUJOCO_GL"] = "disable"
    return "disable"


_LIBRARIES = {"egl": "EGL", "osmesa": "OSMesa"}


def guard_user_setting() -> str | None:
    """A ``MUJOCO_GL`` of ``egl``/``osmesa`` whose library is missing would break ``import mujoco``
    (planning included): then say so on stderr and switch GL off (rendering falls back to matplotlib).
    Returns the message, or None. Call before anything imports ``mujoco``."""
    import ctypes.util

    backend = os.environ.get("MUJOCO_GL", "").lower().strip()
    library = _LIBRARIES.get(backend)
    if library is None or "mujoco" in sys.modules or ctypes.util.find_library(library) is not None:
        return None
    message = (f"note: MUJOCO_GL={backend} but lib{library} was not found; OpenGL rendering is off for this run "
               "(pictures are drawn with matplotlib)")
    print(message, file=sys.stderr)
    os.environ["MUJOCO_GL"] = "disable"
    return message
