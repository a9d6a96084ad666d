"""The corruption detector: shapes at any size, learning on a tiny set, and the ONNX contract
crt-node's --gate detect checks."""

from __future__ import annotations

import json
from argparse import Namespace
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch
from PIL import Image

from crt_models.detector import CorruptionDetector
from crt_models.train_detector import export, train


def test_any_multiple_of_4_gives_one_score_and_k_kind_logits():
    model = CorruptionDetector(kinds=5, width=8).eval()
    for h, w in [(64, 64), (120, 92)]:
        score, kinds = model(torch.rand(3, 3, h, w))
        assert score.shape == (3,) and kinds.shape == (3, 5)


def write_tiny_set(root: Path, episodes: int = 6, frames: int = 4, side: int = 64) -> None:
    """Smooth random clean frames; the corrupted copy has a black centred square."""
    rng = np.random.default_rng(0)
    lines = []
    for episode in range(episodes):
        for step in range(frames):
            base = rng.random((4, 4, 3))
            clean = (np.kron(base, np.ones((side // 4, side // 4, 1))) * 255).astype(np.uint8)
            corrupted = clean.copy()
            corrupted[side // 4 : 3 * side // 4, side // 4 : 3 * side // 4] = 0
            for kind, image in (("clean", clean), ("corrupted", corrupted)):
                path = root / kind / "tiny" / "task" / f"ep{episode}" / "cam" / f"{step}.png"
                path.parent.mkdir(parents=True, exist_ok=True)
                Image.fromarray(image).save(path)
            lines.append(
                {
                    "clean": f"clean/tiny/task/ep{episode}/cam/{step}.png",
                    "corrupted": f"corrupted/tiny/task/ep{episode}/cam/{step}.png",
                    "spec": "centered-square",
                    "episode": episode,
                    "step": step,
                    "task": "tiny",
                    "camera": "cam",
                }
            )
    (root / "pairs.jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("pairs")
    write_tiny_set(root)
    out = tmp_path_factory.mktemp("run")
    train(
        Namespace(
            data=[str(root)],
            out=str(out),
            epochs=6,
            batch_size=8,
            lr=3e-3,
            width=8,
            seed=0,
            scales=[56, 64],
            scales_val=[64],
        )
    )
    return out


def test_training_separates_clean_from_corrupted(trained):
    log = [json.loads(line) for line in (trained / "train.log").read_text().splitlines()]
    assert log[-1]["loss"] < log[0]["loss"]
    assert log[-1]["detect:centered-square@64"] == 1.0
    assert log[-1]["false_positive_rate@64"] == 0.0


def test_the_export_meets_crt_nodes_detector_contract(trained, tmp_path):
    onnx_path = tmp_path / "detector.onnx"
    assert export(Namespace(checkpoint=str(trained / "detector.safetensors"), out=str(onnx_path))) == 0
    session = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    assert [i.name for i in session.get_inputs()] == ["image"]
    assert [o.name for o in session.get_outputs()] == ["score", "kind_logits"]
    meta = session.get_modelmeta().custom_metadata_map
    assert meta["crt.detector.kinds"] == "centered-square"
    assert meta["crt.hw_multiple_of"] == "4"
    score, kinds = session.run(None, {"image": np.random.default_rng(1).random((2, 3, 64, 96), dtype=np.float32)})
    assert score.shape == (2,) and kinds.shape == (2, 1)
    assert ((score >= 0) & (score <= 1)).all()
