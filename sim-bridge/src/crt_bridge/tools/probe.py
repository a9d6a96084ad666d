"""``crt-probe-py``: the Python twin of the Rust ``crt-tap`` / ``crt-probe`` tools.

    crt-probe-py publish --key robot/cam/raw --count 5 --width 64 --height 48
    crt-probe-py tap --key robot/cam/corrupted --count 5

``publish`` sends the same deterministic gradient as ``crt-probe``; ``tap`` prints the same JSON
summary per frame as ``crt-tap``, so either side of a cross-language link can be checked.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time

import numpy as np

from crt_bridge.bus import HopPublisher, LatestSubscriber, add_bus_arguments, keys, now_unix_ns, open_session_from_args
from crt_bridge.bus.session import frame_pool_from_args
from crt_bridge.bus.wire import ENCODING_RGB8, Frame


def synthetic_frame(step: int, width: int, height: int, cameras: list[str], episode: int = 0, seed: int = 0) -> Frame:
    """Pixel (x, y) of camera c at step s is (x + s, y + 2s, 40c) mod 256, as in ``crt-probe``."""
    frame = Frame(episode=episode, step=step, seed=seed, instruction="probe", task="probe")
    frame.state.extend([float(step), 0.5])
    ys, xs = np.mgrid[0:height, 0:width].astype(np.uint64)
    for index, camera in enumerate(cameras):
        pixels = np.stack([xs + step, ys + 2 * step, np.full_like(xs, index * 40)], axis=-1)
        frame.images.add(
            camera=camera,
            width=width,
            height=height,
            encoding=ENCODING_RGB8,
            data=(pixels % 256).astype(np.uint8).tobytes(),
        )
    return frame


def frame_summary(key: str, frame: Frame, recv_unix_ns: int) -> dict:
    """The JSON object ``crt-tap`` prints for a frame."""
    return {
        "key": key,
        "episode": frame.episode,
        "step": frame.step,
        "seed": frame.seed,
        "task": frame.task,
        "instruction": frame.instruction,
        "state": list(frame.state),
        "corruption": frame.corruption.spec if frame.HasField("corruption") else None,
        "images": [
            {
                "camera": image.camera,
                "width": image.width,
                "height": image.height,
                "bytes": len(image.data),
                "sha256": hashlib.sha256(image.data).hexdigest(),
            }
            for image in frame.images
        ],
        "hops": [
            {"node": hop.node, "recv_unix_ns": hop.recv_unix_ns, "send_unix_ns": hop.send_unix_ns} for hop in frame.hops
        ],
        "recv_unix_ns": recv_unix_ns,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="crt-probe-py", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    publish = sub.add_parser("publish", help="publish synthetic frames")
    publish.add_argument("--key", default=keys.CAM_RAW)
    publish.add_argument("--count", type=int, default=1)
    publish.add_argument("--width", type=int, default=64)
    publish.add_argument("--height", type=int, default=64)
    publish.add_argument("--cameras", default="corner2", help="comma-separated camera names")
    publish.add_argument("--episode", type=int, default=0)
    publish.add_argument("--period-ms", type=int, default=50)
    publish.add_argument("--wait-subscriber-s", type=float, default=10.0)
    tap = sub.add_parser("tap", help="print a JSON line per frame")
    tap.add_argument("--key", default=keys.CAM_RAW)
    tap.add_argument("--count", type=int)
    tap.add_argument("--timeout-s", type=float)
    for command in (publish, tap):
        add_bus_arguments(command)
    args = parser.parse_args(argv)

    session = open_session_from_args(args)
    try:
        return _publish(session, args) if args.command == "publish" else _tap(session, args)
    finally:
        session.close()


def _publish(session, args) -> int:
    publisher = HopPublisher(session, args.key, "crt-probe-py", shm=frame_pool_from_args(args))
    if not publisher.wait_for_subscriber(args.wait_subscriber_s):
        print(f"crt-probe-py: no subscriber on {args.key} within {args.wait_subscriber_s} s", file=sys.stderr)
        return 1
    for step in range(args.count):
        frame = synthetic_frame(step, args.width, args.height, args.cameras.split(","), episode=args.episode)
        publisher.publish(frame, now_unix_ns())
        time.sleep(args.period_ms / 1000)
    return 0


def _tap(session, args) -> int:
    subscriber = LatestSubscriber.frames(session, args.key)
    print(f"crt-probe-py: subscribed to {args.key}", file=sys.stderr, flush=True)
    seen = 0
    while args.count is None or seen < args.count:
        received = subscriber.recv(timeout=args.timeout_s)
        if received is None:
            print(f"crt-probe-py: no frame on {args.key} within {args.timeout_s} s", file=sys.stderr)
            return 1
        print(json.dumps(frame_summary(args.key, received.message, received.recv_unix_ns)), flush=True)
        seen += 1
    print(f"crt-probe-py: {subscriber.stats}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
