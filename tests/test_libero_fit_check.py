"""scripts/libero-fit-check.py: the shipped LIBERO policy in process on its own training scenes,
one JSON line per episode, the step cap kept, the frames saved where asked."""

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
         "--every", "2"],
        capture_output=True, text=True, timeout=300,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    (line,) = [json.loads(row) for row in result.stdout.splitlines() if row.startswith("{")]
    # Episode 2 of training seed 1 starts from training init state 2 (crt_bridge.sim.seeds.libero_scene).
    assert line["scene"] == [1, 2] and line["episode"] == 2
    assert line["steps"] == 4 and line["success"] is False
    assert sorted(p.name for p in tmp_path.glob("*.png")) == ["libero_10-5-s1-e2-000.png", "libero_10-5-s1-e2-002.png"]
