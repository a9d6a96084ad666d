"""``crt-detector``: training, export and evaluation of the corruption detector (the model is
:mod:`crt_models.detector`), beside the generator's ``crt-train``.

    crt-detector train --data models/data/mw-* --out models/runs/detector-mw
    crt-detector export --checkpoint models/runs/detector-mw/detector.safetensors --out models/detector-metaworld.onnx
    crt-detector eval --model models/detector-metaworld.onnx --data models/data/mw-* [--out report.md]

It trains on the same paired sets as the generator: every clean frame is a negative, every corrupted copy a
positive labelled with its spec. The split is crt_models.data's (80/20 by episode across all the
sets given, seeded), so the held-out numbers are on episodes the detector never saw.

ONNX contract (see services/crt-node/src/detector.rs): input ``image`` float32 [N,3,H,W] in [0,1],
outputs ``score`` [N] and ``kind_logits`` [N,K], metadata ``crt.detector.kinds``.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import time
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch import nn

from crt_models.data import clean_frame_key, load_rgb, read_split, to_tensor
from crt_models.detector import MULTIPLE, CorruptionDetector, ExportWrapper


def samples(roots: list[str], seed: int):
    """(path, is_corrupted, kind) for train and validation: crt_models.data's one split rule."""
    train, val = read_split(roots, 0.2, seed)
    pairs = train + val
    kinds = sorted({p.corruption for p in pairs})

    def expand(subset):
        # Each paired set carries its own copy of the clean frames: count every frame once.
        cleans: dict[str, Path] = {}
        for p in subset:
            cleans.setdefault(clean_frame_key(p), p.clean)
        negatives = [(path, 0.0, -1) for _, path in sorted(cleans.items())]
        return negatives + [(p.corrupted, 1.0, kinds.index(p.corruption)) for p in subset]

    return expand(train), expand(val), kinds


def load_image(path: Path) -> torch.Tensor:
    image = load_rgb(path)
    h, w = image.shape[:2]
    return to_tensor(image[: h - h % MULTIPLE, : w - w % MULTIPLE])


def train(args) -> int:
    torch.manual_seed(args.seed)
    random.seed(args.seed)
    train_set, val_set, kinds = samples(args.data, args.seed)
    print(f"crt-detector: {len(train_set)} train / {len(val_set)} val images, kinds {kinds}", flush=True)
    model = CorruptionDetector(len(kinds), args.width)
    optimizer = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=1e-4)
    # Clean frames are 1 in (kinds + 1): weight them up so a trivial "always corrupted" loses.
    positive_share = sum(s[1] for s in train_set) / len(train_set)
    pos_weight = torch.tensor((1 - positive_share) / positive_share)
    cache = {path: load_image(path) for path, _, _ in train_set + val_set}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log = (out / "train.log").open("a")
    rng = random.Random(args.seed)
    started = time.time()
    best = float("-inf")
    for epoch in range(1, args.epochs + 1):
        model.train()
        order = list(range(len(train_set)))
        rng.shuffle(order)
        total = 0.0
        for start in range(0, len(order), args.batch_size):
            batch = [train_set[i] for i in order[start : start + args.batch_size]]
            # Same-size batches: frames of one set share a size; group by shape.
            by_shape: dict[tuple, list] = {}
            for item in batch:
                by_shape.setdefault(tuple(cache[item[0]].shape), []).append(item)
            optimizer.zero_grad()
            loss_sum = 0.0
            for items in by_shape.values():
                images = rescale(torch.stack([cache[p] for p, _, _ in items]), rng.choice(args.scales))
                target = torch.tensor([t for _, t, _ in items])
                kind = torch.tensor([k for _, _, k in items])
                logit, kind_logits = model(images)
                loss = nn.functional.binary_cross_entropy_with_logits(logit, target, pos_weight=pos_weight)
                if (kind >= 0).any():
                    loss = loss + 0.5 * nn.functional.cross_entropy(kind_logits[kind >= 0], kind[kind >= 0])
                (loss * len(items) / len(batch)).backward()
                loss_sum += float(loss.detach()) * len(items)
            optimizer.step()
            total += loss_sum
        report = {}
        for side in args.scales_val:
            scores = evaluate_torch(model, val_set, kinds, cache, side=side)
            report.update({f"{key}@{side}": value for key, value in scores.items()})
        line = {
            "epoch": epoch,
            "loss": total / len(train_set),
            "elapsed_min": round((time.time() - started) / 60, 1),
            **report,
        }
        print(json.dumps(line), flush=True)
        log.write(json.dumps(line) + "\n")
        log.flush()
        # Keep the epoch that is right at every validated size: its worst false-positive rate
        # across sizes first (a detector firing on clean frames at one size makes the gate useless
        # there), then its mean detection rate.
        quality = selection_score(report)
        if quality <= best:
            continue
        best = quality
        save_file(
            model.state_dict(),
            str(out / "detector.safetensors"),
            metadata={
                "kinds": ",".join(kinds),
                "width": str(args.width),
                "data": " ".join(args.data),
                "epoch": str(epoch),
                "selection": json.dumps(report),
            },
        )
    return 0


@torch.no_grad()
def selection_score(report: dict) -> float:
    """Higher is better: 1 - worst false-positive rate, plus the mean detection rate over kinds and
    sizes (each in [0, 1]), so no false positives come first and detection second."""
    fprs = [v for k, v in report.items() if k.startswith("false_positive_rate")]
    hits = [v for k, v in report.items() if k.startswith("detect:") and v is not None]
    return 2.0 * (1.0 - max(fprs)) + (sum(hits) / len(hits) if hits else 0.0)


def rescale(images: torch.Tensor, side: int) -> torch.Tensor:
    """Bilinear resize to side x side (no antialiasing, like crt-node's resize): the detector must
    not depend on the exact frame size it was trained at."""
    if images.shape[-2:] == (side, side):
        return images
    return torch.nn.functional.interpolate(images, size=(side, side), mode="bilinear", align_corners=False)


def evaluate_torch(model, val_set, kinds, cache, threshold: float = 0.5, side: int | None = None) -> dict:
    model.eval()
    scores = []
    for path, _, _ in val_set:
        image = cache[path][None]
        logit, _ = model(rescale(image, side) if side else image)
        scores.append(float(torch.sigmoid(logit)[0]))
    return rates([(t, k) for _, t, k in val_set], scores, kinds, threshold)


def rates(labels: list[tuple[float, int]], scores: list[float], kinds: list[str], threshold: float) -> dict:
    """False-positive rate on clean frames and detection rate per corruption kind."""
    clean = [s for (t, _), s in zip(labels, scores, strict=True) if t == 0]
    result = {"clean_n": len(clean), "false_positive_rate": float(np.mean([s >= threshold for s in clean]))}
    for index, kind in enumerate(kinds):
        hits = [s >= threshold for (t, k), s in zip(labels, scores, strict=True) if t == 1 and k == index]
        result[f"detect:{kind}"] = float(np.mean(hits)) if hits else None
    return result


def export(args) -> int:
    state = load_file(args.checkpoint)
    with open(args.checkpoint, "rb") as handle:
        header_len = int.from_bytes(handle.read(8), "little")
        meta = json.loads(handle.read(header_len)).get("__metadata__", {})
    kinds = meta["kinds"].split(",")
    model = CorruptionDetector(len(kinds), int(meta["width"]))
    model.load_state_dict(state)
    model.eval()
    # eval() on the wrapper itself: the exporter takes the mode of the module it is given.
    wrapper = ExportWrapper(model).eval()
    example = torch.rand(1, 3, 128, 128, generator=torch.Generator().manual_seed(0))
    torch.onnx.export(
        wrapper,
        (example,),
        args.out,
        input_names=["image"],
        output_names=["score", "kind_logits"],
        dynamic_axes={"image": {0: "N", 2: "H", 3: "W"}, "score": {0: "N"}, "kind_logits": {0: "N"}},
        opset_version=17,
        dynamo=False,
    )
    import onnx

    graph = onnx.load(args.out)
    for key, value in {
        "crt.model_id": Path(args.out).stem,
        "crt.detector.kinds": ",".join(kinds),
        "crt.hw_multiple_of": str(MULTIPLE),
        "crt.interface": "image float32 [N,3,H,W] in [0,1] -> score [N] (P corrupted), kind_logits [N,K]",
        "crt.training_data": meta.get("data", ""),
    }.items():
        graph.metadata_props.add(key=key, value=value)
    onnx.save(graph, args.out)

    import onnxruntime as ort

    session = ort.InferenceSession(args.out, providers=["CPUExecutionProvider"])
    probe = torch.rand(2, 3, 96, 160, generator=torch.Generator().manual_seed(1))
    ours = session.run(None, {"image": probe.numpy()})
    with torch.no_grad():
        theirs = wrapper(probe)
    diff = max(float(np.abs(a - b.numpy()).max()) for a, b in zip(ours, theirs, strict=True))
    print(f"crt-detector: wrote {args.out}; parity onnxruntime vs PyTorch max abs diff {diff:.2e}")
    return 0 if diff < 1e-4 else 1


def evaluate_onnx(args) -> int:
    import onnxruntime as ort

    session = ort.InferenceSession(args.model, providers=["CPUExecutionProvider"])
    kinds = session.get_modelmeta().custom_metadata_map["crt.detector.kinds"].split(",")
    train_set, val_set, data_kinds = samples(args.data, args.seed)
    scored = val_set if args.split == "val" else train_set + val_set
    labels, scores = [], []
    for path, target, kind in scored:
        (score, _) = session.run(None, {"image": load_image(path)[None].numpy()})
        labels.append((target, kinds.index(data_kinds[kind]) if kind >= 0 else -1))
        scores.append(float(score[0]))
    result = rates(labels, scores, kinds, args.threshold)
    lines = [
        (f"Held-out frames (the 20 % validation episodes) of {' '.join(args.data)}; threshold {args.threshold}."
         if args.split == "val" else
         f"Every frame of the independent test set {' '.join(args.data)}; threshold {args.threshold}."),
        f"Command: `crt-detector eval --model {args.model} --data {' '.join(args.data)}"
        + (" --split all`" if args.split == "all" else "`"),
        "",
        "| frames | detection rate | n |",
        "|---|---|---|",
    ]
    for index, kind in enumerate(kinds):
        n = sum(1 for t, k in labels if t == 1 and k == index)
        if n:
            lines.append(f"| {kind} | {result[f'detect:{kind}']:.3f} | {n} |")
    lines.append(f"| clean (false-positive rate) | {result['false_positive_rate']:.3f} | {result['clean_n']} |")
    table = "\n".join(lines) + "\n"
    print(table)
    if args.out:
        Path(args.out).write_text(table)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="crt-detector", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train")
    t.add_argument("--data", nargs="+", required=True, help="paired-set directories")
    t.add_argument("--out", required=True)
    t.add_argument("--epochs", type=int, default=8)
    t.add_argument("--batch-size", type=int, default=16)
    t.add_argument("--lr", type=float, default=2e-3)
    t.add_argument("--width", type=int, default=16)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument(
        "--scales",
        type=lambda v: [int(x) for x in v.split(",")],
        default=[104, 112, 120, 128, 144],
        help="frame sides each batch is resized to at random (scale robustness)",
    )
    t.add_argument(
        "--scales-val",
        type=lambda v: [int(x) for x in v.split(",")],
        default=[120, 128],
        help="sides the validation frames are scored at",
    )
    e = sub.add_parser("export")
    e.add_argument("--checkpoint", required=True)
    e.add_argument("--out", required=True)
    v = sub.add_parser("eval")
    v.add_argument("--model", required=True)
    v.add_argument("--data", nargs="+", required=True)
    v.add_argument("--threshold", type=float, default=0.5)
    v.add_argument("--seed", type=int, default=0)
    v.add_argument("--split", choices=["val", "all"], default="val",
                   help="val: the validation side of the seeded split; all: every frame (an independent test set)")
    v.add_argument("--out")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    return {"train": train, "export": export, "eval": evaluate_onnx}[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
