"""Discriminator, data reading/split, checkpoints, and a few training steps lowering the loss."""

import json

import numpy as np
import pytest
import torch
from PIL import Image

from conftest import data_args
from crt_models.checkpoint import init_generator_from, load_generator, read_metadata, save_checkpoint
from crt_models.config import TRAIN_PRESETS, selection_score
from crt_models.data import PairedCrops, read_pairs, split_pairs
from crt_models.discriminator import CRTDiscriminator
from crt_models.discriminator import get_config as dget
from crt_models.generator import CRTGenerator
from crt_models.generator import get_config as gen_config
from crt_models.metrics import corruption_mask, psnr
from crt_models.train import train


@pytest.fixture(scope="module")
def tiny_pairs(make_paired_sets):
    """5 episodes x 8 frames of 32 px, under two corruptions: 80 pairs in two sets."""
    return make_paired_sets(["centered-square", "horizontal-lines:0.5"], episodes=5, steps=8, size=32)


def test_discriminator_scores_each_image():
    d = CRTDiscriminator(dget("tiny"))
    assert d(torch.rand(3, 3, 32, 48)).shape == (3,)


def test_table_ii_presets():
    lib, mw = TRAIN_PRESETS["libero"], TRAIN_PRESETS["metaworld"]
    assert (lib.epochs, lib.lr, lib.batch_size, lib.accumulation) == (30, 1e-4, 12, 12)
    assert (mw.epochs, mw.lr, mw.batch_size, mw.accumulation) == (37, 7e-4, 8, 32)
    assert (lib.lambda_l1, lib.lambda_ssim, lib.lambda_adv) == (10.0, 1.0, 0.05)


def test_reads_sim_bridge_pairs_jsonl(tmp_path):
    """The sim-bridge's `crt-dataset pair` layout: pairs.jsonl with clean/corrupted/spec/task/episode."""
    clean_dir, out = tmp_path / "clean", tmp_path / "pairs"
    rows = []
    for ep in range(6):
        for step in range(2):
            rel = f"reach-v3/ep{ep:06d}/corner2/{step:06d}.png"
            for root in (clean_dir, out / "corrupted"):
                (root / rel).parent.mkdir(parents=True, exist_ok=True)
                Image.fromarray(np.full((16, 16, 3), ep * 10, np.uint8)).save(root / rel)
            rows.append(
                {
                    "task": "reach-v3",
                    "episode": ep,
                    "step": step,
                    "camera": "corner2",
                    "clean": f"../clean/{rel}",
                    "corrupted": f"corrupted/{rel}",
                    "spec": "water-drops",
                }
            )
    (out / "pairs.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    pairs = read_pairs(out)
    assert len(pairs) == 12 and {p.corruption for p in pairs} == {"water-drops"}
    train, val = split_pairs(pairs, 0.2, seed=0)
    assert len(train) + len(val) == 12
    # Split by episode: no episode on both sides; 6 episodes -> 1 held out (20 %).
    assert not {p.group for p in train} & {p.group for p in val}
    assert len({p.group for p in val}) == 1
    assert split_pairs(pairs, 0.2, seed=0) == (train, val)


def test_an_episode_is_on_one_side_of_the_split_in_every_set(tmp_path):
    """Paired sets of one benchmark share their clean frames: the split must not put an episode's
    frames in training through one set and in validation through another."""
    sets = []
    for spec in ("water-drops", "centered-square"):
        out = tmp_path / spec
        rows = []
        for ep in range(10):
            rel = f"reach-v3/ep{ep:06d}/corner2/000000.png"
            for root in (out / "clean", out / "corrupted"):
                (root / rel).parent.mkdir(parents=True, exist_ok=True)
                Image.fromarray(np.full((8, 8, 3), ep, np.uint8)).save(root / rel)
            rows.append(
                {
                    "task": "reach-v3",
                    "episode": ep,
                    "step": 0,
                    "camera": "corner2",
                    "clean": f"clean/{rel}",
                    "corrupted": f"corrupted/{rel}",
                    "spec": spec,
                }
            )
        (out / "pairs.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")
        sets.append(out)
    pairs = [p for out in sets for p in read_pairs(out)]
    train, val = split_pairs(pairs, 0.2, seed=0)

    def episodes(side):
        return {p.clean.parent.parent.name for p in side}  # .../ep000003/corner2/000000.png

    assert episodes(val) and not episodes(train) & episodes(val)
    assert {p.corruption for p in val} == {"water-drops", "centered-square"}


def test_split_is_80_20_and_crops_align(tiny_pairs):
    pairs = [p for root in tiny_pairs for p in read_pairs(root)]
    assert len(pairs) == 80
    train, val = split_pairs(pairs, 0.2, seed=0)
    assert len(val) == 16 and len(train) == 64
    ds = PairedCrops(train, sorted({p.corruption for p in pairs}), crop=16, seed=0)
    a, b, _ = ds[0]
    assert a.shape == b.shape == (3, 16, 16)
    assert torch.equal(ds[0][0], a)  # crops are a function of (seed, epoch, index)


def test_few_steps_lower_the_loss_and_checkpoint_resumes(tiny_pairs, tmp_path):
    run = tmp_path / "run"
    common = [
        "--preset",
        "tiny",
        *data_args(tiny_pairs),
        "--out",
        str(run),
        "--amp",
        "none",
        "--quiet",
        "--batch-size",
        "4",
        "--crop",
        "32",
        "--lr",
        "3e-3",
    ]
    result = train(common + ["--epochs", "4"])
    g = [h["g"] for h in result["history"]]
    first, last = np.mean(g[:5]), np.mean(g[-5:])
    assert last < 0.9 * first, (first, last)
    metrics = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert len(metrics) == 4
    assert set(metrics[-1]["val"]) == {"centered-square:0.3", "horizontal-lines:0.5", "mean"}
    assert metrics[-1]["val"]["horizontal-lines:0.5"]["psnr"] > metrics[-1]["val"]["horizontal-lines:0.5"]["psnr_in"]
    # Checkpoints are safetensors with the config and state as metadata; resume continues the count.
    meta = read_metadata(run / "last.safetensors")
    assert json.loads(meta["state"])["epoch"] == 4
    model, _ = load_generator(run / "best.safetensors")
    assert model(torch.rand(1, 3, 32, 32)).shape == (1, 3, 32, 32)
    again = train(common + ["--epochs", "5", "--resume"])
    assert again["state"]["epoch"] == 5 and len(again["history"]) == len(result["history"]) // 4


def test_psnr():
    a = torch.zeros(1, 3, 4, 4)
    assert torch.isclose(psnr(a + 0.1, a), torch.tensor([20.0]), atol=1e-4)


def test_mask_gated_training_learns_where_the_frame_is_corrupted(tiny_pairs, tmp_path):
    """--mask-gate: the gate's BCE against x' != x falls, and best.safetensors follows --select."""
    run = tmp_path / "gated"
    args = ["--preset", "tiny", *data_args(tiny_pairs), "--out", str(run), "--amp", "none", "--quiet",
            "--batch-size", "4", "--crop", "32", "--lr", "3e-3", "--epochs", "3", "--mask-gate",
            "--select", "worst-gain"]
    result = train(args)
    mask = [h["mask"] for h in result["history"]]
    assert np.mean(mask[-5:]) < 0.8 * np.mean(mask[:5]), (mask[:5], mask[-5:])
    model, _ = load_generator(run / "best.safetensors")
    assert model.cfg.mask_gate
    best = json.loads((run / "best.json").read_text())
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    gains = {r["epoch"]: selection_score(r["val"], "worst-gain") for r in records}
    assert best["epoch"] == max(gains, key=gains.get)
    assert best["score"] == pytest.approx(gains[best["epoch"]])


def test_closed_gate_passes_the_input_through():
    g = CRTGenerator(gen_config("tiny", mask_gate=True))
    with torch.no_grad():
        for p in g.head.parameters():
            p.normal_()
        x = torch.rand(2, 3, 32, 40)
        assert not torch.allclose(g(x), x, atol=1e-3)  # an open gate changes the frame...
        rows = 3 * g.patch * g.patch
        g.head.bias[rows:] = -40.0  # ...a shut one leaves it as it is
        g.head.weight[rows:] = 0.0
        assert torch.allclose(g(x), x, atol=1e-6)
    restored, logits = g(x, return_mask_logits=True)
    assert logits.shape == (2, 1, 32, 40) and torch.equal(restored, g(x))


def test_mask_gated_generator_warm_starts_from_a_plain_one(tmp_path):
    plain = CRTGenerator(gen_config("tiny"))
    with torch.no_grad():
        for p in plain.head.parameters():
            p.normal_(std=0.05)
    save_checkpoint(tmp_path / "plain.safetensors", plain, preset="tiny")
    gated = CRTGenerator(gen_config("tiny", mask_gate=True))
    init_generator_from(tmp_path / "plain.safetensors", gated)
    x = torch.rand(1, 3, 32, 32)
    with torch.no_grad():
        gated.head.bias[3 * gated.patch**2:] = 40.0  # gate fully open: the plain model's output
        assert torch.allclose(gated(x), plain(x), atol=1e-6)
    with pytest.raises(ValueError, match="does not match"):
        init_generator_from(tmp_path / "plain.safetensors", CRTGenerator(gen_config("tiny", dim=48)))


def test_corruption_mask_and_selection_score():
    clean = torch.zeros(1, 3, 2, 2)
    corrupted = clean.clone()
    corrupted[0, 1, 0, 1] = 1 / 255
    assert corruption_mask(corrupted, clean).flatten().tolist() == [0.0, 1.0, 0.0, 0.0]
    metrics = {"a": {"psnr": 30.0, "psnr_in": 20.0}, "b": {"psnr": 33.0, "psnr_in": 33.5},
               "mean": {"psnr": 31.5, "psnr_in": 26.75}}
    assert selection_score(metrics, "mean") == 31.5
    assert selection_score(metrics, "worst-gain") == pytest.approx(-0.5)


def test_identity_pairs_join_training_only(tiny_pairs, tmp_path):
    run = tmp_path / "identity"
    base = ["--preset", "tiny", *data_args(tiny_pairs), "--amp", "none", "--quiet", "--batch-size", "4",
            "--crop", "32", "--epochs", "1", "--mask-gate"]
    train(base + ["--out", str(tmp_path / "plain")])
    train(base + ["--out", str(run), "--identity-pairs"])
    plain = json.loads((tmp_path / "plain" / "config.json").read_text())
    config = json.loads((run / "config.json").read_text())
    train_cleans = plain["train_pairs"] // 2  # two corruptions per clean frame in tiny_pairs
    assert config["train_pairs"] == plain["train_pairs"] + train_cleans
    assert config["val_pairs"] == plain["val_pairs"]
    val = json.loads((run / "metrics.jsonl").read_text().splitlines()[-1])["val"]
    assert "none" not in val and "centered-square:0.3" in val
    assert config["identity_pairs"] and "none" not in config["corruptions"]


def test_a_repeated_corruption_is_listed_n_times_in_training_only(tiny_pairs, tmp_path):
    from crt_models.config import TrainError

    base = ["--preset", "tiny", *data_args(tiny_pairs), "--amp", "none", "--quiet", "--batch-size", "4",
            "--crop", "32", "--epochs", "1"]
    train(base + ["--out", str(tmp_path / "plain")])
    train(base + ["--out", str(tmp_path / "thrice"), "--repeat", "centered-square:0.3=3"])
    plain = json.loads((tmp_path / "plain" / "config.json").read_text())
    thrice = json.loads((tmp_path / "thrice" / "config.json").read_text())
    per_set = plain["train_pairs"] // 2  # tiny_pairs: two corruptions of the same clean frames
    assert thrice["train_pairs"] == plain["train_pairs"] + 2 * per_set
    assert thrice["val_pairs"] == plain["val_pairs"]
    for bad, message in (("haze:1=2", "'haze:1' is not a corruption of the training data"),
                         ("centered-square:0.3=0", "N must be a whole number >= 1"),
                         ("centered-square:0.3", "expected CORRUPTION=N")):
        with pytest.raises(TrainError, match=message):
            train(base + ["--out", str(tmp_path / "bad"), "--repeat", bad])


@pytest.mark.parametrize("clean_link", ["../clean", "clean"])
def test_identity_pairs_count_each_clean_frame_once(tmp_path, clean_link):
    """Paired sets name the same clean frames, through one shared ../clean folder or each through
    its own clean/ copy (crt-dataset pair's layouts): one identity pair per frame either way."""
    sets = []
    for spec in ("water-drops", "centered-square"):
        out, rows = tmp_path / spec, []
        for ep in range(5):
            rel = f"reach-v3/ep{ep:06d}/corner2/000000.png"
            for root in (out / clean_link, out / "corrupted"):
                (root / rel).parent.mkdir(parents=True, exist_ok=True)
                Image.fromarray(np.full((32, 32, 3), ep * 20, np.uint8)).save(root / rel)
            rows.append({"task": "reach-v3", "episode": ep, "step": 0, "camera": "corner2",
                         "clean": f"{clean_link}/{rel}", "corrupted": f"corrupted/{rel}", "spec": spec})
        (out / "pairs.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")
        sets += ["--data", str(out)]
    run = tmp_path / "run"
    train(["--preset", "tiny", *sets, "--out", str(run), "--amp", "none", "--quiet", "--batch-size", "2",
           "--crop", "32", "--epochs", "1", "--mask-gate", "--identity-pairs"])
    config = json.loads((run / "config.json").read_text())
    assert config["train_pairs"] == 4 * 2 + 4  # 4 training episodes x 2 sets, + their 4 clean frames


@pytest.mark.parametrize("purpose", ["dev", "test"])
def test_crt_train_refuses_a_held_out_set(tiny_pairs, tmp_path, purpose):
    """A paired set whose clean set says purpose "dev" or "test" (crt-dataset --purpose) never trains."""
    import shutil

    from crt_models.config import TrainError

    held_out = tmp_path / "held-out"
    shutil.copytree(tiny_pairs[0], held_out)
    meta_path = held_out / "clean" / "meta.json"
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else {}
    meta_path.unlink(missing_ok=True)  # a hard link into the clean set: replace it, do not edit through it
    meta_path.write_text(json.dumps({**meta, "purpose": purpose}))
    with pytest.raises(TrainError, match=f"held-out {purpose} set"):
        train(["--preset", "tiny", *data_args([tiny_pairs[1], held_out]), "--out", str(tmp_path / "run"),
               "--amp", "none", "--quiet", "--epochs", "1"])
