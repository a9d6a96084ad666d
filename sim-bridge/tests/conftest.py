"""Fixtures of the simulator tests: a fresh loopback port, processes that are always cleaned up, a
skip (with the reason) only where no headless GL backend can render at all, and a tiny
demonstration set for the training tests."""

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


@pytest.fixture
def tiny_demos(tmp_path) -> Path:
    """A LeRobotDataset of random 32² frames: two tasks (reach, push), three 6-step episodes each,
    enough for crt-vla-train to split off a validation episode per task."""
    import numpy as np

    from crt_bridge.vla.collect import Episode
    from crt_bridge.vla.dataset import write_lerobot

    size, steps = 32, 6
    rng = np.random.default_rng(0)

    def episode(name: str) -> Episode:
        images = [rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for _ in range(steps)]
        return Episode(task=f"metaworld/{name}-v3", instruction=name, sigma=0.0, success=True,
                       images={"corner2": images},
                       states=[rng.normal(size=4).astype(np.float32) for _ in range(steps)],
                       actions=[rng.uniform(-1, 1, size=4).astype(np.float32) for _ in range(steps)])

    root = tmp_path / "demos"
    write_lerobot(root, (episode(name) for name in ("reach", "push") for _ in range(3)),
                  repo_id="crt/test-train", cameras=["corner2"], size=size)
    return root


@pytest.fixture
def lerobot_offline(monkeypatch, tmp_path):
    """LeRobot and its datasets confined to this test: no hub, LeRobot's home in the test's folder,
    and the Arrow copy that ``datasets`` keeps of every parquet it reads there too, not in ~/.cache."""
    import datasets

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_LEROBOT_HOME", str(tmp_path / "lerobot-home"))
    monkeypatch.setattr(datasets.config, "HF_DATASETS_CACHE", tmp_path / "hf-datasets")
