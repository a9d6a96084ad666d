"""The shipped CRTs against the corrupted input on a committed sample of their independent test sets.

The sample (`frames/`, rebuilt by `frames/make_sample.py`) is the evenly spaced 6 pairs per
corruption of the test sets in models/README.md, frames no model here was trained on. The full
sets are scored in models/README.md; this keeps a regressed model from being shipped.
"""

import hashlib
import json
from pathlib import Path

import onnx
import pytest

from crt_models.evaluate import BASELINES, OnnxRestorer, evaluate

MODELS = Path(__file__).resolve().parents[1]
FIVE = {"centered-square", "gaussian-noise:0.2", "horizontal-lines:0.2", "horizontal-lines:0.5", "water-drops"}


@pytest.mark.parametrize("benchmark", ["metaworld", "libero", "metaworld-int8", "libero-int8"])
def test_shipped_crt_beats_the_corrupted_input_on_all_five(benchmark):
    model = MODELS / f"{benchmark}.onnx"
    benchmark = benchmark.removesuffix("-int8")
    results = evaluate([str(Path(__file__).parent / "frames" / benchmark)],
                       {"identity": BASELINES["identity"], "crt": OnnxRestorer(str(model))}, limit=None, split="all")
    assert set(results) == FIVE
    for corruption, by_method in results.items():
        crt, identity = by_method["crt"], by_method["identity"]
        assert crt["n"] == identity["n"] == 6
        assert crt["psnr"] > identity["psnr"], (benchmark, corruption, crt["psnr"], identity["psnr"])


@pytest.mark.parametrize("benchmark", ["metaworld", "libero"])
def test_shipped_crt_metadata_says_what_it_is(benchmark):
    meta = {p.key: p.value for p in onnx.load(str(MODELS / f"{benchmark}.onnx")).metadata_props}
    config = json.loads(meta["crt.config"])
    assert config["mask_gate"] and config["residual"]
    assert meta["crt.dynamic_hw"] == "true" and meta["crt.hw_multiple_of"] == "8"
    assert set(meta["crt.corruptions_seen"].split(",")) == FIVE
    assert ("LIBERO" if benchmark == "libero" else "Meta-World") in meta["crt.training_data"]


@pytest.mark.parametrize("benchmark", ["metaworld", "libero"])
def test_int8_twins_say_what_they_cost_and_cost_at_most_a_tenth_of_a_db(benchmark):
    meta = {p.key: p.value for p in onnx.load(str(MODELS / f"{benchmark}-int8.onnx")).metadata_props}
    fp32 = {p.key: p.value for p in onnx.load(str(MODELS / f"{benchmark}.onnx")).metadata_props}
    assert meta["crt.weights_sha256"] == fp32["crt.weights_sha256"]
    assert hashlib.sha256((MODELS / f"{benchmark}.onnx").read_bytes()).hexdigest() in meta["crt.int8"]
    deltas = json.loads(meta["crt.int8_psnr_delta_db"])
    assert set(deltas) == FIVE and all(delta >= -0.1 for delta in deltas.values()), deltas


@pytest.mark.parametrize("benchmark", ["metaworld", "libero"])
def test_shipped_detector_flags_the_four_it_can_see_and_passes_clean_frames(benchmark):
    """Water drops are left out: the Meta-World detector finds about half, the LIBERO one none."""
    import onnxruntime as ort

    from crt_models.data import read_pairs
    from crt_models.detector_data import as_float, load_image

    session = ort.InferenceSession(str(MODELS / f"detector-{benchmark}.onnx"), providers=["CPUExecutionProvider"])

    def score(path) -> float:
        return float(session.run(None, {"image": as_float(load_image(path))[None].numpy()})[0][0])

    pairs = read_pairs(Path(__file__).parent / "frames" / benchmark)
    for p in pairs:
        if p.corruption != "water-drops":
            assert score(p.corrupted) > 0.5, (benchmark, p.corruption, p.corrupted.name)
    assert all(score(clean) < 0.5 for clean in {p.clean for p in pairs})
