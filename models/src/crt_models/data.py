"""Paired (corrupted, clean) frame sets: the one reader, the one split rule, and crops.

A paired set is what ``crt-corrupt --pairs CLEAN_SET OUT`` writes (the one writer; its format is
defined in ``services/corruption/src/bin/crt-corrupt/pairs.rs``)::

    OUT/meta.json          {"format": "crt-pairs/1", "clean_set", "spec", "seed", "pairs", "writer", ...}
    OUT/pairs.jsonl        one line per pair, in bus order:
                           {"task", "episode", "step", "camera", "clean", "corrupted", "spec", "seed"}
    OUT/clean/<path>       the clean frame (a hard link into the clean set where possible)
    OUT/corrupted/<path>   its corrupted copy

Paths in ``pairs.jsonl`` are relative to OUT. A line may carry more keys (``width``, ``height``);
it must carry these. One set holds one spec; training reads several sets at once.

The split is by episode, across all the sets read together: the sets of one benchmark share their
clean frames, so a split per set would let a validation episode's clean frames be training targets
through another set. All frames of an episode land on one side, so neighbouring frames of the same
trajectory never straddle it; 80/20, seeded. With fewer than 5 episodes it falls back to clean
frames (a frame's corrupted copies stay on one side).
"""

from __future__ import annotations

import hashlib
import json
import random
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from torch.utils.data import Dataset

PAIRS = "pairs.jsonl"
REQUIRED_KEYS = ("task", "episode", "step", "camera", "clean", "corrupted", "spec")


@dataclass(frozen=True)
class Pair:
    clean: Path
    corrupted: Path
    corruption: str
    task: str
    episode: int
    step: int
    camera: str
    # The paired set it was read from.
    root: Path | None = None

    @property
    def group(self) -> str:
        """The split unit: the episode (ids are unique across the tasks of a set)."""
        return f"{self.task}/{self.episode}"


def read_pairs(root: str | Path) -> list[Pair]:
    """Every pair of one paired-set directory, in file order."""
    root = Path(root)
    manifest = root / PAIRS
    if not manifest.is_file():
        raise FileNotFoundError(f"{root} is not a paired set: {PAIRS} is missing "
                                "(make one with crt-corrupt --pairs CLEAN_SET OUT, or crt-dataset pair)")
    pairs = []
    for number, line in enumerate(manifest.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            entry = json.loads(line)
            missing = [key for key in REQUIRED_KEYS if key not in entry]
            if missing:
                raise ValueError(f"missing {', '.join(missing)}")
            pairs.append(Pair(root / entry["clean"], root / entry["corrupted"], str(entry["spec"]), str(entry["task"]),
                              int(entry["episode"]), int(entry["step"]), str(entry["camera"]), root))
        except (ValueError, TypeError) as err:  # json.JSONDecodeError is a ValueError
            raise ValueError(f"{manifest}:{number}: not a pair line ({err})") from err
    if not pairs:
        raise ValueError(f"{manifest}: no pairs")
    return pairs


def clean_frame_key(pair: Pair) -> str:
    """One clean frame, whichever paired set names it: the sets of a benchmark each hold their own
    link to the same clean frame, so a frame is (task, episode, camera, step)."""
    return f"{pair.task}/{pair.episode}/{pair.camera}/{pair.step}"


def split_pairs(pairs: list[Pair], val_fraction: float = 0.2, seed: int = 0) -> tuple[list[Pair], list[Pair]]:
    """The seeded split, by episode where there are enough episodes (see the module's doc)."""
    groups = sorted({p.group for p in pairs})
    rng = random.Random(seed)
    if len(groups) >= 5:
        rng.shuffle(groups)
        n_val = max(1, round(len(groups) * val_fraction))
        val_groups = set(groups[:n_val])
        train = [p for p in pairs if p.group not in val_groups]
        val = [p for p in pairs if p.group in val_groups]
    else:
        frames = sorted({clean_frame_key(p) for p in pairs})
        rng.shuffle(frames)
        n_val = max(1, round(len(frames) * val_fraction))
        val_frames = set(frames[:n_val])
        train = [p for p in pairs if clean_frame_key(p) not in val_frames]
        val = [p for p in pairs if clean_frame_key(p) in val_frames]
    return train, val


def read_split(roots: list[str | Path], val_fraction: float = 0.2, seed: int = 0) -> tuple[list[Pair], list[Pair]]:
    """Every pair of every set in ``roots``, split together (one episode, one side, in every set)."""
    return split_pairs([pair for root in roots for pair in read_pairs(root)], val_fraction, seed)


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
