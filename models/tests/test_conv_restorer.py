"""The convolutional restorer family: identity start, sizes, mask gate, checkpoints, ONNX, training."""

import json

import numpy as np
import onnxruntime as ort
import pytest
import torch

from conftest import data_args
from crt_models.checkpoint import init_generator_from, load_generator, save_checkpoint
from crt_models.conv_restorer import ConvConfig, ConvRestorer
from crt_models.export import export_onnx, read_onnx_metadata
from crt_models.export import main as export_main
from crt_models.generator import build_generator, config_from_dict, get_config
from crt_models.train import train


def _randomize_head(model: ConvRestorer, std: float = 0.05) -> None:
    with torch.no_grad():
        for p in model.head.parameters():
            p.normal_(std=std)
        for name, p in model.named_parameters():
            if name.endswith(("beta", "gamma")):
                p.normal_(std=std)  # open the blocks' residual branches too


def test_a_new_conv_restorer_is_the_identity_and_keeps_the_frame_size():
    model = build_generator(get_config("conv-tiny"))
    assert isinstance(model, ConvRestorer) and model.multiple == 8  # stem 2, two levels
    x = torch.rand(2, 3, 32, 48)
    assert torch.equal(model(x), x)
    _randomize_head(model)
    y = model(x)
    assert y.shape == x.shape and not torch.allclose(y, x, atol=1e-3)
    assert 0.0 <= y.min() and y.max() <= 1.0


def test_a_frame_that_is_not_a_multiple_of_the_levels_is_refused():
    model = build_generator(get_config("conv-tiny"))
    with pytest.raises(RuntimeError):
        model(torch.rand(1, 3, 36, 32))


def test_the_mask_gate_shut_passes_the_input_through():
    model = build_generator(get_config("conv-tiny", mask_gate=True))
    _randomize_head(model)
    x = torch.rand(2, 3, 32, 32)
    assert not torch.allclose(model(x), x, atol=1e-3)
    rows = 3 * model.cfg.stem**2  # the head's colour rows (PixelShuffle groups rows per channel)
    with torch.no_grad():
        model.head.weight[rows:] = 0.0
        model.head.bias[rows:] = -40.0
    assert torch.allclose(model(x), x, atol=1e-6)
    restored, logits = model(x, return_mask_logits=True)
    assert logits.shape == (2, 1, 32, 32) and torch.equal(restored, model(x))


def test_the_config_reads_back_as_its_family_and_old_configs_stay_vits():
    conv = get_config("conv-small")
    assert config_from_dict(json.loads(json.dumps(conv.to_dict()))) == conv
    vit = get_config("tiny")
    assert config_from_dict(vit.to_dict()) == vit  # no "family" key: a ViT, as every older checkpoint
    with pytest.raises(ValueError):
        ConvConfig(enc_blocks=(1, 1), dec_blocks=(1,))


def test_a_checkpoint_round_trips_and_warm_starts_a_gated_twin(tmp_path):
    plain = build_generator(get_config("conv-tiny"))
    _randomize_head(plain)
    save_checkpoint(tmp_path / "c.safetensors", plain, preset="conv-tiny")
    loaded, meta = load_generator(tmp_path / "c.safetensors")
    x = torch.rand(1, 3, 32, 32)
    assert isinstance(loaded, ConvRestorer) and torch.equal(loaded(x), plain.eval()(x))
    gated = build_generator(get_config("conv-tiny", mask_gate=True))
    init_generator_from(tmp_path / "c.safetensors", gated)
    assert torch.equal(gated.head.weight[: 3 * plain.cfg.stem**2], plain.head.weight)
    with pytest.raises(ValueError):  # another architecture
        init_generator_from(tmp_path / "c.safetensors", build_generator(get_config("tiny")))


def test_onnx_export_matches_pytorch_at_a_size_it_was_not_exported_at(tmp_path):
    model = build_generator(get_config("conv-tiny", mask_gate=True)).eval()
    _randomize_head(model)  # every block's branch open, so the whole graph is compared
    out = tmp_path / "conv.onnx"
    export_onnx(model, out, size=32, dynamic_hw=True, metadata={})
    session = ort.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    x = torch.rand(2, 3, 40, 24)  # dynamic H, W: another multiple of 8
    got = session.run(None, {"image": x.numpy()})[0]
    with torch.no_grad():
        want = model(x).numpy()
    assert got.shape == (2, 3, 40, 24)
    assert np.abs(got - want).max() < 1e-4


def test_crt_export_writes_the_family_and_its_size_multiple(tmp_path):
    out = tmp_path / "conv.onnx"
    assert export_main(["--random-init", "--preset", "conv-tiny", "--seed", "1", "--size", "32",
                        "--out", str(out)]) == 0  # 0: its own parity check passed
    meta = read_onnx_metadata(out)
    assert meta["crt.hw_multiple_of"] == "8" and json.loads(meta["crt.config"])["family"] == "nafnet"
    assert export_main(["--random-init", "--preset", "conv-tiny", "--window", "16", "--out", str(out)]) == 2


def test_crt_train_trains_the_conv_family_and_lowers_the_loss(make_paired_sets, tmp_path):
    sets = make_paired_sets(["horizontal-lines:0.5"], episodes=5, steps=8, size=32)
    run = tmp_path / "conv"
    result = train(["--preset", "conv-tiny", *data_args(sets), "--out", str(run), "--amp", "none", "--quiet",
                    "--batch-size", "4", "--crop", "32", "--lr", "3e-3", "--epochs", "4"])
    g = [h["g"] for h in result["history"]]
    assert np.mean(g[-5:]) < 0.9 * np.mean(g[:5]), (g[:5], g[-5:])
    val = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()][-1]["val"]
    assert val["horizontal-lines:0.5"]["psnr"] > val["horizontal-lines:0.5"]["psnr_in"]
    model, _ = load_generator(run / "best.safetensors")
    assert isinstance(model, ConvRestorer)


def test_the_pipeline_s_python_restorer_runs_a_conv_model_on_a_bus_sized_frame(tmp_path):
    """The contract crt-node and crt_bridge check (interface, dynamic H, W, crt.hw_multiple_of) holds."""
    from crt_bridge.restore.restorer import Generator, Restorer, read_model

    out = tmp_path / "conv.onnx"
    assert export_main(["--random-init", "--preset", "conv-tiny", "--size", "64", "--out", str(out)]) == 0
    model, model_id = read_model(out)
    restorer = Restorer(Generator(model, model_id=model_id))
    frame = np.random.default_rng(0).integers(0, 256, (120, 120, 3), dtype=np.uint8)
    (restored,), _ = restorer.restore([frame], ["corner2"])
    assert restored.shape == frame.shape and restored.dtype == np.uint8
