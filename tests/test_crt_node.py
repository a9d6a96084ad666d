"""crt-node against onnxruntime in Python: the same model on the same frame gives the same pixels."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnxruntime as ort

from crt_bridge.bus import HopPublisher, LatestSubscriber, now_unix_ns, open_session
from crt_bridge.bus.wire import RestorationStatus
from crt_bridge.tools.probe import synthetic_frame

FIXTURES = Path(__file__).resolve().parents[1] / "services" / "crt-node" / "tests" / "fixtures"


def restore_in_python(model: Path, images: list[np.ndarray]) -> list[np.ndarray]:
    """The node's contract done by hand: RGB8 HWC -> float32 NCHW / 255 -> model -> round, clip."""
    session = ort.InferenceSession(str(model), providers=["CPUExecutionProvider"])
    batch = np.stack([image.transpose(2, 0, 1) for image in images]).astype(np.float32) / 255.0
    (restored,) = session.run(["restored"], {"image": batch})
    return [np.clip(np.round(out * 255.0), 0, 255).astype(np.uint8).transpose(1, 2, 0) for out in restored]


def test_rust_restoration_matches_onnxruntime_in_python(port, rust_bin, spawn):
    model = FIXTURES / "crt-tiny.onnx"
    node = spawn(
        rust_bin("crt-node"),
        "--model",
        str(model),
        "--input",
        "test/crt-in",
        "--output",
        "test/crt-out",
        "--zenoh-port",
        str(port),
    )
    session = open_session(port=port)
    try:
        restored_sub = LatestSubscriber.frames(session, "test/crt-out")
        publisher = HopPublisher(session, "test/crt-in", "py-source")
        assert publisher.wait_for_subscriber(20), f"crt-node never subscribed (exit {node.poll()})"

        frame = synthetic_frame(3, 64, 64, ["agentview", "wrist"], episode=2)
        publisher.publish(frame, now_unix_ns())
        received = restored_sub.recv(timeout=30)
        assert received is not None, "no restored frame"
        got = received.message
    finally:
        session.close()

    inputs = [np.frombuffer(image.data, np.uint8).reshape(64, 64, 3) for image in frame.images]
    expected = restore_in_python(model, inputs)
    for image, want, sent in zip(got.images, expected, inputs, strict=True):
        rust = np.frombuffer(image.data, np.uint8).reshape(64, 64, 3)
        diff = np.abs(rust.astype(int) - want.astype(int))
        # Both round the same float32 outputs; a value sitting on a .5 boundary may land one
        # level apart, nothing more.
        assert diff.max() <= 1, f"{image.camera}: max diff {diff.max()}"
        assert (diff > 0).mean() < 0.01, f"{image.camera}: {(diff > 0).mean():.2%} of values differ"
        # And the model really changed the image (a pass-through would match trivially).
        assert not np.array_equal(rust, sent)

    record = got.restoration
    assert [entry.status for entry in record.images] == [RestorationStatus.RESTORATION_STATUS_RESTORED] * 2
    metadata = ort.InferenceSession(str(model)).get_modelmeta().custom_metadata_map
    assert json.loads(metadata["crt.config"])["patch"] > 0
    assert [hop.node for hop in got.hops] == ["py-source", "crt-node"]
