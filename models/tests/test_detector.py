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
from crt_models.train_detector import export, relight, train, zoom


def test_any_multiple_of_4_gives_one_score_and_k_kind_logits():
    model = CorruptionDetector(kinds=5, width=8).eval()
    for h, w in [(64, 64), (120, 92)]:
        score, kinds = model(torch.rand(3, 3, h, w))
        assert score.shape == (3,) and kinds.shape == (3, 5)


def test_relighting_scales_each_frame_within_its_gain_and_is_seeded():
    images = torch.full((64, 3, 8, 8), 0.5)
    images[:, :, :2] = 0.0  # a black band (a centred square, a dead line) stays black
    lit = relight(images, 0.4, torch.Generator().manual_seed(3))
    assert torch.equal(lit, relight(images, 0.4, torch.Generator().manual_seed(3)))
    assert torch.all(lit[:, :, :2] == 0.0)
    # Gain 1 +- 0.4 times tint 1 +- 0.1: 0.5 becomes at most 0.77 and at least 0.27.
    grey = lit[:, :, 2:]
    assert grey.min() >= 0.5 * 0.6 * 0.9 - 1e-6 and grey.max() <= 0.5 * 1.4 * 1.1 + 1e-6
    # Each frame its own exposure, and the whole range drawn, not one factor for the batch.
    means = grey.mean(dim=(1, 2, 3))
    assert means.max() - means.min() > 0.3
    # Highlights burn out rather than leave [0, 1].
    bright = relight(torch.full((64, 3, 4, 4), 0.9), 0.4, torch.Generator().manual_seed(3))
    assert bright.max() == 1.0 and bright.min() >= 0.0


def test_zoom_crops_a_window_and_stretches_it_back_seeded():
    ys, xs = torch.meshgrid(torch.linspace(0, 1, 32), torch.linspace(0, 1, 32), indexing="ij")
    images = torch.stack([xs, ys, xs * ys]).expand(16, 3, 32, 32).contiguous()
    zoomed = zoom(images, 0.25, torch.Generator().manual_seed(5))
    assert zoomed.shape == images.shape
    assert torch.equal(zoomed, zoom(images, 0.25, torch.Generator().manual_seed(5)))
    # A window of at least 75 % of the side: the x ramp spans at least 0.75 - a pixel of its range,
    # at most all of it, and most images are cropped (the ramp no longer spans 0..1).
    spans = zoomed[:, 0, 0, :].amax(dim=1) - zoomed[:, 0, 0, :].amin(dim=1)
    assert spans.min() >= 0.75 - 2 / 31 and spans.max() <= 1.0 + 1e-6
    assert (spans < 0.97).sum() >= 8
    assert torch.equal(zoom(images, 0.0, torch.Generator().manual_seed(5)), images)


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
            sets=None,
            hard_negative_repeat=0,
            hard_negative_score=0.3,
            cosine=False,
            flip=False,
            light_gain=0.0,
            zoom=0.0,
            corrupted_share=1.0,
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


# --- split-file data (crt-dataset gate-sets): labels, the held-out rule, calibration ---------------

def write_gate_sets(root: Path, test_task: str = "held") -> Path:
    """A sets.json like crt-dataset gate-sets writes: per split one clean set, paired with a
    restore corruption (a black square) and a pass-through one (a uniform brightening)."""
    rows = []
    rng = np.random.default_rng(1)
    for split, task, style, episodes in (("train", "seen", "fast-jitter", 6), ("dev", "other", "relit", 3),
                                         ("test", test_task, "relit", 3)):
        for spec, label in (("centered-square:0.3", "restore"), ("brightness@3", "pass")):
            folder = root / split / style / spec
            lines = []
            for episode in range(episodes):
                for step in range(3):
                    clean = (np.kron(rng.random((4, 4, 3)), np.ones((8, 8, 1))) * 200).astype(np.uint8)
                    corrupted = clean.copy()
                    if label == "restore":
                        corrupted[8:24, 8:24] = 0
                    else:
                        corrupted = np.minimum(corrupted.astype(int) + 40, 255).astype(np.uint8)
                    for kind, image in (("clean", clean), ("corrupted", corrupted)):
                        path = folder / kind / f"{episode}-{step}.png"
                        path.parent.mkdir(parents=True, exist_ok=True)
                        Image.fromarray(image).save(path)
                    name = f"{episode}-{step}.png"
                    lines.append({"clean": f"clean/{name}", "corrupted": f"corrupted/{name}", "spec": spec,
                                  "episode": episode, "step": step, "task": task, "camera": "cam"})
            (folder / "pairs.jsonl").write_text("".join(json.dumps(line) + "\n" for line in lines))
            rows.append({"split": split, "style": style, "tasks": [task], "spec": spec, "label": label,
                         "clean": f"{split}/{style}/clean", "path": f"{split}/{style}/{spec}", "seed": 0,
                         "loop_style": False})
    (root / "sets.json").write_text("".join(json.dumps(row) + "\n" for row in rows))
    return root / "sets.json"


def test_gate_sets_label_pass_through_as_clean_and_count_each_clean_frame_once(tmp_path):
    from crt_models.detector_data import from_gate_sets

    samples, kinds = from_gate_sets(write_gate_sets(tmp_path), "train")
    assert kinds == ["centered-square"]
    by_spec = {}
    for s in samples:
        by_spec.setdefault(s.spec, []).append(s)
    # Two paired sets share one clean set: its 18 frames are negatives once, not twice.
    assert len(by_spec["clean"]) == 18 and all(s.target == 0.0 for s in by_spec["clean"])
    assert all(s.target == 0.0 and s.kind == -1 for s in by_spec["brightness@3"])
    assert all(s.target == 1.0 and s.kind == 0 for s in by_spec["centered-square:0.3"])


def test_sets_whose_test_split_shares_a_task_with_training_are_refused(tmp_path):
    from crt_models.detector_data import check_held_out

    check_held_out(write_gate_sets(tmp_path / "good"))
    with pytest.raises(ValueError, match="shares"):
        check_held_out(write_gate_sets(tmp_path / "leaky", test_task="seen"))


def test_the_calibrated_threshold_keeps_false_positives_at_the_target():
    from crt_models.detector_report import calibrate

    scores = list(np.linspace(0.0, 0.9, 1000))
    threshold = calibrate([scores], target_fpr=0.01)
    flagged = sum(score >= threshold for score in scores)
    assert flagged <= 10 and threshold > 0.89 * 0.99
    # Never below 0.5, and every frame size must meet the target.
    assert calibrate([[0.1, 0.2]], 0.01) == 0.5
    assert calibrate([scores, [0.95] * 10 + [0.0] * 990], 0.005) > 0.95


def test_a_split_file_detector_records_its_threshold_and_what_it_trained_on(tmp_path):
    import onnx

    sets = write_gate_sets(tmp_path / "sets")
    out = tmp_path / "run"
    args = Namespace(data=None, sets=str(sets), out=str(out), epochs=3, batch_size=8, lr=3e-3, width=8, seed=0,
                     scales=[32], scales_val=[32], hard_negative_repeat=1, hard_negative_score=0.3, cosine=True,
                     flip=True, corrupted_share=0.8, light_gain=0.2, zoom=0.1)
    assert train(args) == 0
    log = [json.loads(line) for line in (out / "train.log").read_text().splitlines()]
    assert {"threshold", "hard_negatives", "restored:brightness@3@32"} <= set(log[-1])
    onnx_path = tmp_path / "detector.onnx"
    assert export(Namespace(checkpoint=str(out / "detector.safetensors"), out=str(onnx_path))) == 0
    meta = {p.key: p.value for p in onnx.load(str(onnx_path)).metadata_props}
    assert meta["crt.detector.train_tasks"] == "seen" and meta["crt.detector.train_styles"] == "fast-jitter"
    assert 0.5 <= float(meta["crt.detector.threshold"]) <= 1.0
