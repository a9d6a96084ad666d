"""The Python -> Rust hop, over TCP and over shared memory, beside the Rust -> Rust one.

    .venv/bin/python bench/python_hop.py --out bench/results/transport-shm.md

Per transport (shared memory off, then on): ``crt-hop-listen`` (Rust, release) subscribes; this
process publishes two-camera frames through the Python ``HopPublisher`` (with a pool when
shared memory is on), one at a time, each after the previous one's acknowledgement. The hop is
timed as ``crt-transport-bench`` times it: from the publisher's hop stamp (taken as ``publish``
begins, before protobuf serializes the frame) to the validated frame leaving the Rust
subscriber's ``recv``; the memcpy of the same pixel bytes is timed in the Rust process. Then
``crt-transport-bench`` runs its Rust -> Rust TCP and SHM hops on the same frame size, so every
ratio in the report comes from one invocation on one machine state. What the Python side
itself spends, serializing and copying into the pool, is timed here for the same frames.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from crt_bridge.binaries import rust_binary
from crt_bridge.bus import HopPublisher, LatestSubscriber, now_unix_ns, open_session
from crt_bridge.bus.shm import ShmPool
from crt_bridge.tools.probe import synthetic_frame

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))
from crt_node import free_port  # noqa: E402

KEY = "bench/frames"


def python_to_rust(shm: str, side: int, cameras: int, frames: int, warmup: int) -> dict:
    """One transport's run: the listener's percentiles and this side's own costs."""
    port = free_port()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "hop.json"
        listener = subprocess.Popen(
            [str(rust_binary("crt-hop-listen", profile="release")), "--zenoh-port", str(port), "--shm", shm,
             "--key", KEY, "--frames", str(frames), "--warmup", str(warmup), "--json", str(out)],
            env={**os.environ, "RUST_LOG": "warn"})
        session = open_session(port=port, shm=shm)
        try:
            pool = ShmPool() if shm == "on" else None
            publisher = HopPublisher(session, KEY, "python-bench", shm=pool)
            acks = LatestSubscriber.actions(session, KEY + "/ack")
            if not publisher.wait_for_subscriber(20):
                raise RuntimeError("crt-hop-listen never subscribed")
            time.sleep(0.5)  # the acknowledgement publisher's declaration reaching this session
            template = [synthetic_frame(step, side, side, [f"cam{c}" for c in range(cameras)]) for step in range(2)]
            serialize, copy = [], []
            for step in range(frames):
                frame = type(template[0])()
                frame.CopyFrom(template[step % 2])
                frame.step = step
                publisher.publish(frame, now_unix_ns())
                ack = acks.recv(timeout=20)
                if ack is None or ack.message.step != step:
                    raise RuntimeError(f"no acknowledgement of frame {step}")
                # This side's own costs, off the measured path (after the acknowledgement).
                start = time.perf_counter()
                serialized = frame.SerializeToString()
                serialize.append(time.perf_counter() - start)
                if pool is not None:
                    start = time.perf_counter()
                    payload = pool.payload(serialized)
                    copy.append(time.perf_counter() - start)
                    del payload
            listener.wait(timeout=60)
        finally:
            session.close()
            if listener.poll() is None:
                listener.kill()
        if listener.returncode != 0:
            raise RuntimeError(f"crt-hop-listen exited with {listener.returncode}")
        result = json.loads(out.read_text())
    result["python_serialize_p50_us"] = statistics.median(serialize[warmup:]) * 1e6
    result["python_shm_copy_p50_us"] = statistics.median(copy[warmup:]) * 1e6 if copy else None
    result["python_shm_fallbacks"] = pool.fallbacks if pool is not None else None
    return result


def rust_to_rust(side: int, cameras: int, runs: int, iters: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "transport.json"
        subprocess.run([str(rust_binary("crt-transport-bench", profile="release")), "--sizes", str(side),
                        "--cameras", str(cameras), "--runs", str(runs), "--iters", str(iters),
                        "--json", str(out)], check=True, env={**os.environ, "RUST_LOG": "warn"},
                       stdout=subprocess.DEVNULL)
        return json.loads(out.read_text())["summary"][0]


def report(args, python: dict, rust: dict) -> str:
    command = " ".join(["bench/python_hop.py", *sys.argv[1:]])
    lines = [
        f"# Transport per hop, {args.side}² × {args.cameras} cameras: "
        "TCP and shared memory, Rust and Python publishers",
        "",
        f"`.venv/bin/python {command}` ({time.strftime('%Y-%m-%d')}, release builds, this machine). "
        "Hop: from the publisher's hop stamp (before encoding) to the validated frame out of the Rust "
        "subscriber's `recv`; memcpy: the frame's pixel bytes, timed in the receiving Rust process. "
        f"Rust -> Rust: `crt-transport-bench`, median of {args.runs} runs × {args.iters} hops; "
        f"Python -> Rust: `crt-hop-listen`, {args.frames - args.warmup} hops after {args.warmup} unmeasured.",
        "",
        "| publisher -> subscriber | transport | hop p50 µs | hop p90 µs | hop p99 µs | memcpy p50 µs "
        "| hop / memcpy (p50) |",
        "|---|---|---:|---:|---:|---:|---:|",
        f"| Rust -> Rust | TCP | {rust['hop_p50_us']:.0f} | {rust['hop_p90_us']:.0f} | {rust['hop_p99_us']:.0f} | "
        f"{rust['memcpy_p50_us']:.0f} | {rust['hop_over_memcpy']:.1f} |",
        f"| Rust -> Rust | SHM | {rust['shm_p50_us']:.0f} | {rust['shm_p90_us']:.0f} | {rust['shm_p99_us']:.0f} | "
        f"{rust['memcpy_p50_us']:.0f} | {rust['shm_over_memcpy']:.1f} |",
    ]
    for shm in ("off", "on"):
        row = python[shm]
        lines.append(f"| Python -> Rust | {'SHM' if shm == 'on' else 'TCP'} | {row['hop_p50_us']:.0f} | "
                     f"{row['hop_p90_us']:.0f} | {row['hop_p99_us']:.0f} | {row['memcpy_p50_us']:.0f} | "
                     f"{row['hop_over_memcpy']:.1f} |")
    on = python["on"]
    lines += [
        "",
        f"Inside the Python publisher, per frame ({on['pixel_bytes']} pixel bytes): protobuf "
        f"`SerializeToString` {on['python_serialize_p50_us']:.0f} µs, the copy into the pool "
        f"{on['python_shm_copy_p50_us']:.0f} µs (p50). Pool fallbacks: Rust {rust['shm_fallbacks']}, "
        f"Python {on['python_shm_fallbacks']}.",
        "",
        "```json",
        json.dumps({"rust_to_rust": rust, "python_to_rust": python}, indent=1),
        "```",
        "",
    ]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--side", type=int, default=360)
    parser.add_argument("--cameras", type=int, default=2)
    parser.add_argument("--frames", type=int, default=520, help="Python -> Rust hops per transport, warm-up included")
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--runs", type=int, default=5, help="crt-transport-bench runs")
    parser.add_argument("--iters", type=int, default=300, help="crt-transport-bench hops per run")
    parser.add_argument("--out", type=Path, help="write the report here (default: print it)")
    args = parser.parse_args(argv)
    python = {shm: python_to_rust(shm, args.side, args.cameras, args.frames, args.warmup) for shm in ("off", "on")}
    rust = rust_to_rust(args.side, args.cameras, args.runs, args.iters)
    text = report(args, python, rust)
    if args.out:
        args.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
