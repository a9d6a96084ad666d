"""``crt_bridge.vla.fit_trace``: a fit check's trace read back by episode, and since when the hand
has stood still."""

from __future__ import annotations

import json

from crt_bridge.vla import fit_trace


def row(episode: int, step: int, x: float) -> dict:
    return {"episode": episode, "step": step, "eef": [x, 0.0, 0.5], "opening": 0.06, "objects": {}, "action": None}


def test_rows_come_back_grouped_by_episode_in_order(tmp_path):
    rows = [row(1, 0, 0.0), row(0, 0, 0.0), row(1, 10, 0.1), row(0, 10, 0.2)]
    path = tmp_path / "trace.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    grouped = fit_trace.episodes(path)
    assert [[(r["episode"], r["step"]) for r in rows] for rows in grouped] == [[(0, 0), (0, 10)], [(1, 0), (1, 10)]]


def test_still_since_is_the_first_step_of_the_last_run_within_tolerance():
    rows = [row(0, 0, 0.0), row(0, 10, 0.10), row(0, 20, 0.30), row(0, 30, 0.31), row(0, 40, 0.30)]
    assert fit_trace.still_since(rows) == 20
    assert fit_trace.still_since(rows, tol=0.001) == 40  # only the last row is where it ends
    assert fit_trace.still_since([row(0, 0, 0.0), row(0, 10, 0.0)]) == 0
