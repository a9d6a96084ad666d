"""The CRT generator's inference: PyTorch eager against ONNX Runtime at opset 18, opset 23 (fused
Attention) and opset 23 int8, on the same weights and inputs, at equal thread counts.

    .venv/bin/python bench/crt_inference.py --out bench/results/crt-inference.md

Speed does not depend on what the weights learned, so the model is the shipped CRT's architecture
(``--preset cpu-small``, mask gate on) with seeded random weights, exported here three ways. The
int8 model's cost in PSNR is a property of trained weights: it is measured on the shipped models
by ``crt-quantize`` and written in their int8 twins' metadata. Every run is interleaved with the
others, round by round; medians; only ratios within one run are meant to be compared.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

from crt_bridge.restore.contract import session as ort_session
from crt_models.export import export_onnx
from crt_models.generator import CRTGenerator, get_config
from crt_models.quantize import quantize_int8

sys.path.insert(0, str(Path(__file__).resolve().parent))
from crt_node import interleaved  # noqa: E402


def timed_rounds(runs: dict, iters: int) -> dict[str, float]:
    """Median milliseconds per call of each run, interleaved (``crt_node.interleaved``)."""
    return {name: 1e3 * statistics.median(values) for name, values in interleaved(runs, iters).items()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--preset", default="cpu-small")
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--batch", type=int, default=1, help="images per run (cameras of a frame)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--iters", type=int, default=30)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()

    torch.manual_seed(0)
    torch.set_num_threads(args.threads)
    model = CRTGenerator(get_config(args.preset, mask_gate=True)).eval()
    torch.nn.init.normal_(model.head.weight, std=0.02)  # not the zero-initialised identity
    batch = np.random.default_rng(0).random((args.batch, 3, args.size, args.size), dtype=np.float32)
    tensor = torch.from_numpy(batch)
    with tempfile.TemporaryDirectory() as scratch:
        files = {}
        for opset in (18, 23):
            files[f"ort opset {opset}"] = Path(scratch) / f"op{opset}.onnx"
            export_onnx(model, files[f"ort opset {opset}"], size=args.size, dynamic_hw=True, metadata={}, opset=opset)
        files["ort opset 23 int8"] = Path(scratch) / "op23-int8.onnx"
        quantize_int8(files["ort opset 23"], files["ort opset 23 int8"])
        sessions = {name: ort_session(path.read_bytes(), threads=args.threads, what=name)
                    for name, path in files.items()}

        def eager():
            with torch.inference_mode():
                model(tensor)

        runs = {"torch eager": eager}
        outputs = {}
        for name, session in sessions.items():
            runs[name] = lambda session=session: session.run(["restored"], {"image": batch})
            outputs[name] = session.run(["restored"], {"image": batch})[0]
        with torch.inference_mode():
            reference = model(tensor).numpy()
        medians = timed_rounds(runs, args.iters)
    rows = [{"runtime": name, "ms": ms, "speed_vs_torch": medians["torch eager"] / ms,
             "max_abs_diff_vs_torch": float(np.abs(outputs[name] - reference).max()) if name in outputs else 0.0}
            for name, ms in medians.items()]
    lines = [f"`{args.preset}` (mask gate), {args.size}² × {args.batch}, {args.threads} thread(s), median of "
             f"{args.iters} interleaved rounds. Command: `{' '.join(sys.argv)}`", "",
             "| runtime | ms per run | speed vs PyTorch eager | max abs diff vs PyTorch |", "|---|---:|---:|---:|"]
    lines += [f"| {r['runtime']} | {r['ms']:.2f} | {r['speed_vs_torch']:.2f}× | {r['max_abs_diff_vs_torch']:.2g} |"
              for r in rows]
    table = "\n".join(lines) + "\n"
    print(table)
    if args.out:
        args.out.write_text(table)
        args.out.with_suffix(".json").write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
