"""Procedural clean sets, for tests and for exercising training without a simulator.

Frames are table-top-like scenes (a shaded background, a few flat boxes and discs), seeded, written
through the same :class:`~crt_bridge.data.clean_set.CleanSetWriter` as the simulator recorders, so
``crt-corrupt --pairs`` pairs them like any other clean set.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from crt_bridge.data.clean_set import CleanSetWriter, Episode, set_meta


def scene(h: int, w: int, rng: np.random.Generator) -> np.ndarray:
    """A table-top-like frame: a shaded background, a few flat boxes and discs, uint8 [H,W,3]."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    base = rng.uniform(0.2, 0.8, size=3).astype(np.float32)
    img = base[None, None, :] * (0.7 + 0.3 * (yy / h))[..., None]
    for _ in range(rng.integers(3, 7)):
        color = rng.uniform(0, 1, size=3).astype(np.float32)
        cy, cx = rng.uniform(0, h), rng.uniform(0, w)
        if rng.random() < 0.5:
            hh, ww = rng.uniform(h / 12, h / 4), rng.uniform(w / 12, w / 4)
            m = (np.abs(yy - cy) < hh) & (np.abs(xx - cx) < ww)
        else:
            r = rng.uniform(min(h, w) / 16, min(h, w) / 6)
            m = (yy - cy) ** 2 + (xx - cx) ** 2 < r * r
        img[m] = color * (0.8 + 0.2 * (1 - yy[m] / h))[..., None]
    return (np.clip(img, 0, 1) * 255).astype(np.uint8)




def record_synthetic(out: Path, *, episodes: int, steps: int, size: int, seed: int = 0,
                     task: str = "synthetic/scenes", camera: str | list[str] = "camera",
                     state_dim: int | None = None) -> CleanSetWriter:
    """A clean set of ``episodes`` x ``steps`` procedural frames of one camera (or of each of a list
    of cameras, a scene each); with ``state_dim``, each step also gets a seeded random state of
    that size (for running a policy on the set)."""
    cameras = [camera] if isinstance(camera, str) else list(camera)
    rng = np.random.default_rng(seed)
    writer = CleanSetWriter(out, set_meta("synthetic", "crt_bridge.data.synthetic.scene", [task], size, size, cameras,
                                          seed, 1))
    try:
        for episode in range(episodes):
            images = [{name: scene(size, size, rng) for name in cameras} for _ in range(steps)]
            states = [rng.uniform(-1, 1, state_dim).tolist() for _ in range(steps)] if state_dim else None
            writer.keep(Episode(task, "synthetic scene", episode, images, True, {}, states), seed, every=1)
    finally:
        writer.close()
    return writer
