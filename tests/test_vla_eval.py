"""crt-eval end to end on a loopback bus: the sim bridge, corrupt-node, crt-node and crt-vla, every
condition of Table I for one short episode; the results, the table, and the hops the VLA saw."""

import json
import subprocess
import sys
from pathlib import Path

from crt_bridge.eval.table import paper_conditions
from crt_bridge.sim.bridge import WARM_UP_EPISODE

FIXTURE = Path(__file__).resolve().parents[1] / "services" / "crt-node" / "tests" / "fixtures" / "crt-tiny.onnx"
UPSTREAM = {"robot/cam/raw": ["sim-bridge"], "robot/cam/corrupted": ["sim-bridge", "corrupt-node"],
            "robot/cam/restored": ["sim-bridge", "corrupt-node", "crt-node"]}


def test_crt_eval_runs_every_condition_over_the_bus(tmp_path, port, rust_bin):
    from crt_bridge.vla.pixel_policy import random_checkpoint

    policy = tmp_path / "policy"
    random_checkpoint(policy, size=120, seed=0)
    out = tmp_path / "eval"
    bin_dir = str(Path(rust_bin("corrupt-node")).parent)
    rust_bin("crt-node")
    result = subprocess.run(
        [sys.executable, "-m", "crt_bridge.eval.cli", "--task", "reach-v3", "--episodes", "1", "--max-steps", "3",
         "--size", "120", "--policy.path", str(policy), "--model", str(FIXTURE), "--out", str(out),
         "--zenoh-port", str(port), "--bin-dir", bin_dir, "--vla-record", "--no-progress"],
        capture_output=True, text=True, timeout=420,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    results = json.loads((out / "results.json").read_text())
    names = [c["name"] for c in results["conditions"]]
    assert names == [c.name for c in paper_conditions()]
    # crt-vla's restorer losses and returns, per episode and in all (crt-node never died here).
    assert {"restorer_losses", "restorer_returns", "unrestored_steps"} <= set(results)
    for condition in results["conditions"]:
        assert condition["episodes_run"] == 1 and condition["steps"] == 3
        assert condition["timeouts"] == 0, condition["name"]
        assert all(episode["restorer_losses"] >= 0 for episode in condition["episodes"])
        chain = ">".join(UPSTREAM[condition["input_key"]] + ["crt-vla"])
        assert condition["hop_chains"] == {chain: 3}, condition["name"]
    table = (out / "table.md").read_text()
    assert "| Meta-World | crt_pixel |" in table and "| Meta-World | crt_pixel + CRT |" in table
    assert (out / "table.png").stat().st_size > 0 and (out / "latency.md").exists()
    # What crt-vla itself received: every frame carries the hops of every node upstream of its key.
    # (Lines with an "event" are crt-vla's restorer losses and returns, not frames.)
    received = [frame for frame in map(json.loads, (out / "vla-frames.jsonl").read_text().splitlines())
                if "event" not in frame]
    # Before each condition a warm-up frame goes round the loop (so no episode loses its first one).
    warm_up = [frame for frame in received if frame["episode"] == WARM_UP_EPISODE]
    frames = [frame for frame in received if frame["episode"] != WARM_UP_EPISODE]
    assert len(frames) == 12 * 3 and len(warm_up) >= 12
    assert all(frame["hops"] == UPSTREAM[frame["key"]] for frame in warm_up)
    for frame in frames:
        assert frame["hops"] == UPSTREAM[frame["key"]]
    assert {frame["key"] for frame in frames} == set(UPSTREAM)
    assert "crt-eval: results in" in result.stdout


def test_the_shipped_models_are_the_default_for_each_benchmark():
    from crt_bridge.eval.cli import parser, shipped_models

    for benchmark, name in (("LIBERO-10", "libero"), ("Meta-World", "metaworld")):
        model, detector = shipped_models(parser().parse_args(["--task", "x"]), benchmark)
        assert model.name == f"{name}.onnx" and model.is_file()
        assert detector.name == f"detector-{name}.onnx" and detector.is_file()
    given = parser().parse_args(["--model", "mine.onnx", "--detector", "d.onnx"])
    assert shipped_models(given, "LIBERO-10") == (Path("mine.onnx"), Path("d.onnx"))


def test_the_detect_gate_defaults_to_the_detectors_calibrated_threshold():
    from crt_bridge.eval.cli import parser, shipped_models
    from crt_bridge.restore.restorer import DEFAULT_THRESHOLD, detect_threshold

    for benchmark in ("LIBERO-10", "Meta-World"):
        _, detector = shipped_models(parser().parse_args(["--task", "x"]), benchmark)
        assert 0.5 < detect_threshold(detector) < 1.0, benchmark  # the split-file detectors carry one
    assert detect_threshold(FIXTURE.parent / "detector-dark.onnx") == DEFAULT_THRESHOLD
