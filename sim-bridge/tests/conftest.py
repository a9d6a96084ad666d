"""Fixtures of the simulator tests: a fresh loopback port, processes that are always cleaned up, and
a skip (with the reason) only where no headless GL backend can render at all."""

from __future__ import annotations

import functools
import os
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent


@functools.cache
def _gl_backend() -> str | None:
    from crt_bridge.sim.gl import backend_works

    wanted = os.environ.get("MUJOCO_GL")
    for backend in [wanted] if wanted else ["egl", "osmesa"]:
        if backend_works(backend):
            return backend
    return None


@pytest.fixture
def gl():
    """Skips when neither EGL nor OSMesa can make a GL context (no renderer: the simulators cannot
    produce a frame). scripts/setup.sh installs both; a missing Python package fails, not skips."""
    backend = _gl_backend()
    if backend is None:
        pytest.skip("no headless OpenGL here: neither EGL nor OSMesa can create a context (install libegl1/libosmesa6)")
    os.environ["MUJOCO_GL"] = backend
    return backend


@pytest.fixture
def console_script():
    """The path of one of this package's console scripts, next to the running Python."""

    def locate(name: str) -> str:
        path = BIN / name
        if not path.exists():
            pytest.fail(f"{path} is missing: pip install -e sim-bridge (scripts/setup.sh does)")
        return str(path)

    return locate
