"""Baselines and the evaluation table on a tiny paired set."""

import numpy as np

from crt_models.evaluate import BASELINES, evaluate, known_mask, markdown
from crt_models.export import main as export


def test_known_mask_marks_changed_pixels():
    clean = np.full((8, 8, 3), 100, np.uint8)
    corrupted = clean.copy()
    corrupted[2:4] = 0
    m = known_mask(corrupted, clean)
    assert m[2:4].all() and not m[:2].any() and not m[4:].any()


def test_telea_fills_lines_and_declines_noise():
    rng = np.random.default_rng(0)
    clean = np.tile(np.linspace(0, 255, 32, dtype=np.uint8)[None, :, None], (32, 1, 3))
    lines = clean.copy()
    lines[::4] = 0
    out = BASELINES["telea"](lines, clean)
    assert np.abs(out.astype(int) - clean).mean() < np.abs(lines.astype(int) - clean).mean() / 4
    noisy = np.clip(clean + rng.normal(0, 50, clean.shape), 0, 255).astype(np.uint8)
    assert BASELINES["telea"](noisy, clean) is None


def test_table_has_every_method_and_corruption(tmp_path, make_paired_sets):
    sets = make_paired_sets(["centered-square", "gaussian-noise:0.2"], episodes=2, steps=8, size=32)
    onnx = tmp_path / "m.onnx"
    assert export(["--random-init", "--preset", "tiny", "--size", "32", "--out", str(onnx)]) == 0
    from crt_models.evaluate import OnnxRestorer

    methods = {k: BASELINES[k] for k in ("identity", "median", "telea")} | {"crt": OnnxRestorer(str(onnx))}
    res = evaluate([str(s) for s in sets], methods, limit=4)
    assert set(res) == {"centered-square:0.3", "gaussian-noise:0.2"}
    assert res["gaussian-noise:0.2"]["telea"] == {"n": 0}
    assert res["centered-square:0.3"]["telea"]["psnr"] > res["centered-square:0.3"]["identity"]["psnr"]
    table = markdown(res, list(methods))
    assert "n/a" in table and table.count("\n") == 3


def test_splits_partition_the_set_and_all_scores_every_frame(make_paired_sets):
    (pairs,) = make_paired_sets(["centered-square"], episodes=5, steps=4, size=16)
    methods = {"identity": BASELINES["identity"]}
    n = {split: evaluate([str(pairs)], methods, limit=None, split=split)["centered-square:0.3"]["identity"]["n"]
         for split in ("val", "train", "all")}
    assert n["val"] > 0 and n["train"] > 0 and n["val"] + n["train"] == n["all"] == 20
