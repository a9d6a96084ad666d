"""Headless OpenGL for MuJoCo: EGL by default, OSMesa when EGL cannot make a context.

MuJoCo reads ``MUJOCO_GL`` once, when ``mujoco`` is first imported, so :func:`configure_gl` must run
before that import (the simulator modules import ``mujoco`` lazily for this reason). A value the
user set is kept as it is.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys

log = logging.getLogger(__name__)

# A child process tries the backend: a failed EGL probe can leave the parent's GL state unusable.
_PROBE = "import mujoco; from mujoco.{b} import GLContext; c = GLContext(8, 8); c.make_current(); c.free()"


def backend_works(backend: str, timeout_s: float = 60.0) -> bool:
    env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
    try:
        result = subprocess.run(
            [sys.executable, "-c", _PROBE.format(b=backend)], env=env, capture_output=True, timeout=timeout_s
        )
    except subprocess.TimeoutExpired:
        return False
    return result.returncode == 0


def configure_gl() -> str:
    """Sets ``MUJOCO_GL`` (and ``PYOPENGL_PLATFORM``) for headless rendering; returns the backend."""
    if "mujoco" in sys.modules and "MUJOCO_GL" not in os.environ:
        log.warning("mujoco was imported before configure_gl(): it may not find a headless GL backend")
    chosen = os.environ.get("MUJOCO_GL")
    if not chosen:
        chosen = "egl" if backend_works("egl") else "osmesa"
        if chosen == "osmesa":
            log.warning("EGL cannot create a context here; rendering with OSMesa (slower)")
    os.environ["MUJOCO_GL"] = chosen
    if chosen in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", chosen)
    return chosen
