"""Benchmark of the restoration hop, reported as ratios to the bare ONNX Runtime run.

    cargo build --release -p crt-node -p crt-tools
    .venv/bin/python bench/crt_node.py --model models/metaworld.onnx \
        [--checkpoint models/metaworld.safetensors] --out bench/results/crt-node.md

For each frame size and camera count, on the same frame:
- ``ort bare (Rust)``: ONNX Runtime ``run`` alone, input already at the model's size
  (``crt-restore-bench``);
- ``restore step (Rust)``: crt-node's whole restore step: u8 -> f32, resize if needed, run, back;
- ``bus hop``: publish on the node's input, receive its output (two loopback transfers, decode,
  restore, encode), one frame at a time, against a running release ``crt-node``;
- ``ort (Python)``: onnxruntime's Python ``run`` on the same float input;
- ``PyTorch eager``: the same generator from its safetensors checkpoint, if given.

The machine is shared and noisy: each figure is a median over ``--iters`` runs, and only ratios
within one run are meant to be compared.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort

from crt_bridge.bus import HopPublisher, LatestSubscriber, now_unix_ns, open_session
from crt_bridge.tools.probe import synthetic_frame

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def median_us(samples: list[float]) -> float:
    return statistics.median(samples) * 1e6


def interleaved(runs: dict, iters: int, warmup: int = 3) -> dict[str, list[float]]:
    """Seconds per call of each run, the runs taking turns round by round (after ``warmup`` rounds),
    so the machine's load falls on all of them alike."""
    samples: dict[str, list[float]] = {name: [] for name in runs}
    for round_index in range(iters + warmup):
        for name, run in runs.items():
            started = time.perf_counter()
            run()
            if round_index >= warmup:
                samples[name].append(time.perf_counter() - started)
    return samples


def rust_bench(bin_dir: Path, model: Path, side: int, cameras: int, iters: int, threads: int) -> dict:
    out = subprocess.run(
        [
            str(bin_dir / "crt-restore-bench"),
            "--model",
            str(model),
            "--width",
            str(side),
            "--height",
            str(side),
            "--cameras",
            str(cameras),
            "--iters",
            str(iters),
            "--threads",
            str(threads),
        ],
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout)


def run_size(model: Path, side: int) -> int:
    meta = ort.InferenceSession(str(model)).get_modelmeta().custom_metadata_map
    if meta.get("crt.dynamic_hw") == "false":
        return int(meta["crt.input_size"].split("x")[0])
    patch = int(meta.get("crt.hw_multiple_of", "1"))
    return max(patch, (side + patch // 2) // patch * patch)


def python_runs(model: Path, checkpoint: Path | None, batch: np.ndarray, iters: int, threads: int):
    """onnxruntime's Python run and (with a checkpoint) PyTorch eager, interleaved."""
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    session = ort.InferenceSession(str(model), options, providers=["CPUExecutionProvider"])
    runs = {"ort_python_us": lambda: session.run(None, {"image": batch})}
    if checkpoint:
        import torch

        from crt_models.checkpoint import load_generator

        torch.set_num_threads(threads)
        generator, _ = load_generator(str(checkpoint))
        generator.eval()
        tensor = torch.from_numpy(batch)

        def eager():
            with torch.inference_mode():
                generator(tensor)

        runs["torch_eager_us"] = eager
    return {name: median_us(values) for name, values in interleaved(runs, iters).items()}


def bus_hop(bin_dir: Path, model: Path, side: int, cameras: int, iters: int, threads: int) -> list[float]:
    port = free_port()
    node = subprocess.Popen(
        [
            str(bin_dir / "crt-node"),
            "--model",
            str(model),
            "--input",
            "bench/in",
            "--output",
            "bench/out",
            "--threads",
            str(threads),
            "--zenoh-port",
            str(port),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    session = open_session(port=port)
    try:
        restored = LatestSubscriber.frames(session, "bench/out")
        publisher = HopPublisher(session, "bench/in", "bench")
        if not publisher.wait_for_subscriber(30):
            raise RuntimeError("crt-node never subscribed")
        names = [f"camera{i}" for i in range(cameras)]
        frames = [synthetic_frame(step, side, side, names) for step in range(iters + 3)]
        hop, inside = [], []
        for index, frame in enumerate(frames):
            started = time.perf_counter()
            publisher.publish(frame, now_unix_ns())
            received = restored.recv(timeout=60)
            if received is None:
                raise RuntimeError("no restored frame within 60 s")
            if index >= 3:
                hop.append(time.perf_counter() - started)
                node_hop = received.message.hops[-1]
                inside.append((node_hop.send_unix_ns - node_hop.recv_unix_ns) / 1e9)
        return hop, inside
    finally:
        session.close()
        node.terminate()
        node.wait(timeout=10)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", type=Path, required=True)
    parser.add_argument("--checkpoint", type=Path)
    parser.add_argument("--sizes", default="224,360,480")
    parser.add_argument("--cameras", default="1,2")
    parser.add_argument("--iters", type=int, default=20)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--bin-dir", type=Path, default=Path(os.environ.get("CRT_BIN_DIR", REPO / "target/release")))
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()

    rows = []
    for side in [int(s) for s in args.sizes.split(",")]:
        for cameras in [int(c) for c in args.cameras.split(",")]:
            rust = rust_bench(args.bin_dir, args.model, side, cameras, args.iters, args.threads)
            size = run_size(args.model, side)
            batch = np.random.default_rng(0).random((cameras, 3, size, size), dtype=np.float32)
            hop, inside = bus_hop(args.bin_dir, args.model, side, cameras, args.iters, args.threads)
            row = {
                "frame": f"{side}x{side}",
                "cameras": cameras,
                "run_size": rust["run_size"],
                "ort_bare_rust_us": rust["bare_run_us"]["p50"],
                "restore_step_rust_us": rust["restore_us"]["p50"],
                "bus_hop_us": median_us(hop),
                "node_inside_us": median_us(inside),
                **python_runs(args.model, args.checkpoint, batch, args.iters, args.threads),
            }
            # Each pair below was measured interleaved in one process, so its ratio is robust to
            # the machine's load; ratios across pairs are only as steady as the load was.
            row["restore_over_bare"] = row["restore_step_rust_us"] / row["ort_bare_rust_us"]
            row["hop_over_inside"] = row["bus_hop_us"] / row["node_inside_us"]
            if "torch_eager_us" in row:
                row["torch_over_ort_python"] = row["torch_eager_us"] / row["ort_python_us"]
            rows.append(row)
            print(json.dumps(row), flush=True)

    table = render(rows, args)
    print(table)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(table)
        args.out.with_suffix(".json").write_text(json.dumps(rows, indent=2))
    return 0


def render(rows: list[dict], args) -> str:
    lines = [
        f"Model `{args.model}`, {args.threads} thread(s), median of {args.iters} runs each.",
        f"Command: `{' '.join(sys.argv)}`",
        "",
        "Each ratio compares two things measured interleaved, on the same frames, in one run:",
        "restore step / bare ort run (both Rust, one process); bus hop (publish to receive) / the",
        "node's own time for those frames (its hop stamps); PyTorch eager / onnxruntime (both",
        "Python, one process). Absolute times are for orientation only (a shared 2-core machine).",
        "",
        "| frame | cameras | run at | bare ort (Rust) ms | restore / bare | bus hop / node | torch eager / ort |",
        "|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        torch_ratio = f"{row['torch_over_ort_python']:.2f}" if "torch_over_ort_python" in row else "n/a"
        lines.append(
            f"| {row['frame']} | {row['cameras']} | {row['run_size']} | {row['ort_bare_rust_us'] / 1000:.1f} | "
            f"{row['restore_over_bare']:.2f} | {row['hop_over_inside']:.2f} | {torch_ratio} |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
