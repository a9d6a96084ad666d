"""Faults on the wire, briefly: ``bench/wire_faults.py`` for 21 s with its default impairment
(50 ms ± 50 ms of delay and 5 % loss each way on every node's link to the router), on the test
fixtures (the tiny CRT, a random pixel policy, 64² frames, the debug nodes). No process crashes,
every stage's counts add up exactly, the steps only ever grow at every stage, and the impairment
did something: packets dropped on every link, each way, and the camera -> corrupt-node hop (it
crosses two delayed links) over 40 ms in the median.

Needs root (network namespaces, veths, nftables or netem); skipped, with the reason, where the
machine cannot build the wire (found by trying). About 50 s.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))
import netfaults  # noqa: E402

TINY_CRT = REPO / "services" / "crt-node" / "tests" / "fixtures" / "crt-tiny.onnx"
SIZE = 64


@pytest.fixture(scope="module")
def wire_method() -> str:
    method = netfaults.resolve("auto")
    why = netfaults.problem(method)
    if why is not None:
        pytest.skip(f"cannot build a wire of network namespaces here: {why}")
    return method


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    from crt_bridge.vla.pixel_policy import random_checkpoint

    out = tmp_path_factory.mktemp("policy")
    random_checkpoint(out, size=SIZE, seed=3)
    return out


def test_the_graph_keeps_counting_exactly_through_delay_jitter_and_loss(wire_method, policy, rust_bin, tmp_path):
    out = tmp_path / "wire-faults.md"
    run = subprocess.run(
        [sys.executable, str(REPO / "bench" / "wire_faults.py"), "--minutes", "0.35", "--warmup-min", "0",
         "--sample-s", "2", "--size", str(SIZE), "--model", str(TINY_CRT), "--policy.path", str(policy),
         "--bin-dir", str(Path(rust_bin("crt-node")).parent), "--setup-patience-s", "120", "--out", str(out)],
        capture_output=True, text=True, timeout=400,
    )
    assert out.with_suffix(".json").exists(), run.stderr[-3000:]
    result = json.loads(out.with_suffix(".json").read_text())
    assert "stopped_early" not in result, f"{result['stopped_early']}; {run.stderr[-2000:]}"
    assert result["crashes"] == []
    assert result["impairment"]["method"] == wire_method

    accounting = result["accounting"]
    assert accounting["published"] > 300  # 21 s at 30 Hz, less the ticks a loaded machine misses
    for stage in accounting["stages"]:
        assert stage["unaccounted"] == 0, stage
        assert all(stage["identities"].values()), stage
    for tap in accounting["taps"]:
        assert tap["unaccounted"] == 0, tap
    assert all(accounting["ledger_checks"].values()), accounting["ledger_checks"]
    ledger = accounting["ledger"]
    assert ledger["acted on restored frames"] + ledger["acted on corrupted frames (fallback)"] > 0
    for stream, order in accounting["order"].items():
        assert order["older_after_newer"] == 0 and order["repeats"] == 0, (stream, order)

    # The impairment did something: packets dropped on every link each way, and the first hop
    # (two impaired links: the camera's up, corrupt-node's down) slower than 40 ms in the median.
    for node, link in result["links"].items():
        for direction, counts in link.items():
            assert counts["dropped"] > 0, (node, direction, counts)
    assert result["latency_ms"]["camera -> corrupt-node (wire)"]["p50"] > 40
    if wire_method == "nft-relay":
        for node, relay in result["relays"].items():
            assert relay["up"]["given_ms"]["p50"] > 40, (node, relay["up"]["given_ms"])
    # (Memory is the 10-minute bench's to judge: 21 s cannot tell a leak from a warm-up.)
    assert all(met for bar, met in result["verdict"].items() if not bar.startswith("memory")), result["verdict"]
