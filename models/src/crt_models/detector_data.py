"""The corruption detector's samples: which image, which label, and where it came from.

Two sources:

- ``--data ROOT...``: paired sets, every corrupted copy a positive, split 80/20 by episode across
  the sets (crt_models.data's one split rule). The recipe of the first shipped detectors.
- ``--sets OUT/sets.json``: the sets ``crt-dataset gate-sets`` made from a split file
  (``models/gate/*.toml``), already split by task and render style. Labels come from the file:
  ``restore`` (the paper's five, the positives) or ``pass`` (a corruption the gate is to leave
  alone, labelled clean). Every clean frame is a negative once, however many sets link it.

Images are cached as uint8 (a quarter of float32's memory): the gate's training set is tens of
thousands of frames.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch

from crt_models.data import clean_frame_key, load_rgb, read_pairs, read_split
from crt_models.detector import MULTIPLE

CLEAN = "clean"


@dataclass(frozen=True)
class Sample:
    path: Path
    # 1.0: a corruption the CRT restores; 0.0: clean, or a corruption the gate passes through.
    target: float
    # Index into the kinds the kind head names; -1 where there is no kind to learn.
    kind: int
    # "clean", or the corruption spec of the paired set.
    spec: str
    task: str = ""
    style: str = ""
    # The split's loop style (reported apart from the held-out styles).
    loop_style: bool = False


def kind_of(spec: str) -> str:
    """The corruption's name without its parameter: ``gaussian-noise:0.2`` -> ``gaussian-noise``."""
    return spec.split(":")[0].split("@")[0]


def from_paired_sets(roots: list[str], seed: int) -> tuple[list[Sample], list[Sample], list[str]]:
    """(train, validation, kinds) from paired sets split by episode; kinds are the specs."""
    train, val = read_split(roots, 0.2, seed)
    kinds = sorted({p.corruption for p in train + val})

    def expand(subset) -> list[Sample]:
        # Each paired set carries its own copy of the clean frames: count every frame once.
        cleans: dict[str, Sample] = {}
        for p in subset:
            cleans.setdefault(clean_frame_key(p), Sample(p.clean, 0.0, -1, CLEAN, p.task))
        negatives = [cleans[key] for key in sorted(cleans)]
        return negatives + [Sample(p.corrupted, 1.0, kinds.index(p.corruption), p.corruption, p.task) for p in subset]

    return expand(train), expand(val), kinds


def read_set_rows(sets: Path) -> list[dict]:
    return [json.loads(line) for line in Path(sets).read_text().splitlines() if line.strip()]


def from_gate_sets(sets: Path, split: str, kinds: list[str] | None = None) -> tuple[list[Sample], list[str]]:
    """The samples of one split of a ``sets.json``, and the kinds (the restore sets' corruption
    names, sorted; pass ``kinds`` to use the training split's)."""
    rows = [row for row in read_set_rows(sets) if row["split"] == split]
    if not rows:
        raise ValueError(f"{sets}: no paired sets of split {split!r}")
    if kinds is None:
        kinds = sorted({kind_of(row["spec"]) for row in rows if row["label"] == "restore"})
    base = Path(sets).parent
    cleans: dict[tuple[str, str], Sample] = {}
    corrupted: list[Sample] = []
    for row in rows:
        restore = row["label"] == "restore"
        for p in read_pairs(base / row["path"]):
            # Clean sets of different styles reuse (task, episode, step) ids: key by the clean set.
            key = (row["clean"], clean_frame_key(p))
            cleans.setdefault(key, Sample(p.clean, 0.0, -1, CLEAN, p.task, row["style"], row["loop_style"]))
            kind = kinds.index(kind_of(row["spec"])) if restore and kind_of(row["spec"]) in kinds else -1
            corrupted.append(Sample(p.corrupted, 1.0 if restore else 0.0, kind, row["spec"], p.task, row["style"],
                                    row["loop_style"]))
    return [cleans[key] for key in sorted(cleans)] + corrupted, kinds


def split_tasks_and_styles(sets: Path, split: str) -> tuple[set[str], set[str]]:
    rows = [row for row in read_set_rows(sets) if row["split"] == split]
    return {task for row in rows for task in row["tasks"]}, {row["style"] for row in rows if not row["loop_style"]}


def check_held_out(sets: Path) -> None:
    """Refuses a sets.json whose training split shares a task or a render style with its test
    split, or a task with its dev split (the split file's rule, checked again on the data)."""
    train_tasks, train_styles = split_tasks_and_styles(sets, "train")
    for held in ("dev", "test"):
        tasks, styles = split_tasks_and_styles(sets, held)
        if train_tasks & tasks or train_styles & styles:
            raise ValueError(f"{sets}: split {held} shares tasks {sorted(train_tasks & tasks)} or render styles "
                             f"{sorted(train_styles & styles)} with train")


def load_image(path: Path) -> torch.Tensor:
    """uint8 [3, H, W], cropped to a multiple of the detector's stem."""
    image = load_rgb(path)
    h, w = image.shape[:2]
    return torch.from_numpy(image[: h - h % MULTIPLE, : w - w % MULTIPLE].copy()).permute(2, 0, 1).contiguous()


def as_float(images: torch.Tensor) -> torch.Tensor:
    return images.float().div_(255.0)
