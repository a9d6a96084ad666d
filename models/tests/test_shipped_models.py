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
FRAMES = Path(__file__).parent / "frames"
FIVE = {"centered-square", "gaussian-noise:0.2", "horizontal-lines:0.2", "horizontal-lines:0.5", "water-drops"}
# crt-corrupt's defaults, written out by the newer paired sets ("centered-square:0.3", "water-drops:8").
DEFAULT_PARAMETERS = {"centered-square": "0.3", "water-drops": "8"}
# Each model, the sample of the test set of the frames it was trained on: the shipped Meta-World CRT
# sees the ten-task policy's view (LeRobot's camera placement); the 128² ViT it replaced, and its int8
# twin, saw Meta-World's own camera pose. The shipped LIBERO CRT saw the scripted expert's task
# demonstrations; the 128² ViT it replaced (and its twin), arm sweeps. The conv nets have no int8
# twin: crt-quantize quantises MatMul/Gemm, and they have none.
SAMPLES = {"metaworld": "metaworld-near", "libero": "libero-demo", "metaworld-128-gated": "metaworld",
           "metaworld-128-gated-int8": "metaworld", "libero-128-gated": "libero", "libero-128-gated-int8": "libero"}


def canonical(spec: str) -> str:
    name, _, parameter = spec.partition(":")
    return name if DEFAULT_PARAMETERS.get(name) == parameter else spec


@pytest.mark.parametrize("model", sorted(SAMPLES))
def test_every_crt_here_beats_the_corrupted_input_on_all_five(model):
    results = evaluate([str(FRAMES / SAMPLES[model])],
                       {"identity": BASELINES["identity"], "crt": OnnxRestorer(str(MODELS / f"{model}.onnx"))},
                       limit=None, split="all")
    assert {canonical(c) for c in results} == FIVE
    for corruption, by_method in results.items():
        crt, identity = by_method["crt"], by_method["identity"]
        assert crt["n"] == identity["n"] == 6
        assert crt["psnr"] > identity["psnr"], (model, corruption, crt["psnr"], identity["psnr"])


@pytest.mark.parametrize("benchmark", ["metaworld", "libero"])
def test_the_shipped_crt_beats_every_blind_baseline_with_a_margin(benchmark):
    """Issue #15's bar on the sample of its test set: above the input, the median filter and
    non-local means on every corruption, with room (1 dB over the input, 0.5 dB over the filters;
    measured at shipping: Meta-World >= 2.0 dB and >= 1.9 dB, LIBERO >= 1.8 dB and >= 2.0 dB), and no
    more than 1 dB under Telea given the true mask on the lines (measured: above it on both, by
    0.3-0.5 dB on LIBERO)."""
    methods = {name: BASELINES[name] for name in ("identity", "median", "nlm", "telea")}
    methods["crt"] = OnnxRestorer(str(MODELS / f"{benchmark}.onnx"))
    results = evaluate([str(FRAMES / SAMPLES[benchmark])], methods, limit=None, split="all")
    for corruption, by_method in results.items():
        crt = by_method["crt"]["psnr"]
        assert crt >= by_method["identity"]["psnr"] + 1.0, (corruption, by_method)
        assert crt >= max(by_method["median"]["psnr"], by_method["nlm"]["psnr"]) + 0.5, (corruption, by_method)
        if corruption.startswith("horizontal-lines"):
            assert crt >= by_method["telea"]["psnr"] - 1.0, (corruption, by_method)


@pytest.mark.parametrize("benchmark", ["metaworld", "libero"])
def test_shipped_crt_metadata_says_what_it_is(benchmark):
    meta = {p.key: p.value for p in onnx.load(str(MODELS / f"{benchmark}.onnx")).metadata_props}
    config = json.loads(meta["crt.config"])
    assert config["mask_gate"] and config["residual"]
    assert meta["crt.dynamic_hw"] == "true" and meta["crt.hw_multiple_of"] == "8"
    assert {canonical(c) for c in meta["crt.corruptions_seen"].split(",")} == FIVE
    assert ("LIBERO" if benchmark == "libero" else "Meta-World") in meta["crt.training_data"]


@pytest.mark.parametrize("model", ["metaworld-128-gated", "libero-128-gated"])
def test_int8_twins_say_what_they_cost_and_cost_at_most_a_tenth_of_a_db(model):
    """The recorded cost, and the cost measured again on the machine running the test: int8 kernels
    differ by CPU (crt_models.quantize: 8-bit weights saturated on a CPU without VNNI, -0.22 dB
    where the machine that made the twin had measured -0.013)."""
    from crt_models.quantize import psnr_deltas

    meta = {p.key: p.value for p in onnx.load(str(MODELS / f"{model}-int8.onnx")).metadata_props}
    fp32 = {p.key: p.value for p in onnx.load(str(MODELS / f"{model}.onnx")).metadata_props}
    assert meta["crt.weights_sha256"] == fp32["crt.weights_sha256"]
    assert hashlib.sha256((MODELS / f"{model}.onnx").read_bytes()).hexdigest() in meta["crt.int8"]
    deltas = json.loads(meta["crt.int8_psnr_delta_db"])
    assert set(deltas) == FIVE and all(delta >= -0.1 for delta in deltas.values()), deltas
    here = psnr_deltas(MODELS / f"{model}.onnx", MODELS / f"{model}-int8.onnx", [str(FRAMES / SAMPLES[model])])
    assert set(here) == FIVE and all(delta >= -0.1 for delta in here.values()), here


# The split-file detectors (models/gate/<benchmark>.toml): calibrated, and held out from their test
# split's tasks, scenes and styles; both see water drops (the first ones, detector-*-v1.onnx, did not).
SPLIT_FILE_DETECTORS = {"metaworld", "libero"}


def detector_session(benchmark: str):
    import onnxruntime as ort

    return ort.InferenceSession(str(MODELS / f"detector-{benchmark}.onnx"), providers=["CPUExecutionProvider"])


@pytest.mark.parametrize("benchmark", ["metaworld", "libero"])
def test_shipped_detector_flags_what_it_should_and_passes_clean_frames(benchmark):
    from crt_models.data import read_pairs
    from crt_models.detector_data import as_float, load_image

    session = detector_session(benchmark)
    threshold = float(session.get_modelmeta().custom_metadata_map.get("crt.detector.threshold", 0.5))

    def score(path) -> float:
        return float(session.run(None, {"image": as_float(load_image(path))[None].numpy()})[0][0])

    pairs = read_pairs(Path(__file__).parent / "frames" / benchmark)
    for p in pairs:
        if benchmark in SPLIT_FILE_DETECTORS or p.corruption != "water-drops":
            assert score(p.corrupted) >= threshold, (benchmark, p.corruption, p.corrupted.name)
    assert all(score(clean) < threshold for clean in {p.clean for p in pairs})


@pytest.mark.parametrize("benchmark", sorted(SPLIT_FILE_DETECTORS))
def test_a_split_file_detector_never_trained_on_its_test_splits_tasks_or_styles(benchmark):
    from crt_bridge.data.gate_sets import load_split, scene_of

    meta = detector_session(benchmark).get_modelmeta().custom_metadata_map
    split = load_split(MODELS / "gate" / f"{benchmark}.toml")
    scenes = split.get("scenes", {})
    trained = {scene_of(t, scenes) for t in meta["crt.detector.train_tasks"].split(",")}
    held_out = {scene_of(t, scenes) for name in ("dev", "test") for t in split[name]["tasks"]}
    assert trained and not trained & held_out
    styles = set(meta["crt.detector.train_styles"].split(","))
    assert styles and not styles & (set(split["test"]["styles"]) | set(split["dev"]["styles"]))
    assert 0.5 <= float(meta["crt.detector.threshold"]) < 1.0


# Decided for the gate (models/README.md): blur, JPEG and exposure changes are passed through, as
# the CRT was never trained to undo them; the split-file detector learnt them as clean.
PASSED_THROUGH = ["motion-blur@3", "defocus-blur@3", "jpeg@3", "exposure@3", "contrast@3"]


@pytest.mark.parametrize("benchmark", sorted(SPLIT_FILE_DETECTORS))
@pytest.mark.parametrize("spec", PASSED_THROUGH)
def test_the_gate_passes_corruptions_the_crt_was_not_trained_for(benchmark, spec, tmp_path):
    import subprocess

    from crt_bridge.binaries import rust_binary
    from crt_models.data import read_pairs
    from crt_models.detector_data import as_float, load_image

    session = detector_session(benchmark)
    threshold = float(session.get_modelmeta().custom_metadata_map["crt.detector.threshold"])
    cleans = sorted({p.clean for p in read_pairs(Path(__file__).parent / "frames" / benchmark)})
    for index, clean in enumerate(cleans):
        out = tmp_path / f"{index}.png"
        subprocess.run([str(rust_binary("crt-corrupt")), "-c", spec, "--episode", str(index), str(clean), str(out)],
                       check=True, capture_output=True)
        score = float(session.run(None, {"image": as_float(load_image(out))[None].numpy()})[0][0])
        assert score < threshold, (spec, clean.name, score)
