"""Reading ``scripts/libero-fit-check.py --trace`` files: one JSON line every few steps with the
hand (``eef``), the fingers' ``opening``, each goal object's box against its target's, and the
action played last. The diagnostics' summaries (``results/*-fit/``) read them through this."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path


def episodes(path: Path) -> list[list[dict]]:
    """The trace's rows, grouped by episode, the episodes in order."""
    grouped: dict[int, list[dict]] = defaultdict(list)
    for line in Path(path).read_text().splitlines():
        row = json.loads(line)
        grouped[row["episode"]].append(row)
    return [rows for _, rows in sorted(grouped.items())]


def still_since(rows: list[dict], tol: float = 0.02) -> int:
    """The first traced step from which the hand stays within ``tol`` m (per axis) of where the
    episode ends."""
    end = rows[-1]["eef"]
    since = rows[-1]["step"]
    for row in reversed(rows):
        if max(abs(a - b) for a, b in zip(row["eef"], end, strict=True)) > tol:
            break
        since = row["step"]
    return since
