"""`crt-export`: a CRT generator checkpoint -> ONNX for crt-node (ONNX Runtime).

Interface (stable; crt-node is written against it):
    input  `image`    float32 [N, 3, H, W], RGB in [0, 1]
    output `restored` float32 [N, 3, H, W], RGB in [0, 1]
N is dynamic. H and W are dynamic multiples of the patch (`--dynamic-hw`, the default) or fixed
to `--size` (`--fixed-hw`). The ONNX metadata (`metadata_props`) says which, and carries the
provenance: preset, config, input size, patch, training data, corruptions seen, git revision,
sha256 of the weights. After export the model is run in onnxruntime against PyTorch on the frames
given with `--frames` (or seeded random images) and the max abs difference is reported; the
export fails if it exceeds `--tolerance`.

    crt-export --checkpoint models/runs/metaworld/best.safetensors --out models/metaworld.onnx \
        --frames data/metaworld/val-frames
    crt-export --random-init --preset tiny --seed 0 --size 64 --out fixture.onnx
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch

from .checkpoint import load_generator, weights_sha256
from .conv_restorer import ConvConfig
from .generator import PRESETS, build_generator, count_parameters, get_config

INPUT_NAME = "image"
OUTPUT_NAME = "restored"
# 23: scaled_dot_product_attention exports as one fused ONNX Attention node (ONNX Runtime >= 1.22
# runs it on the CPU), where 18 decomposes it into MatMul/Softmax.
OPSET = 23


def git_revision() -> str:
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                             cwd=Path(__file__).resolve().parent).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "."], capture_output=True, text=True,
                               cwd=Path(__file__).resolve().parents[2]).stdout.strip()
        return rev + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def export_onnx(model: torch.nn.Module, out: str | Path, *, size: int, dynamic_hw: bool, metadata: dict[str, str],
                opset: int = OPSET) -> None:
    """Writes the ONNX file with the stable interface and metadata (one self-contained file)."""
    import onnx

    model = model.eval().float()
    p = model.window or model.multiple
    example = torch.rand(2, 3, size, size, generator=torch.Generator().manual_seed(0))
    batch = torch.export.Dim("batch", min=1, max=1024)
    shapes: dict = {0: batch}
    if dynamic_hw:
        shapes[2] = p * torch.export.Dim("h_patches", min=1, max=4096 // p)
        shapes[3] = p * torch.export.Dim("w_patches", min=1, max=4096 // p)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with torch.no_grad():
        program = torch.onnx.export(model, (example,), dynamo=True, input_names=[INPUT_NAME],
                                    output_names=[OUTPUT_NAME], dynamic_shapes={"image": shapes},
                                    opset_version=opset, external_data=False, verbose=False)
    program.optimize()
    proto = program.model_proto
    # Name the symbolic dims plainly for readers of the graph.
    names = {0: "N", 2: "H", 3: "W"}
    for vi in (*proto.graph.input, *proto.graph.output):
        for i, d in enumerate(vi.type.tensor_type.shape.dim):
            if d.dim_param and i in names:
                d.dim_param = names[i]
    del proto.metadata_props[:]
    for k, v in sorted(metadata.items()):
        entry = proto.metadata_props.add()
        entry.key, entry.value = k, str(v)
    proto.producer_name = "crt-models"
    onnx.checker.check_model(proto)
    onnx.save_model(proto, str(out))


def load_frames(folder: str | Path, size: int | None, patch: int, limit: int = 4) -> torch.Tensor:
    """Up to `limit` PNG frames from a folder (recursive), cropped to a multiple of the patch
    (or center-cropped to `size`), as float32 [N,3,H,W] in [0,1]."""
    from PIL import Image

    files = sorted(Path(folder).rglob("*.png"))[:limit]
    if not files:
        raise FileNotFoundError(f"no .png frames under {folder}")
    out = []
    for f in files:
        a = np.asarray(Image.open(f).convert("RGB"), dtype=np.float32) / 255.0
        h, w = a.shape[:2]
        if size is not None:
            top, left = max(0, (h - size) // 2), max(0, (w - size) // 2)
            a = a[top : top + size, left : left + size]
        h, w = a.shape[0] - a.shape[0] % patch, a.shape[1] - a.shape[1] % patch
        out.append(torch.from_numpy(a[:h, :w].copy()).permute(2, 0, 1))
    shape = out[0].shape
    return torch.stack([t for t in out if t.shape == shape])


def parity(model: torch.nn.Module, onnx_path: str | Path, images: torch.Tensor) -> float:
    """Max abs difference between onnxruntime (CPU) and PyTorch on `images`."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 2
    sess = ort.InferenceSession(str(onnx_path), opts, providers=["CPUExecutionProvider"])
    with torch.no_grad():
        ref = model.eval().float()(images).numpy()
    got = sess.run([OUTPUT_NAME], {INPUT_NAME: images.numpy().astype(np.float32)})[0]
    if got.shape != ref.shape:
        raise AssertionError(f"onnx output shape {got.shape} != torch {ref.shape}")
    return float(np.abs(got - ref).max())


def read_onnx_metadata(path: str | Path) -> dict[str, str]:
    import onnx

    proto = onnx.load(str(path), load_external_data=False)
    return {p.key: p.value for p in proto.metadata_props}


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="crt-export", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="a safetensors checkpoint written by crt-train")
    src.add_argument("--random-init", action="store_true", help="export a seeded random-init model (fixtures)")
    ap.add_argument("--preset", default="tiny", choices=sorted(PRESETS), help="with --random-init")
    ap.add_argument("--seed", type=int, default=0, help="with --random-init")
    ap.add_argument("--out", required=True)
    ap.add_argument("--size", type=int, default=None, help="example/fixed H=W (default: the preset's image_size)")
    hw = ap.add_mutually_exclusive_group()
    hw.add_argument("--dynamic-hw", dest="dynamic_hw", action="store_true", default=True,
                    help="H, W dynamic multiples of the patch (default)")
    hw.add_argument("--fixed-hw", dest="dynamic_hw", action="store_false", help="H = W = --size only")
    ap.add_argument("--frames", help="folder of real PNG frames for the parity check")
    ap.add_argument("--tolerance", type=float, default=1e-4, help="max abs diff ONNX vs PyTorch (fail above)")
    ap.add_argument("--training-data", default=None, help="override the training-data note")
    ap.add_argument("--opset", type=int, default=OPSET)
    ap.add_argument("--int8", action="store_true",
                    help="also write its int8 twin OUT-int8.onnx (see crt-quantize), measured on --int8-data")
    ap.add_argument("--int8-data", action="append", help="with --int8: a paired set to measure it on (repeatable)")
    ap.add_argument("--window", type=int, default=None,
                    help="restore in independent WxW tiles (H, W must be multiples of it); default: whole frame")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    torch.manual_seed(args.seed)
    if args.checkpoint:
        model, meta = load_generator(args.checkpoint)
        extra = json.loads(meta.get("extra", "{}"))
        preset = meta.get("preset", "unknown")
        training_data = extra.get("training_data", "unknown")
        corruptions = extra.get("corruptions", [])
        trained = extra.get("trained", "")
    else:
        model = build_generator(get_config(args.preset))
        if model.cfg.residual:
            # The residual head starts at zero (an identity model); a fixture must not be one.
            torch.nn.init.trunc_normal_(model.head.weight, std=0.02)
        preset, training_data, corruptions = args.preset, "none (random init)", []
        trained = f"random init, torch.manual_seed({args.seed}), head ~ trunc_normal(std=0.02)"
    if args.training_data is not None:
        training_data = args.training_data
    cfg = model.cfg
    if args.window:
        if not hasattr(cfg, "patch"):
            print("crt-export: --window is for the ViT generators (a conv restorer is linear in the pixels already)",
                  file=sys.stderr)
            return 2
        if args.window % cfg.patch:
            print(f"crt-export: --window {args.window} is not a multiple of the patch {cfg.patch}", file=sys.stderr)
            return 2
        model.window = args.window
    multiple = args.window or cfg.multiple
    size = args.size or cfg.image_size
    if size % multiple:
        print(f"crt-export: --size {size} is not a multiple of {multiple}", file=sys.stderr)
        return 2
    whole_frame = ("none (a convolutional net: local, no attention)" if isinstance(cfg, ConvConfig)
                   else "none (global attention over the whole frame)")
    metadata = {
        "crt.interface": "image float32 [N,3,H,W] RGB in [0,1] -> restored float32 [N,3,H,W] in [0,1]",
        "crt.input_size": f"{size}x{size}",
        "crt.dynamic_hw": "true" if args.dynamic_hw else "false",
        "crt.hw_multiple_of": str(multiple),
        "crt.window": str(args.window or whole_frame),
        "crt.preset": preset,
        "crt.config": json.dumps(cfg.to_dict(), sort_keys=True),
        "crt.parameters": str(count_parameters(model)),
        "crt.training_data": training_data,
        "crt.corruptions_seen": ",".join(corruptions),
        "crt.trained": trained,
        "crt.git_revision": git_revision(),
        "crt.weights_sha256": weights_sha256(model.state_dict()),
        "crt.torch_version": torch.__version__,
    }
    export_onnx(model, args.out, size=size, dynamic_hw=args.dynamic_hw, metadata=metadata, opset=args.opset)
    if args.frames:
        try:
            images = load_frames(args.frames, size if not args.dynamic_hw else None, multiple)
        except FileNotFoundError as err:
            print(f"crt-export: {err}", file=sys.stderr)
            return 2
        what = f"{len(images)} real frames {tuple(images.shape[2:])} from {args.frames}"
    else:
        images = torch.rand(2, 3, size, size, generator=torch.Generator().manual_seed(1))
        what = f"2 seeded random images {size}x{size}"
    diff = parity(model, args.out, images)
    kb = Path(args.out).stat().st_size / 1024
    print(f"crt-export: wrote {args.out} ({kb:.0f} KB, preset {preset}, {metadata['crt.parameters']} params, "
          f"opset {args.opset}, dynamic H,W: {args.dynamic_hw})")
    print(f"crt-export: parity onnxruntime vs PyTorch on {what}: max abs diff {diff:.3g} (tolerance {args.tolerance})")
    if diff > args.tolerance:
        print("crt-export: parity check FAILED", file=sys.stderr)
        return 1
    if args.int8:
        from .quantize import quantize_int8

        twin = Path(args.out).with_name(Path(args.out).stem + "-int8.onnx")
        deltas = quantize_int8(args.out, twin, data=args.int8_data)
        print(f"crt-export: wrote {twin} (int8; PSNR int8 - fp32: "
              f"{', '.join(f'{k} {v:+.3f} dB' for k, v in sorted(deltas.items())) or 'not measured'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
