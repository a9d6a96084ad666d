"""Between simulator observations (numpy) and wire ``Frame``s (protobuf)."""

from __future__ import annotations

import numpy as np

from crt_bridge.bus.wire import ENCODING_RGB8, Frame, Image


def image_message(camera: str, pixels: np.ndarray) -> Image:
    if pixels.dtype != np.uint8 or pixels.ndim != 3 or pixels.shape[2] != 3:
        raise ValueError(f"camera {camera!r}: expected an (H, W, 3) uint8 image, got {pixels.dtype} {pixels.shape}")
    height, width, _ = pixels.shape
    return Image(
        camera=camera, width=width, height=height, encoding=ENCODING_RGB8, data=np.ascontiguousarray(pixels).tobytes()
    )


def image_array(image: Image) -> np.ndarray:
    """An ``(H, W, 3)`` uint8 view of a validated RGB8 image."""
    return np.frombuffer(image.data, dtype=np.uint8).reshape(image.height, image.width, 3)


def build_frame(
    *,
    task: str,
    instruction: str,
    episode: int,
    step: int,
    seed: int,
    images: dict[str, np.ndarray],
    state: np.ndarray,
) -> Frame:
    frame = Frame(episode=episode, step=step, seed=seed, task=task, instruction=instruction)
    frame.state.extend(np.asarray(state, dtype=np.float64).tolist())
    for camera, pixels in images.items():
        frame.images.append(image_message(camera, pixels))
    return frame


def frame_images(frame: Frame) -> dict[str, np.ndarray]:
    return {image.camera: image_array(image) for image in frame.images}
