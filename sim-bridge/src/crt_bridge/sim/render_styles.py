"""Render styles: how the same scene can look to a deployed camera, for the detector's data.

A deployed robot sees lighting, cameras and render pipelines no training set had. The corruption
detector (``crt-node --gate detect``) must not mistake that for a corruption, so its data is
rendered in several styles and whole styles are held out for its test (``models/gate/``).

A style is a render quality, a supersampling factor and per-episode jitter of the lights and the
camera, drawn from the episode's own generator, so any frame can be rendered again:

- ``fast``: the closed loop's renderer (no shadows, reflections or multisampling), no jitter.
- ``fast-jitter``: the same with mild light and camera jitter.
- ``fast-wide``: the same with wider light (and tint) and camera jitter, short of ``relit``'s.
- ``default``: MuJoCo's default quality (shadows, reflections, 4x multisampling), mild jitter.
- ``default-plain``: default quality, no jitter (the LIBERO closed loop's frames).
- ``supersampled``: default quality rendered at 4x the side and area-averaged down, as a
  higher-resolution camera downscaled would look, mild jitter.
- ``relit``: fast, with strong light jitter (intensity and colour) and a moved camera.

Jitter changes the MuJoCo model in place and is undone before the next draw, so a simulator
with style ``fast`` renders exactly what it rendered before styles existed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RenderStyle:
    name: str
    # "fast": shadows, reflections and multisampling off; "default": MuJoCo's own settings.
    quality: str
    # Render at side x supersample and average supersample x supersample blocks down.
    supersample: int = 1
    # Each light's diffuse and ambient colour scaled by a factor in 1 +- light, per channel
    # tinted by up to +- tint; the headlight likewise.
    light: float = 0.0
    tint: float = 0.0
    # The camera moved by up to +- camera_m metres per axis and turned by up to +- camera_deg.
    camera_m: float = 0.0
    camera_deg: float = 0.0

    @property
    def jitters(self) -> bool:
        return any((self.light, self.tint, self.camera_m, self.camera_deg))


STYLES = {
    style.name: style
    for style in (
        RenderStyle("fast", "fast"),
        RenderStyle("fast-jitter", "fast", light=0.15, tint=0.03, camera_m=0.01, camera_deg=1.0),
        RenderStyle("fast-wide", "fast", light=0.3, tint=0.07, camera_m=0.02, camera_deg=2.0),
        RenderStyle("default", "default", light=0.15, tint=0.03, camera_m=0.01, camera_deg=1.0),
        RenderStyle("default-plain", "default"),
        RenderStyle("supersampled", "default", supersample=4, light=0.15, tint=0.03, camera_m=0.01, camera_deg=1.0),
        RenderStyle("relit", "fast", light=0.4, tint=0.1, camera_m=0.03, camera_deg=3.0),
    )
}
DEFAULT_STYLE = "fast"
# Salts a style's per-episode draws, so they never share a stream with the scene's.
STYLE_SALT = 0x5754


def style_named(name: str) -> RenderStyle:
    if name not in STYLES:
        raise ValueError(f"unknown render style {name!r}; known: {', '.join(STYLES)}")
    return STYLES[name]


def downsample(image: np.ndarray, factor: int) -> np.ndarray:
    """Area average of factor x factor blocks (a camera's pixels integrate light over their area)."""
    if factor == 1:
        return image
    h, w, c = image.shape
    blocks = image.reshape(h // factor, factor, w // factor, factor, c).astype(np.float32)
    return np.clip(np.rint(blocks.mean(axis=(1, 3))), 0, 255).astype(np.uint8)


def _small_rotation(rng: np.random.Generator, max_deg: float) -> np.ndarray:
    """A unit quaternion (w, x, y, z) turning by at most max_deg about a random axis."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.deg2rad(rng.uniform(-max_deg, max_deg))
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def _quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])


class StyleJitter:
    """Applies a style's per-episode jitter to a MuJoCo model and undoes it.

    Remembers the model's original lights and cameras once, so every episode's jitter is drawn
    around the same scene rather than around the previous episode's."""

    def __init__(self, model, style: RenderStyle, cameras: list[str]):
        self._model = model
        self._style = style
        self._camera_ids = [model.camera(name).id for name in cameras]
        self._original = {
            "light_diffuse": model.light_diffuse.copy(),
            "light_ambient": model.light_ambient.copy(),
            "headlight_diffuse": np.array(model.vis.headlight.diffuse),
            "headlight_ambient": np.array(model.vis.headlight.ambient),
            "cam_pos": model.cam_pos.copy(),
            "cam_quat": model.cam_quat.copy(),
        }

    def restore(self) -> None:
        model, original = self._model, self._original
        model.light_diffuse[:] = original["light_diffuse"]
        model.light_ambient[:] = original["light_ambient"]
        model.vis.headlight.diffuse[:] = original["headlight_diffuse"]
        model.vis.headlight.ambient[:] = original["headlight_ambient"]
        model.cam_pos[:] = original["cam_pos"]
        model.cam_quat[:] = original["cam_quat"]

    def apply(self, rng: np.random.Generator) -> dict:
        """Draws this episode's jitter from ``rng`` and applies it; returns what was drawn."""
        self.restore()
        style, model, original = self._style, self._model, self._original
        if not style.jitters:
            return {}
        # One brightness factor for the scene and a small tint per channel, so lights change
        # together as a room's lighting would.
        scale = rng.uniform(1 - style.light, 1 + style.light)
        tint = 1 + rng.uniform(-style.tint, style.tint, size=3)
        factor = scale * tint
        model.light_diffuse[:] = np.clip(original["light_diffuse"] * factor, 0, 1)
        model.light_ambient[:] = np.clip(original["light_ambient"] * factor, 0, 1)
        model.vis.headlight.diffuse[:] = np.clip(original["headlight_diffuse"] * factor, 0, 1)
        model.vis.headlight.ambient[:] = np.clip(original["headlight_ambient"] * factor, 0, 1)
        moves = {}
        for camera_id in self._camera_ids:
            offset = rng.uniform(-style.camera_m, style.camera_m, size=3)
            turn = _small_rotation(rng, style.camera_deg)
            model.cam_pos[camera_id] = original["cam_pos"][camera_id] + offset
            quat = _quat_multiply(original["cam_quat"][camera_id], turn)
            model.cam_quat[camera_id] = quat / np.linalg.norm(quat)
            moves[int(camera_id)] = [round(float(v), 4) for v in offset]
        tint_drawn = [round(float(v), 4) for v in tint]
        return {"light_scale": round(float(scale), 4), "tint": tint_drawn, "camera_offset": moves}
