"""Paired (corrupted, clean) frame sets: reading, the 80/20 split, crops.

A paired set is a directory. Two layouts are read:

1. With a manifest, one JSON object per pair, paths relative to ROOT: `ROOT/pairs.jsonl` (what
   `crt-dataset pair` of the sim-bridge writes: one corruption spec per set), `ROOT/manifest.jsonl`
   (`crt-make-pairs`, `crt-corrupt` directory mode) or `ROOT/manifest.json`:
       {"clean": "clean/ep0000/000012.png", "corrupted": "gaussian-noise_0.2/ep0000/000012.png",
        "corruption": "gaussian-noise:0.2", "episode": 0, "step": 12, "task": "reach-v3"}
   Key aliases accepted: clean|clean_path|target, corrupted|corrupted_path|input|path,
   corruption|spec. `ROOT/manifest.json` holding a list of those objects (or {"pairs": [...]}) too.
2. Without one: `ROOT/clean/**.png` and `ROOT/<corruption>/**.png` with the same relative paths;
   the corruption label is the folder name.

The split is by episode (all frames of an episode on one side, so neighbouring frames of the same
trajectory never straddle it), 80/20, seeded; with fewer than 5 episodes it falls back to frames.
"""

from __future__ import annotations

import hashlib
import json
import random
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from torch.utils.data import Dataset

_CLEAN_KEYS = ("clean", "clean_path", "target")
_CORRUPTED_KEYS = ("corrupted", "corrupted_path", "input", "path")
_SPEC_KEYS = ("corruption", "spec")


@dataclass(frozen=True)
class Pair:
    clean: Path
    corrupted: Path
    corruption: str
    group: str  # split unit: the episode (or the clean frame's folder)


def _first(obj: dict, keys: Sequence[str], what: str, where: Path):
    for k in keys:
        if k in obj and obj[k] not in (None, ""):
            return obj[k]
    raise ValueError(f"{where}: a manifest entry has no {what} (looked for {', '.join(keys)}): {obj}")


def _read_manifest(root: Path) -> list[dict] | None:
    for name in ("pairs.jsonl", "manifest.jsonl"):
        jl = root / name
        if jl.exists():
            return [json.loads(line) for line in jl.read_text().splitlines() if line.strip()]
    js = root / "manifest.json"
    if js.exists():
        data = json.loads(js.read_text())
        if isinstance(data, dict):
            data = data.get("pairs") or data.get("frames") or data.get("items") or []
        return list(data)
    return None


def read_pairs(root: str | Path) -> list[Pair]:
    """Every pair of one paired-set directory."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"paired set {root} does not exist")
    entries = _read_manifest(root)
    pairs: list[Pair] = []
    if entries is not None:
        for e in entries:
            if "corruption" not in e and "spec" not in e and e.get("kind") == "clean":
                continue
            clean = root / _first(e, _CLEAN_KEYS, "clean path", root)
            corrupted = root / _first(e, _CORRUPTED_KEYS, "corrupted path", root)
            spec = str(_first(e, _SPEC_KEYS, "corruption", root))
            # An episode is one group in every set: the sets of one benchmark share their clean
            # frames, so a split per set would let a validation episode's clean frames be
            # training targets through another set.
            episode = e.get("episode")
            group = (
                f"{e.get('task', '')}/{episode}" if episode is not None else f"{root}:{clean.parent.relative_to(root)}"
            )
            pairs.append(Pair(clean, corrupted, spec, group))
    else:
        clean_dir = root / "clean"
        if not clean_dir.is_dir():
            raise FileNotFoundError(f"{root}: no pairs.jsonl, manifest.jsonl, manifest.json or clean/ folder")
        cleans = sorted(clean_dir.rglob("*.png"))
        for sub in sorted(p for p in root.iterdir() if p.is_dir() and p.name != "clean"):
            for c in cleans:
                rel = c.relative_to(clean_dir)
                if (sub / rel).exists():
                    pairs.append(Pair(c, sub / rel, sub.name, f"{root}:{rel.parent}"))
    if not pairs:
        raise ValueError(f"{root}: no (corrupted, clean) pairs found")
    return pairs


def clean_frame_key(pair: Pair) -> str:
    """One clean frame, whichever paired set names it: the sets of a benchmark hold the same clean
    frames (through ../ or each in its own copy), so a frame is the tail of its path,
    `<benchmark>/<task>/ep<k>/<camera>/<step>.png`."""
    return "/".join(pair.clean.parts[-5:])


def split_pairs(pairs: list[Pair], val_fraction: float = 0.2, seed: int = 0) -> tuple[list[Pair], list[Pair]]:
    """The seeded 80/20 split, by episode where there are enough episodes."""
    groups = sorted({p.group for p in pairs})
    rng = random.Random(seed)
    if len(groups) >= 5:
        rng.shuffle(groups)
        n_val = max(1, round(len(groups) * val_fraction))
        val_groups = set(groups[:n_val])
        train = [p for p in pairs if p.group not in val_groups]
        val = [p for p in pairs if p.group in val_groups]
    else:
        # Split clean frames (not pairs), so a frame's corrupted copies stay on one side.
        frames = sorted({str(p.clean) for p in pairs})
        rng.shuffle(frames)
        n_val = max(1, round(len(frames) * val_fraction))
        val_frames = set(frames[:n_val])
        train = [p for p in pairs if str(p.clean) not in val_frames]
        val = [p for p in pairs if str(p.clean) in val_frames]
    return train, val


def load_rgb(path: Path) -> np.ndarray:
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"), dtype=np.uint8)


def to_tensor(a: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.array(a, copy=True)).permute(2, 0, 1).float().div_(255.0)


def _stable_int(*parts) -> int:
    return int.from_bytes(hashlib.blake2b(repr(parts).encode(), digest_size=8).digest(), "little")


class PairedCrops(Dataset):
    """(corrupted, clean, corruption index) with the same random crop on both images.

    Crops are drawn from (seed, epoch, index), not from a global RNG, so an interrupted epoch
    resumes with the very same crops. `crop=None` returns the whole frame, cut to a multiple of
    `multiple`. A small LRU-free cache keeps decoded frames when `cache` is set.
    """

    def __init__(
        self,
        pairs: list[Pair],
        labels: list[str],
        crop: int | None,
        multiple: int = 1,
        seed: int = 0,
        cache: bool = False,
    ):
        self.pairs = pairs
        self.labels = labels
        self.index = {name: i for i, name in enumerate(labels)}
        self.crop = crop
        self.multiple = multiple
        self.seed = seed
        self.epoch = 0
        self._cache: dict[Path, np.ndarray] | None = {} if cache else None

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.pairs)

    def _load(self, path: Path) -> np.ndarray:
        if self._cache is None:
            return load_rgb(path)
        if path not in self._cache:
            self._cache[path] = load_rgb(path)
        return self._cache[path]

    def __getitem__(self, i: int):
        p = self.pairs[i]
        clean, corrupted = self._load(p.clean), self._load(p.corrupted)
        if clean.shape != corrupted.shape:
            raise ValueError(f"{p.corrupted}: shape {corrupted.shape} differs from its clean frame {clean.shape}")
        h, w = clean.shape[:2]
        if self.crop is not None:
            c = min(self.crop, h, w)
            r = _stable_int(self.seed, self.epoch, i)
            top, left = r % (h - c + 1), (r >> 20) % (w - c + 1)
            clean = clean[top : top + c, left : left + c]
            corrupted = corrupted[top : top + c, left : left + c]
        else:
            hh, ww = h - h % self.multiple, w - w % self.multiple
            clean, corrupted = clean[:hh, :ww], corrupted[:hh, :ww]
        return to_tensor(corrupted), to_tensor(clean), self.index[p.corruption]


def corruption_labels(pairs: list[Pair]) -> list[str]:
    return sorted({p.corruption for p in pairs})
