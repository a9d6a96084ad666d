"""Decoding with limits; mirrors ``services/bus/src/validate.rs``.

Everything that arrives on the bus is untrusted: the payload size is checked before protobuf
parses it, then what the header claims is checked against what the bytes hold. A refusal is a
:class:`Rejection` with a stable ``kind``, which subscribers count.
"""

from __future__ import annotations

from dataclasses import dataclass

from google.protobuf.message import DecodeError

from crt_bridge.bus.wire import ENCODING_RGB8, Action, Frame


@dataclass(frozen=True)
class Limits:
    """Bounds on what a node accepts; the same defaults as the Rust side."""

    max_payload_bytes: int = 64 << 20
    max_side: int = 4096
    max_images: int = 8
    max_vector_len: int = 1024


DEFAULT_LIMITS = Limits()


class Rejection(ValueError):
    """A payload refused by validation. ``kind`` is the counter label."""

    def __init__(self, kind: str, reason: str):
        super().__init__(reason)
        self.kind = kind


def decode_frame(payload: bytes, limits: Limits = DEFAULT_LIMITS) -> Frame:
    frame = _parse(Frame, payload, limits)
    if not frame.images:
        # An empty payload parses as a default Frame; requiring an image catches it.
        raise Rejection("no_images", "frame carries no image")
    if len(frame.images) > limits.max_images:
        raise Rejection("too_many_images", f"frame carries {len(frame.images)} images, limit is {limits.max_images}")
    _check_vector("state", len(frame.state), limits)
    for image in frame.images:
        validate_image(image, limits)
    return frame


def decode_action(payload: bytes, limits: Limits = DEFAULT_LIMITS) -> Action:
    action = _parse(Action, payload, limits)
    _check_vector("action", len(action.action), limits)
    return action


def validate_image(image, limits: Limits = DEFAULT_LIMITS) -> None:
    if image.encoding != ENCODING_RGB8:
        raise Rejection("unsupported_encoding", f"image {image.camera!r}: unsupported encoding {image.encoding}")
    if not (1 <= image.width <= limits.max_side and 1 <= image.height <= limits.max_side):
        raise Rejection(
            "bad_dimensions",
            f"image {image.camera!r}: {image.width}x{image.height} is outside 1..={limits.max_side} per side",
        )
    expected = image.width * image.height * 3
    if expected != len(image.data):
        raise Rejection(
            "size_mismatch",
            f"image {image.camera!r}: {image.width}x{image.height} RGB8 needs {expected} bytes, got {len(image.data)}",
        )


def _parse(message_type, payload: bytes, limits: Limits):
    if len(payload) > limits.max_payload_bytes:
        raise Rejection(
            "payload_too_large",
            f"payload of {len(payload)} bytes exceeds the {limits.max_payload_bytes}-byte limit",
        )
    message = message_type()
    try:
        message.ParseFromString(payload)
    except DecodeError as err:
        raise Rejection("malformed", f"not a valid protobuf message: {err}") from err
    return message


def _check_vector(field: str, length: int, limits: Limits) -> None:
    if length > limits.max_vector_len:
        raise Rejection("vector_too_long", f"{field} has {length} entries, limit is {limits.max_vector_len}")
