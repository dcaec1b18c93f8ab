"""The CLI starts and renders (matplotlib fallback) on a machine without any OpenGL library.

The GL libraries are hidden from a fresh interpreter by a ``sitecustomize`` that makes
``ctypes.util.find_library`` and ``ctypes.CDLL`` fail for EGL, OSMesa, libGL and GLFW, as on a bare
GPU server or a slim container. Nothing may set ``MUJOCO_GL`` at import (that broke ``import mujoco``).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]

HIDE_GL = '''
import ctypes, ctypes.util
_HIDDEN = ("egl", "osmesa", "libgl.", "libgl_", "libglx", "glfw", "libopengl")
_find = ctypes.util.find_library
def _find_library(name):
    if name and any(h in ("lib" + name.lower() + ".") for h in _HIDDEN) or (name or "").lower() in ("gl", "egl", "osmesa", "glfw", "opengl"):
        return None
    return _find(name)
ctypes.util.find_library = _find_library
_init = ctypes.CDLL.__init__
def _cdll_init(self, name, *args, **kwargs):
    if name and any(h in str(name).lower() for h in _HIDDEN):
        raise OSError(f"{name}: hidden by the no-GL test")
    _init(self, name, *args, **kwargs)
ctypes.CDLL.__init__ = _cdll_init
'''


@pytest.fixture()
def no_gl_env(tmp_path):
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(HIDE_GL)
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY")}
    env["PYTHONPATH"] = os.pathsep.join([str(site), str(ROOT), env.get("PYTHONPATH", "")])
    env["JAX_PLATFORMS"] = "cpu"
    return env


def _run(args, env, cwd):
    return subprocess.run([sys.executable, "-m", "planners.cli", *args], env=env, cwd=cwd, capture_output=True,
                          text=True, timeout=600)


def test_gl_really_hidden(no_gl_env, tmp_path):
    probe = subprocess.run([sys.executable, "-c", "import ctypes.util; print(ctypes.util.find_library('EGL'))"],
                           env=no_gl_env, capture_output=True, text=True, timeout=60)
    assert probe.stdout.strip() == "None"


def test_cli_plans_and_draws_without_gl(no_gl_env, tmp_path):
    shown = _run(["hands", "show", "dora", "--out", str(tmp_path / "dora.png")], no_gl_env, tmp_path)
    assert shown.returncode == 0, shown.stderr[-2000:]
    assert "(matplotlib)" in shown.stdout
    assert "drawing with matplotlib" in shown.stderr
    import matplotlib.image

    pixels = matplotlib.image.imread(tmp_path / "dora.png")
    assert pixels.std() > 0.01  # not blank

    swept = _run(["sweep", "--hand", "dora", "--object", "sphere", "--poses", "4", "--attempts", "1", "--max-steps", "20",
                  "--quiet", "--out", str(tmp_path / "sweep")], no_gl_env, tmp_path)
    assert swept.returncode == 0, swept.stderr[-2000:]
    assert (tmp_path / "sweep" / "results.json").exists()
    assert np.load(tmp_path / "sweep" / "grasps.npz")["q"].shape[0] == 4


def test_a_user_mujoco_gl_without_its_library_does_not_break_the_cli(no_gl_env, tmp_path):
    env = dict(no_gl_env, MUJOCO_GL="egl")  # as set in a user's shell profile, on a machine without libEGL
    listed = _run(["hands", "list"], env, tmp_path)
    assert listed.returncode == 0, listed.stderr[-2000:]
    assert "allegro" in listed.stdout and "MUJOCO_GL=egl but libEGL was not found" in listed.stderr
