"""Soak: 30 Hz, two cameras, sim -> corrupt-node -> crt-node -> consumer, RSS of every node flat.

The test process plays the sim bridge (publishes ``robot/cam/raw`` at 30 Hz in real-time mode)
and the VLA side (drains ``robot/cam/restored``). RSS of corrupt-node, crt-node and the test
process is read from ``/proc/PID/status`` once a second; after the warm-up each series must stay
within 5 % of its post-warm-up baseline (:func:`procmem.flatness`).

CI runs ``CRT_SOAK_SECONDS`` (default 60); the full run is by hand:

    CRT_SOAK_SECONDS=600 CRT_SOAK_OUT=bench/results/soak-rss.json .venv/bin/pytest -q tests/test_soak.py

``CRT_SOAK_SIZE`` (default 128) is the side of both cameras' square frames; ``CRT_SOAK_MODEL`` (default
the tiny fixture) the model crt-node restores with; ``CRT_BIN_DIR=target/release`` soaks the release
build (the summary says which build ran, as crt-node reports it):

    CRT_SOAK_SECONDS=600 CRT_SOAK_SIZE=120 CRT_SOAK_MODEL=models/metaworld.onnx CRT_BIN_DIR=target/release \
        CRT_SOAK_OUT=bench/results/soak-release.json .venv/bin/pytest -q -s tests/test_soak.py -k soak_two
"""

from __future__ import annotations

import ctypes
import dataclasses
import gc
import json
import os
import platform
import threading
import time
from pathlib import Path

import pytest
from conditions import health, health_until, idle, settled
from google.protobuf.json_format import MessageToDict
from procmem import flatness, status_kib

from crt_bridge.bus import HopPublisher, LatestSubscriber, now_unix_ns, open_session
from crt_bridge.bus.wire import Frame
from crt_bridge.tools.probe import synthetic_frame

FIXTURES = Path(__file__).resolve().parents[1] / "services" / "crt-node" / "tests" / "fixtures"
RATE_HZ = 30.0
CAMERAS = ["agentview", "wrist"]
SAMPLE_PERIOD_S = 1.0


def test_flatness_judge_catches_a_leak_and_tolerates_jitter():
    """The judge itself: a 6 % climb fails, ±2 % jitter and a warm-up ramp pass."""
    ramp = [50_000 + 5_000 * i for i in range(10)]
    jitter = [100_000 + (2_000 if i % 2 else -2_000) for i in range(60)]
    assert flatness(ramp + jitter, warmup_samples=10).flat
    leak = [100_000 + 100 * i for i in range(61)]  # +6 % over the window
    judged = flatness(ramp + leak, warmup_samples=10)
    assert not judged.flat and judged.high > 0.05


def fresh_frame(template: Frame, step: int) -> Frame:
    """A new message per publish, as the sim bridge makes one per step. Reusing one and clearing
    its hops is not the same: under protobuf's upb backend a cleared repeated field keeps what was
    appended in the message's arena, and this process grew ~0.09 MiB/min at 30 Hz from that alone."""
    frame = Frame()
    frame.CopyFrom(template)
    frame.step = step
    return frame


def test_soak_two_cameras_at_30_hz_keeps_every_node_flat(port, rust_bin, spawn):
    seconds = float(os.environ.get("CRT_SOAK_SECONDS", "60"))
    side = int(os.environ.get("CRT_SOAK_SIZE", "128"))
    model = Path(os.environ.get("CRT_SOAK_MODEL", FIXTURES / "crt-tiny.onnx"))
    warmup_s = max(10.0, 0.2 * seconds)
    bus = ["--zenoh-port", str(port)]
    nodes = {
        "corrupt-node": spawn(rust_bin("corrupt-node"), "--corruption", "gaussian-noise:0.2", *bus),
        "crt-node": spawn(rust_bin("crt-node"), "--model", str(model), *bus),
    }
    session = open_session(port=port)
    raw = HopPublisher(session, "robot/cam/raw", "sim")
    restored = LatestSubscriber.frames(session, "robot/cam/restored")
    templates = [synthetic_frame(step, side, side, CAMERAS) for step in range(30)]

    # Until a frame has crossed the whole chain (discovery, model load).
    deadline = time.monotonic() + 60
    while restored.recv(timeout=0.2) is None:
        for name, node in nodes.items():
            assert node.poll() is None, f"{name} exited: {node.stderr.read()[-2000:]}"
        assert time.monotonic() < deadline, "no frame crossed sim -> corrupt -> crt in 60 s"
        raw.publish(fresh_frame(templates[0], 0), now_unix_ns())

    received = 0
    consumer_before = dataclasses.replace(restored.stats)
    stop = threading.Event()

    def consume():
        nonlocal received
        while not stop.is_set():
            if restored.recv(timeout=0.1) is not None:
                received += 1

    consumer = threading.Thread(target=consume, daemon=True)
    consumer.start()
    # The test process also holds what earlier tests in the same pytest run left behind (a torch
    # policy in a reference cycle, say): collected and handed back to the system now, so that the
    # soak's baseline is this test's own and a late collection cannot pass for a change.
    settle_memory()
    pids = {name: node.pid for name, node in nodes.items()} | {"test process (sim + VLA)": os.getpid()}
    series: dict[str, list[int]] = {name: [] for name in pids}
    started = time.monotonic()
    next_sample = started
    published = 0
    before = health_until(session, idle, "crt-node idle after the warm-up", 30, process=nodes["crt-node"]).messages
    corrupt_before = health(session, "corrupt-node").messages
    try:
        while (now := time.monotonic()) < started + seconds:
            if now >= next_sample:
                for name, pid in pids.items():
                    series[name].append(status_kib(pid))
                next_sample += SAMPLE_PERIOD_S
            raw.publish(fresh_frame(templates[published % len(templates)], published), now_unix_ns())
            published += 1
            time.sleep(max(0.0, started + published / RATE_HZ - time.monotonic()))
    finally:
        stop.set()
        consumer.join(timeout=5)
    for name, node in nodes.items():
        assert node.poll() is None, f"{name} died during the soak"
    final = health_until(session, idle, "crt-node idle after the soak", 30, process=nodes["crt-node"])
    after = final.messages
    corrupt_after = health(session, "corrupt-node").messages

    warmup = int(warmup_s / SAMPLE_PERIOD_S)
    judged = {name: flatness(values, warmup) for name, values in series.items()}
    crt_in = after.arrived - before.arrived
    crt_accounted = settled(after) - settled(before)
    summary = {
        "seconds": seconds,
        "rate_hz": RATE_HZ,
        "cameras": CAMERAS,
        "side": side,
        "model": model.name,
        "crt_node_build": final.settings.get("build", "unknown"),
        "corruption": "gaussian-noise:0.2",
        "warmup_s": warmup_s,
        "sample_period_s": SAMPLE_PERIOD_S,
        "published": published,
        "achieved_hz": published / seconds,
        "restored_received": received,
        # The consumer's own latest-only mailbox: what reached it, and what a newer frame replaced
        # before it was read (frames still in flight when the soak stopped are neither).
        "consumer_frames": {"arrived": restored.stats.arrived - consumer_before.arrived,
                            "dropped": restored.stats.dropped - consumer_before.dropped},
        "crt_node_frames": {"in": crt_in, "accounted": crt_accounted, "dropped": after.dropped - before.dropped},
        "corrupt_node_frames": {"in": corrupt_after.arrived - corrupt_before.arrived,
                                "dropped": corrupt_after.dropped - corrupt_before.dropped},
        "crt_node_us": {span.name: MessageToDict(span) for span in final.latency},
        "machine": f"{platform.node()} {os.cpu_count()} CPUs",
        "flatness": {
            name: {
                "baseline_mib": j.baseline_kib / 1024,
                "min_mib": j.min_kib / 1024,
                "max_mib": j.max_kib / 1024,
                "low": j.low,
                "high": j.high,
                "flat": j.flat,
            }
            for name, j in judged.items()
        },
    }
    out = os.environ.get("CRT_SOAK_OUT")
    if out:
        Path(out).write_text(json.dumps({"summary": summary, "rss_kib": series}, indent=1) + "\n")
    print(json.dumps(summary, indent=1))

    assert published >= 0.9 * RATE_HZ * seconds, f"the source fell behind 30 Hz: {published} frames"
    # The chain kept flowing (latest-only may drop under load, but not starve the consumer).
    assert received >= 0.25 * published, f"only {received} of {published} frames came out restored"
    # Every frame crt-node took in is accounted for: restored, dropped (counted) or rejected.
    assert crt_in == crt_accounted, f"crt-node lost frames silently: {after}"
    for name, j in judged.items():
        assert j.flat, f"{name} RSS not flat: {j.describe()}"


def settle_memory() -> None:
    """Runs the garbage collector and returns freed heap pages to the system (glibc)."""
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc: the collection alone
        pass


@pytest.fixture(autouse=True)
def _linux_only():
    if not Path("/proc/self/status").exists():
        pytest.skip("RSS is read from /proc")
