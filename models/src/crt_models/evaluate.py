"""`crt-eval-restore`: PSNR/SSIM per corruption of the corrupted input, classical baselines and CRT
models on the held-out frames (the validation side of crt-train's seeded 80/20 split).

    crt-eval-restore --data models/data/mw-centered-square --data models/data/mw-gaussian-noise_0.2 ... \
        --model crt=models/metaworld.onnx --limit 20 --json models/results/metaworld.json

Methods (every one sees the same corrupted frames):
- `identity`  the corrupted input itself.
- `median`    3x3 median filter (OpenCV), then 5x5 (`median5`).
- `nlm`       OpenCV non-local means for colour images (h = hColor = 25, 7x7 template, 21x21 search):
              one setting for all corruptions, chosen for sigma = 0.2 noise.
- `telea`     OpenCV Telea inpainting (radius 5) with the *known* mask: the pixels the corruption
              changed (|corrupted - clean| > 8/255 on any channel), an oracle the CRT does not get.
              Not applied where that mask covers over half the frame (Gaussian noise): reported n/a.
- `NAME=FILE.onnx`  a CRT generator exported by crt-export, run in onnxruntime on whole frames.

With `--policy`, also the action fidelity of each method (:mod:`crt_models.fidelity`); `--task`
keeps the frames of the tasks the policy knows.

PSNR in dB over the whole frame; SSIM from pytorch-msssim (11x11 Gaussian window, data range 1).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from .data import Pair, clean_frame_key, load_rgb, read_pairs, read_split
from .metrics import image_metrics

MASK_THRESHOLD = 8


def _median3(corrupted, clean):
    return cv2.medianBlur(corrupted, 3)


def _median5(corrupted, clean):
    return cv2.medianBlur(corrupted, 5)


def _nlm(corrupted, clean):
    return cv2.fastNlMeansDenoisingColored(corrupted, None, 25, 25, 7, 21)


def known_mask(corrupted: np.ndarray, clean: np.ndarray) -> np.ndarray:
    diff = np.abs(corrupted.astype(np.int16) - clean.astype(np.int16)).max(axis=2)
    return (diff > MASK_THRESHOLD).astype(np.uint8) * 255


def _telea(corrupted, clean):
    mask = known_mask(corrupted, clean)
    if mask.mean() / 255 > 0.5:
        return None
    return cv2.inpaint(corrupted, mask, 5, cv2.INPAINT_TELEA)


BASELINES = {"identity": lambda c, _: c, "median": _median3, "median5": _median5, "nlm": _nlm, "telea": _telea}


def pad_to_multiple(image: np.ndarray, multiple: int) -> np.ndarray:
    """A uint8 [H,W,3] frame edge-padded at the bottom and right to sides that are multiples of
    ``multiple`` (what a patch model can take); the caller crops the output back to H, W."""
    h, w = image.shape[:2]
    ph, pw = (-h) % multiple, (-w) % multiple
    return np.pad(image, ((0, ph), (0, pw), (0, 0)), mode="edge") if ph or pw else image


class OnnxRestorer:
    def __init__(self, path: str):
        import onnxruntime as ort

        from .export import read_onnx_metadata

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 2
        self.sess = ort.InferenceSession(path, opts, providers=["CPUExecutionProvider"])
        self.meta = read_onnx_metadata(path)
        self.multiple = int(self.meta.get("crt.hw_multiple_of", "1"))

    def __call__(self, corrupted: np.ndarray, clean) -> np.ndarray:
        h, w = corrupted.shape[:2]
        x = pad_to_multiple(corrupted, self.multiple)
        x = x.astype(np.float32).transpose(2, 0, 1)[None] / 255.0
        y = self.sess.run(["restored"], {"image": x})[0][0].transpose(1, 2, 0)[:h, :w]
        return (np.clip(y, 0, 1) * 255 + 0.5).astype(np.uint8)


CLEAN_ROW = "none (clean frames)"


def viewing_units(pairs: list[Pair], probe) -> list[list[Pair]]:
    """What is scored together: each frame alone, or with a probe, one step's frames of every
    camera (the policy reads them at once), in camera order. A set of one camera gives one frame
    per unit either way, in file order."""
    if probe is None:
        return [[p] for p in pairs]
    steps: dict[tuple, list[Pair]] = {}
    for p in pairs:
        steps.setdefault((p.root, p.task, p.episode, p.step), []).append(p)
    return [sorted(frames, key=lambda p: p.camera) for frames in steps.values()]


def clean_frames(pairs: list[Pair]) -> list[Pair]:
    """Each clean frame once, whichever set names it, as a pair whose "corrupted" input is itself;
    a step's frames all from the first set that has the step (so its cameras stay together)."""
    first_set: dict[tuple, Path] = {}
    for p in pairs:
        first_set.setdefault((p.task, p.episode, p.step), p.root)
    unique = {clean_frame_key(p): p for p in pairs if p.root == first_set[(p.task, p.episode, p.step)]}
    return [replace(p, corrupted=p.clean) for _, p in sorted(unique.items())]


def evaluate(data: list[str], methods: dict, *, limit: int | None, seed: int = 0, split: str = "val",
             probe=None, clean_row: bool = False, tasks: list[str] | None = None) -> dict:
    """{corruption: {method: {"psnr", "ssim", "n", "s_per_frame"[, "action_fidelity"]}}}.

    With ``probe`` (a :class:`crt_models.fidelity.PolicyProbe`), every cell also carries the
    action fidelity of that method on that corruption. With ``clean_row`` (implied by ``probe``),
    a row of every method applied to the clean frames themselves: what a restorer costs when there
    is nothing to restore. ``limit`` counts units (:func:`viewing_units`: frames, or with a probe,
    steps); ``tasks``, when given, keeps only their frames.
    """
    from .fidelity import FidelityTally

    if split == "all":  # an independent test set, never trained on
        pairs = [pair for d in data for pair in read_pairs(d)]
    else:  # the sides of crt-train's split of these same sets
        train, val = read_split(data, 0.2, seed)
        pairs = val if split == "val" else train
    if tasks:
        unknown = sorted(set(tasks) - {p.task for p in pairs})
        if unknown:
            raise ValueError(f"no frames of task(s) {unknown} in these sets")
        pairs = [p for p in pairs if p.task in tasks]
    by_label: dict[str, list] = {}
    for p in pairs:
        by_label.setdefault(p.corruption, []).append(p)
    if clean_row or probe is not None:
        by_label[CLEAN_ROW] = clean_frames(pairs)
    tally = FidelityTally()
    clean_actions: dict[tuple, np.ndarray] = {}
    results: dict = {}
    for label, pairs in sorted(by_label.items()):
        units = viewing_units(pairs, probe)
        if limit and len(units) > limit:
            idx = np.linspace(0, len(units) - 1, limit).round().astype(int)
            units = [units[i] for i in idx]
        acc = {name: {"psnr": [], "ssim": [], "t": 0.0} for name in methods}
        for unit in units:
            cleans = [load_rgb(p.clean) for p in unit]
            corrupted = [load_rgb(p.corrupted) for p in unit]
            step = tuple(clean_frame_key(p) for p in unit)
            if probe is not None and step not in clean_actions:
                clean_actions[step] = probe.step_action(unit, cleans)
            for name, fn in methods.items():
                t0 = time.perf_counter()
                outs = [fn(c, clean) for c, clean in zip(corrupted, cleans, strict=True)]
                acc[name]["t"] += time.perf_counter() - t0
                if any(out is None for out in outs):
                    continue
                for out, clean in zip(outs, cleans, strict=True):
                    ps, ss = image_metrics(out, clean)
                    acc[name]["psnr"].append(ps)
                    acc[name]["ssim"].append(ss)
                if probe is not None:
                    tally.add(label, name, probe.step_action(unit, outs), clean_actions[step])
        frames = sum(len(unit) for unit in units)
        results[label] = {}
        for name, a in acc.items():
            cell = ({"psnr": float(np.mean(a["psnr"])), "ssim": float(np.mean(a["ssim"])), "n": len(a["psnr"]),
                     "s_per_frame": a["t"] / frames} if a["psnr"] else {"n": 0})
            if probe is not None and a["psnr"]:
                cell["action_fidelity"] = tally.fidelity(label, name)
                cell["steps"] = tally.frames(label, name)
            results[label][name] = cell
    return results


def fidelity_markdown(results: dict, methods: list[str]) -> str:
    """The action-fidelity table: mean |Δa| / mean |a| per corruption and method (lower is better)."""
    rows = ["| corruption | steps | " + " | ".join(methods) + " |", "|" + "---|" * (len(methods) + 2)]
    for label, res in results.items():
        values = {m: res[m].get("action_fidelity") for m in methods}
        scored = [v for v in values.values() if v is not None]
        best = min(scored) if scored else None
        cells = ["n/a" if v is None else (f"**{v:.3f}**" if v == best else f"{v:.3f}") for v in values.values()]
        n = max(r.get("steps", 0) for r in res.values())
        rows.append(f"| {label} | {n} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def markdown(results: dict, methods: list[str]) -> str:
    head = "| corruption | n | " + " | ".join(methods) + " |"
    rows = [head, "|" + "---|" * (len(methods) + 2)]
    for label, res in results.items():
        n = max(r.get("n", 0) for r in res.values())
        cells = []
        for m in methods:
            r = res[m]
            cells.append(f"{r['psnr']:.2f} / {r['ssim']:.3f}" if r.get("n") else "n/a")
        best = max((res[m]["psnr"], m) for m in methods if res[m].get("n"))[1]
        cells = [f"**{c}**" if m == best else c for c, m in zip(cells, methods, strict=True)]
        rows.append(f"| {label} | {n} | " + " | ".join(cells) + " |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="crt-eval-restore", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", action="append", required=True, help="a paired-set directory (repeatable)")
    ap.add_argument("--model", action="append", default=[], help="NAME=FILE.onnx (repeatable)")
    ap.add_argument("--baselines", default="identity,median,median5,nlm,telea")
    ap.add_argument("--limit", type=int, default=None, help="frames per corruption (evenly spaced)")
    ap.add_argument("--seed", type=int, default=0, help="the split seed (crt-train's --seed)")
    ap.add_argument("--split", choices=["val", "train", "all"], default="val",
                    help="which side of the seeded split to score; all: every frame (an independent test set)")
    ap.add_argument("--policy", help="also score action fidelity: a LeRobot policy's path (see crt_models.fidelity)")
    ap.add_argument("--camera-map", action="append", default=[], metavar="FEATURE=CAMERA",
                    help="with --policy: which camera feeds which image feature")
    ap.add_argument("--clean-row", action="store_true", help="also apply every method to the clean frames")
    ap.add_argument("--task", action="append", default=[],
                    help="score only this task's frames (repeatable; e.g. the tasks a policy knows)")
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args(argv)
    methods = {b: BASELINES[b] for b in args.baselines.split(",") if b}
    for spec in args.model:
        name, _, path = spec.partition("=")
        methods[name] = OnnxRestorer(path)
    probe = None
    if args.policy:
        from .fidelity import PolicyProbe

        camera_map = dict(item.split("=", 1) for item in args.camera_map)
        probe = PolicyProbe(args.policy, camera_map=camera_map or None)
    try:
        results = evaluate(args.data, methods, limit=args.limit, seed=args.seed, split=args.split, probe=probe,
                           clean_row=args.clean_row, tasks=args.task or None)
    except (FileNotFoundError, ValueError) as err:
        print(f"crt-eval-restore: {err}", file=sys.stderr)
        return 2
    print("PSNR (dB) / SSIM per corruption, held-out frames; best PSNR in bold\n")
    print(markdown(results, list(methods)))
    if probe is not None:
        print(f"\nAction fidelity of {args.policy}: mean |Δa| / mean |a| against the clean frame; lower is better\n")
        print(fidelity_markdown(results, list(methods)))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"argv": sys.argv[1:] if argv is None else argv, "results": results},
                                              indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
