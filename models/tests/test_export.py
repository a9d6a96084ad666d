"""ONNX export: interface, metadata, and parity with PyTorch in onnxruntime."""

import json
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch

from crt_models.export import export_onnx, main, parity, read_onnx_metadata

REPO = Path(__file__).resolve().parents[2]
FIXTURE = REPO / "services/crt-node/tests/fixtures/crt-tiny.onnx"
# onnxruntime vs PyTorch, float32 on CPU: measured ~2e-7 on the tiny model.
TOLERANCE = 1e-4


def _frames(n: int, h: int, w: int) -> torch.Tensor:
    """Structured, frame-like images (gradients, edges, a disc), not white noise."""
    yy, xx = torch.meshgrid(torch.linspace(0, 1, h), torch.linspace(0, 1, w), indexing="ij")
    out = []
    for i in range(n):
        r = (xx + 0.3 * i) % 1.0
        g = yy
        b = (((xx - 0.5) ** 2 + (yy - 0.4) ** 2) < 0.05 + 0.02 * i).float()
        out.append(torch.stack([r, g, b * 0.8 + 0.1]))
    return torch.stack(out)


def test_cli_export_parity_and_metadata(tmp_path, capsys):
    out = tmp_path / "m.onnx"
    assert main(["--random-init", "--preset", "tiny", "--seed", "3", "--size", "32", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "max abs diff" in printed
    meta = read_onnx_metadata(out)
    for key in ("crt.input_size", "crt.preset", "crt.training_data", "crt.corruptions_seen",
                "crt.git_revision", "crt.weights_sha256", "crt.dynamic_hw"):
        assert key in meta
    assert meta["crt.preset"] == "tiny" and meta["crt.input_size"] == "32x32"
    assert len(meta["crt.weights_sha256"]) == 64


def test_fixture_interface_is_stable():
    """crt-node's tests load this file: input `image`, output `restored`, dynamic N, H, W."""
    assert FIXTURE.exists(), "run `make fixtures`"
    assert FIXTURE.stat().st_size < 600 * 1024
    sess = ort.InferenceSession(str(FIXTURE), providers=["CPUExecutionProvider"])
    (inp,), (out,) = sess.get_inputs(), sess.get_outputs()
    assert (inp.name, inp.type, inp.shape) == ("image", "tensor(float)", ["N", 3, "H", "W"])
    assert (out.name, out.type, out.shape) == ("restored", "tensor(float)", ["N", 3, "H", "W"])
    meta = read_onnx_metadata(FIXTURE)
    assert meta["crt.dynamic_hw"] == "true" and meta["crt.hw_multiple_of"] == "8"
    for shape in ((1, 3, 64, 64), (2, 3, 40, 72)):
        x = np.random.default_rng(0).random(shape, dtype=np.float32)
        y = sess.run(["restored"], {"image": x})[0]
        assert y.shape == shape and y.min() >= 0 and y.max() <= 1
        assert np.abs(y - x).max() > 1e-3  # not an identity model


def test_fixture_is_reproducible(tmp_path):
    """`make fixtures` makes the committed fixture again: the same network, to float rounding.

    Not to the bit: PyTorch draws the initial weights with kernels chosen by the CPU's vector
    extensions, and the fixture made on one machine differs from the one made on an AVX2-only
    machine by one rounding (7e-9) in two weight tensors, so the weights' sha256 differ."""
    out = tmp_path / "again.onnx"
    assert main(["--random-init", "--preset", "tiny", "--seed", "0", "--size", "64", "--out", str(out)]) == 0
    a, b = read_onnx_metadata(out), read_onnx_metadata(FIXTURE)
    interface = ("crt.preset", "crt.input_size", "crt.dynamic_hw", "crt.hw_multiple_of")
    assert [a[k] for k in interface] == [b[k] for k in interface]
    x = _frames(2, 64, 64).numpy()
    again, committed = (ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]).run(
        ["restored"], {"image": x})[0] for path in (out, FIXTURE))
    assert np.abs(again - committed).max() < 1e-5
    # A network the seed did not make is told apart.
    other = tmp_path / "other.onnx"
    assert main(["--random-init", "--preset", "tiny", "--seed", "1", "--size", "64", "--out", str(other)]) == 0
    elsewhere = ort.InferenceSession(str(other), providers=["CPUExecutionProvider"]).run(["restored"], {"image": x})[0]
    assert np.abs(elsewhere - committed).max() > 1e-3


@pytest.mark.parametrize("dynamic_hw,mask_gate", [(True, False), (False, False), (True, True)])
def test_parity_on_frames(tmp_path, dynamic_hw, mask_gate):
    from crt_models.generator import CRTGenerator, get_config

    model = CRTGenerator(get_config("tiny", mask_gate=mask_gate))
    torch.nn.init.normal_(model.head.weight, std=0.05)
    out = tmp_path / "p.onnx"
    export_onnx(model, out, size=48, dynamic_hw=dynamic_hw, metadata={"crt.preset": "tiny"})
    diff = parity(model, out, _frames(3, 48, 48))
    assert diff < TOLERANCE
    if dynamic_hw:
        assert parity(model, out, _frames(1, 32, 64)) < TOLERANCE


def test_default_export_fuses_attention_into_one_node(tmp_path):
    """Opset 23: scaled_dot_product_attention is one ONNX Attention node, not MatMul/Softmax."""
    import onnx

    from crt_models.export import OPSET
    from crt_models.generator import CRTGenerator, get_config

    assert OPSET >= 23
    model = CRTGenerator(get_config("tiny"))
    out = tmp_path / "fused.onnx"
    export_onnx(model, out, size=32, dynamic_hw=True, metadata={})
    ops = {node.op_type for node in onnx.load(str(out)).graph.node}
    assert "Attention" in ops and "Softmax" not in ops, sorted(ops)
    assert parity(model, out, _frames(2, 32, 32)) < TOLERANCE


def test_int8_twin_keeps_the_interface_and_says_what_it_cost(tmp_path):
    from crt_models.quantize import quantize_int8

    out = tmp_path / "tiny-int8.onnx"
    data = str(REPO / "models/tests/frames/metaworld")
    deltas = quantize_int8(FIXTURE, out, data=[data])
    meta = read_onnx_metadata(out)
    assert json.loads(meta["crt.int8_psnr_delta_db"]) == deltas
    assert set(deltas) == {"centered-square", "gaussian-noise:0.2", "horizontal-lines:0.2", "horizontal-lines:0.5",
                           "water-drops"}
    assert meta["crt.weights_sha256"] == read_onnx_metadata(FIXTURE)["crt.weights_sha256"]  # provenance kept
    assert "MatMul" in meta["crt.int8"] and data in meta["crt.int8_eval_data"]
    assert out.stat().st_size < FIXTURE.stat().st_size
    fp32 = ort.InferenceSession(str(FIXTURE), providers=["CPUExecutionProvider"])
    int8 = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    (inp,), outs = int8.get_inputs(), int8.get_outputs()
    assert (inp.name, inp.shape) == ("image", ["N", 3, "H", "W"]) and [o.name for o in outs] == ["restored"]
    x = _frames(2, 40, 48).numpy()
    a, b = fp32.run(["restored"], {"image": x})[0], int8.run(["restored"], {"image": x})[0]
    assert 0 < np.abs(a - b).max() < 0.05  # quantised (not a copy), and close
    # Weights in 7 bits, so that CPUs without VNNI do not saturate (crt_models.quantize): the
    # check above can pass on a VNNI machine with 8-bit weights; this one cannot.
    import onnx
    from onnx import numpy_helper

    weights = [numpy_helper.to_array(t) for t in onnx.load(str(out)).graph.initializer
               if t.data_type == onnx.TensorProto.INT8]
    assert weights and max(int(np.abs(w.astype(np.int16)).max()) for w in weights) <= 64
