"""``crt-detector``: training, export and evaluation of the corruption detector (the model is
:mod:`crt_models.detector`), beside the generator's ``crt-train``.

    crt-detector train --data models/data/mw-* --out models/runs/detector-mw
    crt-detector export --checkpoint models/runs/detector-mw/detector.safetensors --out models/detector-metaworld.onnx
    crt-detector eval --model models/detector-metaworld.onnx --data models/data/mw-* [--out report.md]

    crt-detector train --sets models/data/gate-metaworld/sets.json --out models/runs/gate-mw   # split file data
    crt-detector eval --model models/detector-metaworld.onnx --sets models/data/gate-metaworld/sets.json \
        --split test --out models/runs/gate-mw-test.md

With ``--data`` it trains on the generator's paired sets: every clean frame is a negative, every
corrupted copy a positive labelled with its spec, split 80/20 by episode. With ``--sets`` it takes
the sets ``crt-dataset gate-sets`` made from a split file (``models/gate/*.toml``): trained on the
train split, selected and calibrated on the dev split (tasks and render styles training never saw),
and reported on the test split (other such tasks) once. Samples: :mod:`crt_models.detector_data`;
rates, calibration and the report: :mod:`crt_models.detector_report`.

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

from crt_models.detector import MULTIPLE, CorruptionDetector, ExportWrapper
from crt_models.detector_data import (
    Sample,
    as_float,
    check_held_out,
    from_gate_sets,
    from_paired_sets,
    load_image,
    split_tasks_and_styles,
)
from crt_models.detector_report import TARGET_FPR, calibrate, held_out_table, rates

SCORE_BATCH = 64


def training_samples(args) -> tuple[list[Sample], list[Sample], list[str]]:
    if args.sets:
        check_held_out(args.sets)
        train_set, kinds = from_gate_sets(args.sets, "train")
        val_set, _ = from_gate_sets(args.sets, "dev", kinds)
        return train_set, val_set, kinds
    return from_paired_sets(args.data, args.seed)


def load_cache(samples: list[Sample]) -> dict[Path, torch.Tensor]:
    return {s.path: load_image(s.path) for s in samples}


def train(args) -> int:
    torch.manual_seed(args.seed)
    random.seed(args.seed)
    train_set, val_set, kinds = training_samples(args)
    print(f"crt-detector: {len(train_set)} train / {len(val_set)} val images, kinds {kinds}", flush=True)
    model = CorruptionDetector(len(kinds), args.width)
    optimizer = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=1e-4)
    scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=args.epochs) if args.cosine else None
    # Clean frames are the minority: weight them up so a trivial "always corrupted" loses.
    positive_share = sum(s.target for s in train_set) / len(train_set)
    pos_weight = torch.tensor((1 - positive_share) / positive_share)
    cache = load_cache(train_set + val_set)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log = (out / "train.log").open("a")
    rng = random.Random(args.seed)
    light_draws = torch.Generator().manual_seed(args.seed)
    started = time.time()
    best = float("-inf")
    negatives = [i for i, s in enumerate(train_set) if s.target == 0.0]
    cleans = [i for i, s in enumerate(train_set) if s.spec == "clean"]
    corrupted = [i for i, s in enumerate(train_set) if s.spec != "clean"]
    hard: list[int] = []
    for epoch in range(1, args.epochs + 1):
        model.train()
        # Every clean frame each epoch, a fresh random share of the corrupted copies (a clean
        # frame has up to 27 of them), and the hard negatives (clean or pass-through frames the
        # last epoch scored high) again.
        share = args.corrupted_share
        drawn = corrupted if share >= 1.0 else [i for i in corrupted if rng.random() < share]
        order = cleans + drawn
        order += hard * args.hard_negative_repeat
        rng.shuffle(order)
        total = 0.0
        for start in range(0, len(order), args.batch_size):
            batch = [train_set[i] for i in order[start : start + args.batch_size]]
            # Same-size batches: frames of one set share a size; group by shape.
            by_shape: dict[tuple, list[Sample]] = {}
            for item in batch:
                by_shape.setdefault(tuple(cache[item.path].shape), []).append(item)
            optimizer.zero_grad()
            loss_sum = 0.0
            for items in by_shape.values():
                images = rescale(as_float(torch.stack([cache[s.path] for s in items])), rng.choice(args.scales))
                if args.flip and rng.random() < 0.5:
                    # Mirrored scenes are scenes too; the paper's corruptions look the same mirrored.
                    images = images.flip(-1)
                if args.light_gain:
                    images = relight(images, args.light_gain, light_draws)
                if args.zoom:
                    images = zoom(images, args.zoom, light_draws)
                target = torch.tensor([s.target for s in items])
                kind = torch.tensor([s.kind for s in items])
                logit, kind_logits = model(images)
                loss = nn.functional.binary_cross_entropy_with_logits(logit, target, pos_weight=pos_weight)
                if (kind >= 0).any():
                    loss = loss + 0.5 * nn.functional.cross_entropy(kind_logits[kind >= 0], kind[kind >= 0])
                (loss * len(items) / len(batch)).backward()
                loss_sum += float(loss.detach()) * len(items)
            optimizer.step()
            total += loss_sum
        if scheduler:
            scheduler.step()
        if args.hard_negative_repeat:
            scores = score_torch(model, [train_set[i] for i in negatives], cache)
            hard = [i for i, score in zip(negatives, scores, strict=True) if score >= args.hard_negative_score]
        report, threshold, quality = validate(model, val_set, cache, args)
        line = {
            "epoch": epoch,
            "loss": total / len(order),
            "elapsed_min": round((time.time() - started) / 60, 1),
            "hard_negatives": len(hard),
            "threshold": threshold,
            **report,
        }
        print(json.dumps(line), flush=True)
        log.write(json.dumps(line) + "\n")
        log.flush()
        if quality <= best:
            continue
        best = quality
        metadata = {
            "kinds": ",".join(kinds),
            "width": str(args.width),
            "data": args.sets or " ".join(args.data),
            "epoch": str(epoch),
            "selection": json.dumps(report),
        }
        if args.sets:
            tasks, styles = split_tasks_and_styles(args.sets, "train")
            metadata |= {"threshold": f"{threshold:.6f}", "train_tasks": ",".join(sorted(tasks)),
                         "train_styles": ",".join(sorted(styles))}
        save_file(model.state_dict(), str(out / "detector.safetensors"), metadata=metadata)
    return 0


def validate(model, val_set: list[Sample], cache, args) -> tuple[dict, float, float]:
    """(rates at every validated size, the threshold, how good the epoch is: higher is better).

    With --data: threshold 0.5, and the epoch's worst false-positive rate across sizes first (a
    detector firing on clean frames at one size makes the gate useless there), then its mean
    detection rate. With --sets: the threshold calibrated on these (dev) frames to TARGET_FPR at
    every size, and the epoch's worst detection over the restore specs at that threshold."""
    by_side = {side: score_torch(model, val_set, cache, side) for side in args.scales_val}
    if not args.sets:
        report = {}
        for side, scores in by_side.items():
            report.update({f"{key}@{side}": value for key, value in rates(val_set, scores, 0.5).items()})
        return report, 0.5, selection_score(report)
    clean = [i for i, s in enumerate(val_set) if s.target == 0.0 and s.spec == "clean"]
    threshold = calibrate([[scores[i] for i in clean] for scores in by_side.values()], TARGET_FPR)
    report = {}
    for side, scores in by_side.items():
        report.update({f"{key}@{side}": value for key, value in rates(val_set, scores, threshold).items()})
    detections = [v for k, v in report.items() if k.startswith("detect:")]
    # Ties (e.g. every spec at 1.0) go to the lower threshold: more room below the clean scores.
    return report, threshold, min(detections) - 1e-3 * threshold


def selection_score(report: dict) -> float:
    """Higher is better: 1 - worst false-positive rate, plus the mean detection rate over kinds and
    sizes (each in [0, 1]), so no false positives come first and detection second."""
    fprs = [v for k, v in report.items() if k.startswith("false_positive_rate")]
    hits = [v for k, v in report.items() if k.startswith("detect:") and v is not None]
    return 2.0 * (1.0 - max(fprs)) + (sum(hits) / len(hits) if hits else 0.0)


def relight(images: torch.Tensor, gain: float, generator: torch.Generator) -> torch.Tensor:
    """Each image scaled by its own exposure gain in 1 +- gain, tinted per channel by up to
    +- gain / 4, and clipped: a room lit brighter or darker, highlights burnt out.

    The render styles vary the scene's lights before rendering; this varies the rendered frame,
    so every training frame (clean, corrupted or passed) is seen under many exposures. A corrupted
    frame relit is still corrupted, a clean one still clean."""
    n = images.shape[0]
    scale = 1 + gain * (2 * torch.rand(n, 1, 1, 1, generator=generator) - 1)
    tint = 1 + gain / 4 * (2 * torch.rand(n, 3, 1, 1, generator=generator) - 1)
    return (images * scale * tint).clamp(0.0, 1.0)


def zoom(images: torch.Tensor, amount: float, generator: torch.Generator) -> torch.Tensor:
    """Each image cropped to a random window of 1 - u * amount of its side (u uniform in [0, 1]),
    anywhere in the frame, and stretched back: the camera a little closer or narrower, as a moved
    mount or another lens would see the scene. The corruptions survive it (a line stays a line,
    noise stays noise at these factors)."""
    n, _, h, w = images.shape
    out = torch.empty_like(images)
    draws = torch.rand(n, 3, generator=generator)
    for i, (u, fy, fx) in enumerate(draws.tolist()):
        ch, cw = max(1, round(h * (1 - u * amount))), max(1, round(w * (1 - u * amount)))
        top, left = int(fy * (h - ch + 1)), int(fx * (w - cw + 1))
        window = images[i : i + 1, :, top : top + ch, left : left + cw]
        out[i] = torch.nn.functional.interpolate(window, size=(h, w), mode="bilinear", align_corners=False)[0]
    return out


def rescale(images: torch.Tensor, side: int) -> torch.Tensor:
    """Bilinear resize to side x side (no antialiasing, like crt-node's resize): the detector must
    not depend on the exact frame size it was trained at."""
    if images.shape[-2:] == (side, side):
        return images
    return torch.nn.functional.interpolate(images, size=(side, side), mode="bilinear", align_corners=False)


@torch.no_grad()
def score_torch(model, samples: list[Sample], cache, side: int | None = None) -> list[float]:
    """P(corrupted) for each sample, in batches of one frame size."""
    was_training = model.training
    model.eval()
    scores = [0.0] * len(samples)
    by_shape: dict[tuple, list[int]] = {}
    for i, s in enumerate(samples):
        by_shape.setdefault(tuple(cache[s.path].shape), []).append(i)
    for indices in by_shape.values():
        for start in range(0, len(indices), SCORE_BATCH):
            chunk = indices[start : start + SCORE_BATCH]
            images = as_float(torch.stack([cache[samples[i].path] for i in chunk]))
            logit, _ = model(rescale(images, side) if side else images)
            for i, value in zip(chunk, torch.sigmoid(logit).tolist(), strict=True):
                scores[i] = value
    model.train(was_training)
    return scores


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
        # A split-file detector: its dev-calibrated threshold and what it was trained on (the
        # test keeps the held-out split disjoint from these).
        **({"crt.detector.threshold": meta["threshold"], "crt.detector.train_tasks": meta["train_tasks"],
            "crt.detector.train_styles": meta["train_styles"]} if "threshold" in meta else {}),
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


def onnx_scores(session, samples: list[Sample], side: int | None = None) -> list[float]:
    scores = []
    for start in range(0, len(samples), SCORE_BATCH):
        chunk = samples[start : start + SCORE_BATCH]
        by_shape: dict[tuple, list[int]] = {}
        for i, s in enumerate(chunk):
            by_shape.setdefault(tuple(load_image(s.path).shape), []).append(i)
        out = [0.0] * len(chunk)
        for indices in by_shape.values():
            images = as_float(torch.stack([load_image(chunk[i].path) for i in indices]))
            images = rescale(images, side) if side else images
            (score, _) = session.run(None, {"image": images.numpy()})
            for i, value in zip(indices, score.tolist(), strict=True):
                out[i] = float(value)
        scores += out
    return scores


def evaluate_onnx(args) -> int:
    import onnxruntime as ort

    session = ort.InferenceSession(args.model, providers=["CPUExecutionProvider"])
    metadata = session.get_modelmeta().custom_metadata_map
    if args.sets:
        return evaluate_held_out(args, session, metadata)
    kinds = metadata["crt.detector.kinds"].split(",")
    train_set, val_set, data_kinds = from_paired_sets(args.data, args.seed)
    scored = val_set if args.split == "val" else train_set + val_set
    scores = onnx_scores(session, scored)
    threshold = args.threshold if args.threshold is not None else 0.5
    result = rates(scored, scores, threshold)
    lines = [
        (f"Held-out frames (the 20 % validation episodes) of {' '.join(args.data)}; threshold {threshold}."
         if args.split == "val" else
         f"Every frame of the independent test set {' '.join(args.data)}; threshold {threshold}."),
        f"Command: `crt-detector eval --model {args.model} --data {' '.join(args.data)}"
        + (" --split all`" if args.split == "all" else "`"),
        "",
        "| frames | detection rate | n |",
        "|---|---|---|",
    ]
    for kind in kinds:
        n = sum(1 for s in scored if s.spec == kind and kind in data_kinds)
        if n:
            lines.append(f"| {kind} | {result[f'detect:{kind}']:.3f} | {n} |")
    lines.append(f"| clean (false-positive rate) | {result['false_positive_rate']:.3f} | {result['clean_n']} |")
    table = "\n".join(lines) + "\n"
    print(table)
    if args.out:
        Path(args.out).write_text(table)
    return 0


def evaluate_held_out(args, session, metadata: dict) -> int:
    """One split of a sets.json (the test split: once per shipped detector), at every --side."""
    check_held_out(args.sets)
    trained_on = set(filter(None, metadata.get("crt.detector.train_tasks", "").split(",")))
    tasks, _ = split_tasks_and_styles(args.sets, args.split)
    if trained_on & tasks:
        raise SystemExit(f"crt-detector: {args.model} was trained on {sorted(trained_on & tasks)}, "
                         f"which split {args.split} holds out")
    threshold = args.threshold if args.threshold is not None else float(metadata.get("crt.detector.threshold", 0.5))
    samples, _ = from_gate_sets(args.sets, args.split)
    sides = args.side or [None]
    parts, numbers = [], {}
    for side in sides:
        scores = onnx_scores(session, samples, side)
        size = f"{side}²" if side else "the sets' own size"
        table, numbers[str(side or "native")] = held_out_table(samples, scores, threshold,
                                                               f"Split {args.split}, frames at {size}")
        parts.append(table)
    head = (f"Command: `crt-detector eval --model {args.model} --sets {args.sets} --split {args.split}"
            + "".join(f" --side {side}" for side in args.side or []) + "`\n\n")
    report = head + "\n".join(parts)
    print(report)
    if args.out:
        Path(args.out).write_text(report)
        Path(args.out).with_suffix(".json").write_text(json.dumps(numbers, indent=1, sort_keys=True) + "\n")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="crt-detector", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train")
    source = t.add_mutually_exclusive_group(required=True)
    source.add_argument("--data", nargs="+", help="paired-set directories (split 80/20 by episode)")
    source.add_argument("--sets", help="sets.json of crt-dataset gate-sets (train, dev and test splits)")
    t.add_argument("--hard-negative-repeat", type=int, default=0,
                   help="repeat clean/pass-through frames the last epoch scored high this many extra times")
    t.add_argument("--hard-negative-score", type=float, default=0.3)
    t.add_argument("--cosine", action="store_true", help="cosine learning-rate decay over the epochs")
    t.add_argument("--flip", action="store_true", help="mirror half the batches left-right")
    t.add_argument("--zoom", type=float, default=0.0,
                   help="crop every training frame to 1 - u * this of its side and stretch it back; 0: off")
    t.add_argument("--light-gain", type=float, default=0.0,
                   help="relight every training frame by a gain in 1 +- this (and a tint), clipped; 0: off")
    t.add_argument("--corrupted-share", type=float, default=1.0,
                   help="share of the corrupted copies drawn afresh each epoch (every clean frame is used)")
    t.add_argument("--threads", type=int, default=1)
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
    source = v.add_mutually_exclusive_group(required=True)
    source.add_argument("--data", nargs="+")
    source.add_argument("--sets", help="sets.json of crt-dataset gate-sets; score --split (dev or test)")
    v.add_argument("--threshold", type=float, help="default: the model's calibrated threshold, else 0.5")
    v.add_argument("--side", type=int, action="append", help="score the frames resized to this side (repeatable)")
    v.add_argument("--seed", type=int, default=0)
    v.add_argument("--split", choices=["val", "all", "dev", "test"], default="val",
                   help="--data: val, the validation side of the seeded split, or all, every frame (an "
                        "independent test set); --sets: the split to score")
    v.add_argument("--out")
    args = parser.parse_args(argv)
    torch.set_num_threads(getattr(args, "threads", 1))
    return {"train": train, "export": export, "eval": evaluate_onnx}[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
