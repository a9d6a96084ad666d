"""scripts/libero-fit-check.py: the shipped LIBERO policy in process on its own training scenes,
one JSON line per episode, the step cap kept, the frames saved and the trace written where asked."""

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CHECKPOINT = REPO / "sim-bridge" / "checkpoints" / "libero10-3task-chunk10-s2"


def test_fit_check_runs_the_policy_on_a_training_scene_to_the_cap(tmp_path):
    result = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "libero-fit-check.py"), str(CHECKPOINT), "--task", "libero_10/5",
         "--seed", "1", "--first", "2", "--episodes", "1", "--max-steps", "4", "--frames", str(tmp_path),
         "--every", "2", "--trace", str(tmp_path / "trace.jsonl")],
        capture_output=True, text=True, timeout=300,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    (line,) = [json.loads(row) for row in result.stdout.splitlines() if row.startswith("{")]
    # Episode 2 of training seed 1 starts from training init state 2 (crt_bridge.sim.seeds.libero_scene).
    assert line["scene"] == [1, 2] and line["episode"] == 2
    assert line["steps"] == 4 and line["success"] is False
    assert sorted(p.name for p in tmp_path.glob("*.png")) == ["libero_10-5-s1-e2-000.png", "libero_10-5-s1-e2-002.png"]
    # The trace: every 2 steps and at the end, the hand, the book against the caddy's compartment,
    # and the action played last (none before the first).
    trace = [json.loads(row) for row in (tmp_path / "trace.jsonl").read_text().splitlines()]
    assert [row["step"] for row in trace] == [0, 2, 4] and {row["episode"] for row in trace} == {2}
    assert trace[0]["action"] is None and all(len(row["action"]) == 7 for row in trace[1:])
    (book,) = trace[-1]["objects"].items()
    assert book[0] == "black_book_1" and book[1]["target"] == "desk_caddy_1_back_contain_region"
    (lo, hi), (target_lo, target_hi) = book[1]["box"], book[1]["target_box"]
    assert all(a < b for a, b in zip(lo, hi, strict=True))
    assert all(a < b for a, b in zip(target_lo, target_hi, strict=True))
    assert len(trace[-1]["eef"]) == 3 and trace[-1]["opening"] > 0


def test_dev_runs_the_dev_init_states_of_a_dev_seed_only():
    script = [sys.executable, str(REPO / "scripts" / "libero-fit-check.py"), str(CHECKPOINT), "--task", "libero_10/7",
              "--dev", "--episodes", "1", "--max-steps", "2"]
    result = subprocess.run([*script, "--seed", "500", "--first", "1"], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    (line,) = [json.loads(row) for row in result.stdout.splitlines() if row.startswith("{")]
    assert line["scene"] == [500, 31] and line["steps"] == 2  # dev init states are 30-34
    refused = subprocess.run([*script, "--seed", "0"], capture_output=True, text=True, timeout=300)
    assert refused.returncode == 2 and "--seed must be a dev seed (500-999), not 0" in refused.stderr


def test_the_trace_names_only_the_placed_objects_of_goals_with_other_predicates():
    """Task 2's goal turns a stove on ((turnon X), one argument) and puts a moka pot on it: the
    trace holds the pot against the cook region and nothing for the knob."""
    import importlib.util

    import numpy as np

    from crt_bridge.sim.libero_scene import PROPRIO_LEN, layout_for

    spec = importlib.util.spec_from_file_location("fit_check", REPO / "scripts" / "libero-fit-check.py")
    fit_check = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fit_check)
    layout = layout_for("libero_10/2")
    line = fit_check.trace_line(layout, np.zeros(PROPRIO_LEN + layout.length), episode=0, step=0, action=None)
    assert list(line["objects"]) == ["moka_pot_1"]
    assert line["objects"]["moka_pot_1"]["target"] == "flat_stove_1_cook_region"
