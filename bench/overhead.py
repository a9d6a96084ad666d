"""crt-node's overhead against its Python twin's, on the same model and frames.

    .venv/bin/python bench/overhead.py --out bench/results/overhead.md

Overhead is everything a node does for a frame except the ONNX Runtime run: receive, decode,
u8 -> f32, f32 -> u8, encode, publish. Both nodes run at once on one loopback session, each on
its own keys; every frame goes to one, then to the other (interleaved, so the machine's load
hits both alike). For each frame, a node's time is its own hop stamp (send - receive); its run
time is ONNX Runtime's ``run`` alone on the same input, measured in the same language
(``crt-restore-bench`` for Rust, ``InferenceSession.run`` for Python). Two models: the identity
graph (the run is a copy, so the node time is nearly all overhead) and the shipped CRT.
Medians; only the ratios are meant to be compared.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from crt_bridge.binaries import profile_of, rust_binary
from crt_bridge.bus import HopPublisher, LatestSubscriber, now_unix_ns, open_session
from crt_bridge.restore.contract import session as ort_session
from crt_bridge.tools.probe import synthetic_frame

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))
from crt_node import free_port, run_size, rust_bench  # noqa: E402

MODELS = {"identity": REPO / "services/crt-node/tests/fixtures/identity-dynamic.onnx",
          "shipped CRT": REPO / "models/metaworld.onnx"}


def python_run_us(model: Path, side: int, cameras: int, iters: int, threads: int) -> float:
    size = run_size(model, side)
    batch = np.random.default_rng(0).random((cameras, 3, size, size), dtype=np.float32)
    session = ort_session(model.read_bytes(), threads=threads, what="model")
    name = session.get_inputs()[0].name
    samples = []
    for index in range(iters + 3):
        started = time.perf_counter()
        session.run(None, {name: batch})
        if index >= 3:
            samples.append(time.perf_counter() - started)
    return 1e6 * statistics.median(samples)


def node_times(model: Path, side: int, cameras: int, iters: int, threads: int) -> dict[str, float]:
    """Median time inside each node (its hop stamp) over the same frames, interleaved."""
    port = free_port()
    crt_node = rust_binary("crt-node", profile="release")
    bus = ["--zenoh-port", str(port), "--threads", str(threads), "--model", str(model)]
    nodes = {
        "rust": subprocess.Popen([str(crt_node), "--input", "bench/rust-in", "--output", "bench/rust-out", *bus],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
        "py": subprocess.Popen([sys.executable, str(REPO / "bench/python_crt_node.py"), "--input", "bench/py-in",
                                    "--output", "bench/py-out", *bus], stdout=subprocess.DEVNULL,
                                   stderr=subprocess.DEVNULL),
    }
    session = open_session(port=port)
    try:
        ends = {name: (HopPublisher(session, f"bench/{name}-in", "bench"),
                       LatestSubscriber.frames(session, f"bench/{name}-out")) for name in ("rust", "py")}
        for name, (publisher, _) in ends.items():
            if not publisher.wait_for_subscriber(60):
                raise RuntimeError(f"the {name} node never subscribed")
        cameras_ = [f"camera{i}" for i in range(cameras)]
        inside: dict[str, list[float]] = {name: [] for name in ends}
        for step in range(iters + 3):
            frame = synthetic_frame(step, side, side, cameras_)
            for name, (publisher, subscriber) in ends.items():
                publisher.publish(frame, now_unix_ns())
                received = subscriber.recv(timeout=60)
                if received is None:
                    raise RuntimeError(f"no frame back from the {name} node within 60 s")
                hop = received.message.hops[-1]
                if step >= 3:
                    inside[name].append((hop.send_unix_ns - hop.recv_unix_ns) / 1e3)
                del frame.hops[:]
        return {name: statistics.median(values) for name, values in inside.items()}
    finally:
        session.close()
        for process in nodes.values():
            process.terminate()
            process.wait(timeout=10)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", default="120,360")
    parser.add_argument("--cameras", type=int, default=2)
    parser.add_argument("--iters", type=int, default=40)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--models", default=",".join(MODELS), help=f"comma-separated, of: {', '.join(MODELS)}")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    unknown = set(args.models.split(",")) - set(MODELS)
    if unknown:
        parser.error(f"unknown models {sorted(unknown)}; known: {', '.join(MODELS)}")
    bin_dir = rust_binary("crt-restore-bench", profile="release").parent
    rows = []
    for label in args.models.split(","):
        model = MODELS[label]
        for side in [int(s) for s in args.sizes.split(",")]:
            inside = node_times(model, side, args.cameras, args.iters, args.threads)
            rust_run = rust_bench(bin_dir, model, side, args.cameras, args.iters, args.threads)["bare_run_us"]["p50"]
            python_run = python_run_us(model, side, args.cameras, args.iters, args.threads)
            row = {"model": label, "frame": f"{side}x{side}", "cameras": args.cameras,
                   "rust_node_us": inside["rust"], "rust_run_us": rust_run,
                   "python_node_us": inside["py"], "python_run_us": python_run}
            row["rust_overhead_us"] = row["rust_node_us"] - rust_run
            row["python_overhead_us"] = row["python_node_us"] - python_run
            row["overhead_ratio"] = row["rust_overhead_us"] / row["python_overhead_us"]
            rows.append(row)
            print(json.dumps(row), flush=True)
    table = render(rows, args, profile_of(bin_dir / "crt-node"))
    print(table)
    if args.out:
        args.out.write_text(table)
        args.out.with_suffix(".json").write_text(json.dumps(rows, indent=2) + "\n")
    return 0


def render(rows: list[dict], args, build: str) -> str:
    lines = [f"crt-node ({build} build) against bench/python_crt_node.py, {args.threads} ONNX Runtime thread(s), "
             f"{args.cameras} cameras, median of {args.iters} frames each.", f"Command: `{' '.join(sys.argv)}`", "",
             "| model | frame | Rust node ms | Rust run ms | Rust overhead ms | Python node ms | Python run ms | "
             "Python overhead ms | overhead Rust / Python |", "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    spans = ("rust_node_us", "rust_run_us", "rust_overhead_us", "python_node_us", "python_run_us", "python_overhead_us")
    for r in rows:
        times = " | ".join(f"{r[span] / 1e3:.2f}" for span in spans)
        lines.append(f"| {r['model']} | {r['frame']} | {times} | {r['overhead_ratio']:.2f} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
