"""Stand-ins for tests and bootstrapping: procedural "scenes" and a Python reference of the paper's
five corruptions.

The corruption engine of record is the Rust `crt-corrupt` (services/corruption): training data for
shipped models comes from it (`crt-make-pairs --engine crt-corrupt`). This module exists so the unit
tests need no Rust build, and so training code could be exercised before the engine landed.
"""

from __future__ import annotations

import numpy as np

PAPER_CORRUPTIONS = ("centered-square", "gaussian-noise:0.2", "horizontal-lines:0.5", "horizontal-lines:0.2",
                     "water-drops")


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


def corrupt(img: np.ndarray, spec: str, rng: np.random.Generator) -> np.ndarray:
    """Python reference of the paper's five (approximate parameters; see crt-corrupt for the real ones)."""
    name, _, param = spec.partition(":")
    x = img.astype(np.float32) / 255.0
    h, w = x.shape[:2]
    if name == "centered-square":
        frac = float(param or 0.25)
        s = int(round(min(h, w) * frac))
        top, left = (h - s) // 2, (w - s) // 2
        x[top : top + s, left : left + s] = 0.0
    elif name == "gaussian-noise":
        x = x + rng.normal(0.0, float(param or 0.2), size=x.shape).astype(np.float32)
    elif name == "horizontal-lines":
        rows = rng.choice(h, size=int(round(h * float(param or 0.2))), replace=False)
        x[rows] = 0.0
    elif name == "water-drops":
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        for _ in range(int(param or 8)):
            cy, cx = rng.uniform(0, h), rng.uniform(0, w)
            r = rng.uniform(min(h, w) / 20, min(h, w) / 8)
            d2 = ((yy - cy) ** 2 + (xx - cx) ** 2) / (r * r)
            a = 0.6 * np.exp(-d2 * 2.0)[..., None]
            blurred = x.mean(axis=(0, 1), keepdims=True) * 0.5 + 0.4
            x = x * (1 - a) + blurred * a
    else:
        raise ValueError(f"unknown corruption {spec!r}; valid: {', '.join(PAPER_CORRUPTIONS)}")
    return (np.clip(x, 0, 1) * 255 + 0.5).astype(np.uint8)
