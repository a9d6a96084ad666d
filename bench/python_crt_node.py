"""The Python twin of crt-node: what a robotics team would write first, kept to measure against.

    .venv/bin/python bench/python_crt_node.py --model models/metaworld.onnx [--input KEY] [--output KEY]

eclipse-zenoh and onnxruntime, the same model, contract, gates and pixels as crt-node
(:mod:`crt_bridge.restore`), the same latest-only input (a frame that arrives while one is being
restored replaces the pending one and is counted as dropped), one hop stamped per frame, and a
health report on ``robot/health/<name>`` with the same ``inference`` and ``hop`` spans. Not a
product node: ``bench/overhead.py`` runs it beside crt-node on the same frames.
"""

from __future__ import annotations

import argparse
import signal
import threading
import time
from collections import deque

from crt_bridge.bus import HopPublisher, LatestSubscriber, keys, now_unix_ns, open_session
from crt_bridge.bus.frames import frame_images
from crt_bridge.bus.health import HealthServer, component, counters, latency_summary
from crt_bridge.bus.session import frame_pool
from crt_bridge.bus.wire import NodeHealth, RestorationStatus
from crt_bridge.restore.restorer import Generator, Restorer, read_model

SAMPLES = 10_000  # latency samples kept per span: bounded like every other queue here


def stamp(frame, record: dict) -> None:
    """The restoration record on the frame, as crt-node writes it."""
    frame.restoration.Clear()
    frame.restoration.model_id, frame.restoration.model_sha256 = record["model_id"], record["model_sha256"]
    frame.restoration.mode = record["mode"]
    for entry in record["images"]:
        image = frame.restoration.images.add(camera=entry["camera"],
                                             status=RestorationStatus.Value(f"RESTORATION_STATUS_{entry['status']}"))
        if entry["detector_score"] is not None:
            image.detector_score = entry["detector_score"]
        if entry["detected_corruption"] is not None:
            image.detected_corruption = entry["detected_corruption"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--model", required=True)
    p.add_argument("--input", default=keys.CAM_CORRUPTED)
    p.add_argument("--output", default=keys.CAM_RESTORED)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--name", default="python-crt-node")
    p.add_argument("--zenoh-port", type=int, default=7447)
    args = p.parse_args(argv)

    model, stem = read_model(args.model)
    restorer = Restorer(Generator(model, model_id=stem, threads=args.threads))
    session = open_session(port=args.zenoh_port)
    frames = LatestSubscriber.frames(session, args.input)
    # The Rust node's transport: the loopback default's shared memory, a pool of its own.
    publisher = HopPublisher(session, args.output, args.name, shm=frame_pool())
    inference_us: deque[float] = deque(maxlen=SAMPLES)
    hop_us: deque[float] = deque(maxlen=SAMPLES)
    published = 0

    def report() -> NodeHealth:
        return NodeHealth(inputs=[args.input], outputs=[args.output], messages=counters(frames.stats, out=published),
                          components=[component("model", restorer.generator.id, args.model)],
                          latency=[latency_summary("inference", list(inference_us)),
                                   latency_summary("hop", list(hop_us))],
                          settings={"threads": str(args.threads), "gate": restorer.gate})

    health = HealthServer(session, args.name, "python-crt-node", report, now_unix_ns())
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        while not stop.is_set():
            received = frames.recv(timeout=0.2)
            if received is None:
                continue
            frame = received.message
            started = time.perf_counter()
            images = frame_images(frame)
            restored, record = restorer.restore(list(images.values()), list(images))
            for image, pixels in zip(frame.images, restored, strict=True):
                image.data = pixels.tobytes()
            stamp(frame, record)
            inference_us.append(1e6 * (time.perf_counter() - started))
            hop_us.append((now_unix_ns() - received.recv_unix_ns) / 1e3)
            publisher.publish(frame, received.recv_unix_ns)
            published += 1
    finally:
        health.undeclare()
        session.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
