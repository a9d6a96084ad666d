#!/usr/bin/env python
"""The clean test's cell per task, and paired by scene against both LIBERO tables' clean cells
(``crt_bridge.eval.stats``: Wilson 95 % intervals, exact McNemar). Prints ``summary.txt``.

    .venv/bin/python results/libero3-chunk10-s2lag-te-clean-test/summary.py
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

from crt_bridge.eval.stats import paired, wilson

HERE = Path(__file__).parent
BEFORE = {"s2 test clean": HERE.parent / "libero3-chunk10-s2-test" / "episodes.jsonl",
          "first table clean": HERE.parent / "libero3-chunk10-test" / "episodes.jsonl"}


def clean(path: Path) -> dict:
    """The clean cell's episodes by (task, scene hash)."""
    rows = map(json.loads, path.read_text().splitlines())
    return {(r["task"], r["scene_hash"]): r for r in rows if r["condition"] == "clean"}


def successes(cell: dict, task: str | None = None) -> dict:
    return {key: r["success"] for key, r in cell.items() if task in (None, key[0])}


new = clean(HERE / "episodes.jsonl")
k, n = sum(r["success"] for r in new.values()), len(new)
lo, hi = wilson(k, n)
print(f"all {k}/{n} = {100 * k / n:.1f} % ({100 * lo:.1f}-{100 * hi:.1f})")
by_task = defaultdict(list)
for (task, _), r in new.items():
    by_task[task].append(r)
for task, rows in sorted(by_task.items()):
    kk = sum(r["success"] for r in rows)
    lo, hi = wilson(kk, len(rows))
    print(f"{task}: {kk}/{len(rows)} = {100 * kk / len(rows):.0f} % ({100 * lo:.0f}-{100 * hi:.0f}); "
          f"goals {sum(r['goals_met'] for r in rows)}/{sum(r['goals'] for r in rows)}; "
          f"steps p50 {sorted(r['steps'] for r in rows)[len(rows) // 2]}")
print("hosts", {r.get("host") for r in new.values()}, "timeouts", sum(r.get("timeouts", 0) for r in new.values()))
for name, path in BEFORE.items():
    old = clean(path)
    both = paired(successes(old), successes(new))
    per_task = {}
    for task in sorted(by_task):
        one = paired(successes(old, task), successes(new, task))
        per_task[task] = (one.gained, one.lost)
    print(f"vs {name}: {both.n} paired, old {sum(old[key]['success'] for key in new.keys() & old.keys())}, "
          f"won {both.gained} lost {both.lost} p {both.p:.4f}; per task {per_task}")
