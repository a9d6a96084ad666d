"""`crt-quantize`: an fp32 CRT ONNX model -> a second, int8 model with its measured cost in PSNR.

Dynamic quantisation (ONNX Runtime's ``quantize_dynamic``): weights of MatMul and Gemm stored as
per-channel int8 in 7 bits (``reduce_range``), activations quantised on the fly as uint8. The 7
bits are for CPUs without VNNI (AVX2, AVX-512 before VNNI): there ONNX Runtime multiplies uint8 by
int8 with an instruction whose 16-bit sums saturate on full-range weights, and the twin of the
Meta-World ViT lost up to 0.22 dB on an AVX2 machine where it lost 0.013 on the machine that made
it; with 7-bit weights it loses at most 0.024 dB on that AVX2 machine (``models/README.md``).

Only MatMul/Gemm: left to its defaults on an opset-23 graph it also rewrites the fused
``Attention`` node into a ``QAttention`` that does not load. The fp32 model's metadata is carried
over, and the int8 model adds:

- ``crt.int8``: how it was quantised, and from which file (its sha256);
- ``crt.int8_psnr_delta_db``: per corruption, int8 PSNR minus fp32 PSNR on the paired sets given
  with ``--data`` (JSON), and ``crt.int8_eval_data``: which sets, how many pairs.

    crt-quantize --model models/libero.onnx --out models/libero-int8.onnx \\
        --data models/tests/frames/libero

``crt-export --int8`` runs the same after writing its fp32 model.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
from pathlib import Path

QUANTIZED_OPS = ["MatMul", "Gemm"]


def quantize_int8(src: str | Path, out: str | Path, *, data: list[str] | None = None) -> dict[str, float]:
    """Writes the int8 twin of ``src`` to ``out``; returns {corruption: PSNR delta dB} on ``data``."""
    import onnx
    from onnxruntime.quantization import QuantType, quantize_dynamic

    src, out = Path(src), Path(out)
    source = onnx.load(str(src))
    metadata = {p.key: p.value for p in source.metadata_props}
    with tempfile.TemporaryDirectory() as scratch:
        raw = Path(scratch) / "int8.onnx"
        quantize_dynamic(str(src), str(raw), op_types_to_quantize=QUANTIZED_OPS, per_channel=True,
                         reduce_range=True, weight_type=QuantType.QInt8)
        model = onnx.load(str(raw))
        deltas = psnr_deltas(src, raw, data) if data else {}
    metadata.update({
        "crt.int8": (f"dynamic, per-channel 7-bit int8 weights of {'/'.join(QUANTIZED_OPS)}, from {src.name} "
                     f"(sha256 {hashlib.sha256(src.read_bytes()).hexdigest()})"),
        "crt.int8_psnr_delta_db": json.dumps(deltas, sort_keys=True) if data else "not measured",
        "crt.int8_eval_data": ", ".join(data) if data else "none",
    })
    del model.metadata_props[:]
    for key, value in sorted(metadata.items()):
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(model)
    out.parent.mkdir(parents=True, exist_ok=True)
    onnx.save_model(model, str(out))
    return deltas


def psnr_deltas(fp32: Path, int8: Path, data: list[str]) -> dict[str, float]:
    """Per corruption: mean PSNR of the int8 model minus the fp32 model's, on the same pairs."""
    from .evaluate import OnnxRestorer, evaluate

    methods = {"fp32": OnnxRestorer(str(fp32)), "int8": OnnxRestorer(str(int8))}
    results = evaluate(data, methods, limit=None, split="all")
    return {label: round(cells["int8"]["psnr"] - cells["fp32"]["psnr"], 4) for label, cells in results.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="crt-quantize", description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", required=True, help="the fp32 CRT generator (ONNX)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--data", action="append", help="a paired set the PSNR delta is measured on (repeatable)")
    args = ap.parse_args(argv)
    if not Path(args.model).is_file():
        print(f"crt-quantize: no model at {args.model}", file=sys.stderr)
        return 2
    deltas = quantize_int8(args.model, args.out, data=args.data)
    size = lambda p: Path(p).stat().st_size / 1e6  # noqa: E731
    print(f"crt-quantize: wrote {args.out} ({size(args.model):.2f} -> {size(args.out):.2f} MB)")
    for label, delta in sorted(deltas.items()):
        print(f"crt-quantize: {label}: int8 - fp32 = {delta:+.3f} dB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
