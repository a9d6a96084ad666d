"""The restorer inside LeRobot: the Python twin gives crt-node's pixels, a policy with CrtRestoreStep
acts as it would behind crt-node, and ``crt-lerobot insert`` / ``remove`` round-trip a checkpoint."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conditions import until
from PIL import Image

from crt_bridge.bus import HopPublisher, LatestSubscriber, now_unix_ns, open_session
from crt_bridge.bus.frames import frame_images
from crt_bridge.bus.wire import ENCODING_RGB8, Frame, RestorationStatus
from crt_bridge.restore import cli
from crt_bridge.restore.contract import ContractError
from crt_bridge.restore.restorer import Detector, Generator, Restorer, read_model
from crt_bridge.vla.policy import Actor, load_policy

REPO = Path(__file__).resolve().parents[1]
FIXTURES = REPO / "services" / "crt-node" / "tests" / "fixtures"
POLICY = REPO / "sim-bridge" / "checkpoints" / "metaworld-pixel"
MODEL = REPO / "models" / "metaworld.onnx"
DETECTOR = REPO / "models" / "detector-metaworld.onnx"
STATUS_NAMES = {RestorationStatus.RESTORATION_STATUS_RESTORED: "RESTORED",
                RestorationStatus.RESTORATION_STATUS_PASSED_THROUGH: "PASSED_THROUGH",
                RestorationStatus.RESTORATION_STATUS_FAILED: "FAILED"}


def make_frame(step: int, images: dict[str, np.ndarray], task: str = "probe") -> Frame:
    frame = Frame(episode=1, step=step, seed=0, instruction="probe", task=task)
    frame.state.extend([0.0, 0.6, 0.2, 0.5])
    for camera, pixels in images.items():
        frame.images.add(camera=camera, width=pixels.shape[1], height=pixels.shape[0], encoding=ENCODING_RGB8,
                         data=np.ascontiguousarray(pixels).tobytes())
    return frame


def through_the_bus(session, publisher: HopPublisher, frames: list[Frame], taps: dict[str, LatestSubscriber]):
    """Each frame published in turn, and what every tapped key carried for its step."""
    seen: dict[str, list[Frame]] = {key: [] for key in taps}
    for frame in frames:
        publisher.publish(frame, now_unix_ns())
        for key, tap in taps.items():
            while True:
                received = tap.recv(timeout=30)
                assert received is not None, f"nothing on {key} for step {frame.step}"
                if received.message.step == frame.step:
                    seen[key].append(received.message)
                    break
    return seen


def crt_node(spawn, rust_bin, port: int, model: Path, *extra: str):
    return spawn(rust_bin("crt-node"), "--model", str(model), "--input", "test/in", "--output", "test/out",
                 "--threads", "1", "--zenoh-port", str(port), *extra)


CASES = {
    # A fixed 32x32 model: every other size is resized in and out (the bilinear port).
    "fixed-size, resized": ("invert-fixed32.onnx", "always", None, [(48, 64), (32, 32)]),
    # A real CRT generator with dynamic sides: 60x44 runs at 64x48, the nearest multiple of 8.
    "dynamic, multiple of 8": ("crt-tiny.onnx", "always", None, [(64, 64), (44, 60)]),
    "blend by the model's mask": ("invert-with-mask.onnx", "blend", None, [(40, 40), (24, 32)]),
    # detector-dark scores dark images 1 (restore) and bright ones 0 (pass through untouched).
    "detect gate": ("identity-dynamic.onnx", "detect", "detector-dark.onnx", [(32, 32), (32, 32)]),
}


@pytest.mark.parametrize("case", CASES)
def test_the_python_restorer_gives_crt_nodes_pixels_and_record(case, port, rust_bin, spawn):
    model_file, gate, detector_file, sizes = CASES[case]
    rng = np.random.default_rng(7)
    frames = []
    for step in range(3):
        images = {f"cam{i}": rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for i, (h, w) in enumerate(sizes)}
        if gate == "detect":
            images["cam0"] //= 8  # dark: the detector flags it
            images["cam1"] = images["cam1"] // 4 + 190  # bright: passed through
        frames.append(make_frame(step, images))
    extra = ["--gate", gate] + (["--detector", str(FIXTURES / detector_file)] if detector_file else [])
    node = crt_node(spawn, rust_bin, port, FIXTURES / model_file, *extra)
    session = open_session(port=port)
    try:
        taps = {"test/out": LatestSubscriber.frames(session, "test/out")}
        publisher = HopPublisher(session, "test/in", "py-source")
        assert publisher.wait_for_subscriber(20), f"crt-node never subscribed (exit {node.poll()})"
        rust = through_the_bus(session, publisher, frames, taps)["test/out"]
    finally:
        session.close()

    model, stem = read_model(FIXTURES / model_file)
    detector = Detector(read_model(FIXTURES / detector_file)[0], model_id="d") if detector_file else None
    restorer = Restorer(Generator(model, model_id=stem), detector, gate=gate)
    for sent, got in zip(frames, rust, strict=True):
        images = frame_images(sent)
        python, record = restorer.restore(list(images.values()), list(images))
        for camera, mine, theirs in zip(images, python, frame_images(got).values(), strict=True):
            assert mine.shape == theirs.shape, camera
            assert np.array_equal(mine, theirs), f"{camera}: {np.mean(mine != theirs):.2%} of values differ"
        wire = got.restoration
        assert record["mode"] == wire.mode and record["model_sha256"] == wire.model_sha256
        assert [i["status"] for i in record["images"]] == [STATUS_NAMES[i.status] for i in wire.images]
        for mine, theirs in zip(record["images"], wire.images, strict=True):
            if theirs.HasField("detector_score"):
                assert mine["detector_score"] == pytest.approx(theirs.detector_score, abs=1e-6)
                assert mine["detected_corruption"] == theirs.detected_corruption
            else:
                assert mine["detector_score"] is None
    if gate == "detect":  # the gate really split the frame, so the comparison covered both branches
        assert [i["status"] for i in record["images"]] == ["RESTORED", "PASSED_THROUGH"]
    else:
        assert not np.array_equal(python[0], images["cam0"]), "the model left the image as it was"


def with_threshold_metadata(tmp_path: Path, value: str) -> Path:
    """The detector-dark fixture with ``crt.detector.threshold`` = ``value`` in its metadata."""
    import onnx

    graph = onnx.load(str(FIXTURES / "detector-dark.onnx"))
    graph.metadata_props.add(key="crt.detector.threshold", value=value)
    path = tmp_path / f"detector-threshold-{value}.onnx"
    onnx.save(graph, str(path))
    return path


def test_the_detectors_calibrated_threshold_is_the_default_on_both_sides(port, rust_bin, spawn, tmp_path):
    from conditions import health

    detector = with_threshold_metadata(tmp_path, "0.75")
    node = crt_node(spawn, rust_bin, port, FIXTURES / "identity-dynamic.onnx", "--gate", "detect",
                    "--detector", str(detector))
    session = open_session(port=port)
    try:
        settings = health(session).settings
    finally:
        session.close()
    assert settings["threshold"] == "0.75", (settings, node.poll())
    generator = Generator(read_model(FIXTURES / "identity-dynamic.onnx")[0], model_id="m")
    gate = Detector(read_model(detector)[0], model_id="d")
    assert Restorer(generator, gate, gate="detect").threshold == 0.75
    assert Restorer(generator, gate, gate="detect", threshold=0.3).threshold == 0.3
    plain = Detector(read_model(FIXTURES / "detector-dark.onnx")[0], model_id="d")
    assert Restorer(generator, plain, gate="detect").threshold == 0.5


def test_a_detector_whose_threshold_is_not_a_probability_is_refused_on_both_sides(rust_bin, spawn, tmp_path, port):
    detector = with_threshold_metadata(tmp_path, "1.5")
    with pytest.raises(ContractError, match="crt.detector.threshold"):
        Detector(read_model(detector)[0], model_id="d")
    node = crt_node(spawn, rust_bin, port, FIXTURES / "identity-dynamic.onnx", "--gate", "detect",
                    "--detector", str(detector))
    _, stderr = node.communicate(timeout=60)
    assert node.returncode != 0 and "crt.detector.threshold" in stderr, stderr[-2000:]


def meta_world_frames(count: int) -> list[np.ndarray]:
    """Real Meta-World renders for the policy (120² crops of the committed gallery frame)."""
    frame = Image.open(REPO / "docs" / "gallery" / "frames" / "metaworld.png").convert("RGB")
    crops = []
    for index in range(count):
        offset = 12 * index
        crop = frame.crop((offset, offset, 480 - offset, 480 - offset))
        crops.append(np.asarray(crop.resize((120, 120), Image.BILINEAR), dtype=np.uint8))
    return crops


@pytest.fixture(scope="module")
def inserted(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("policy") / "with-crt"
    cli.insert(str(POLICY), out, model=MODEL)
    return out


def test_a_policy_with_the_step_acts_as_it_does_behind_crt_node(inserted, port, rust_bin, spawn):
    task = "metaworld/button-press-topdown-v3"
    frames = [make_frame(step, {"corner2": pixels}, task) for step, pixels in enumerate(meta_world_frames(4))]
    spawn(rust_bin("corrupt-node"), "--corruption", "horizontal-lines:0.5", "--seed", "3", "--zenoh-port", str(port))
    node = spawn(rust_bin("crt-node"), "--model", str(MODEL), "--threads", "1", "--zenoh-port", str(port))
    session = open_session(port=port)
    try:
        taps = {key: LatestSubscriber.frames(session, key) for key in ("robot/cam/corrupted", "robot/cam/restored")}
        publisher = HopPublisher(session, "robot/cam/raw", "py-source")
        assert publisher.wait_for_subscriber(20), "corrupt-node never subscribed"
        # Both nodes are up once a warm-up frame has come all the way through.
        warm_up = make_frame(10_000, {"corner2": meta_world_frames(1)[0]}, task)

        def came_through() -> bool:
            publisher.publish(warm_up, now_unix_ns())
            received = taps["robot/cam/restored"].recv(timeout=1)
            return received is not None and received.message.step == warm_up.step

        until(came_through, "a frame through corrupt-node and crt-node", patience=60)
        seen = through_the_bus(session, publisher, frames, taps)
    finally:
        session.close()
    assert node.poll() is None

    plain = Actor(load_policy(str(POLICY)))
    with_step = Actor(load_policy(str(inserted)))
    gaps, restoration_moved = [], []
    for corrupted, restored in zip(seen["robot/cam/corrupted"], seen["robot/cam/restored"], strict=True):
        state = list(corrupted.state)
        behind_node = plain.first_action(task, "", frame_images(restored), state)
        in_process = with_step.first_action(task, "", frame_images(corrupted), state)
        unrestored = plain.first_action(task, "", frame_images(corrupted), state)
        gaps.append(float(np.max(np.abs(behind_node - in_process))))
        restoration_moved.append(float(np.max(np.abs(behind_node - unrestored))))
    assert max(gaps) <= 1e-4, f"in-process vs bus action gaps {gaps}"
    # The comparison means something: restoring changes the policy's action on these frames.
    assert min(restoration_moved) > 1e-3, restoration_moved


def test_insert_load_act_remove_round_trip(inserted, tmp_path):
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import make_pre_post_processors

    import crt_bridge.vla.pixel_policy  # noqa: F401 - registers crt_pixel with LeRobot

    config = PreTrainedConfig.from_pretrained(str(inserted))
    preprocessor, _ = make_pre_post_processors(config, pretrained_path=str(inserted))
    names = [type(step).__name__ for step in preprocessor.steps]
    assert names.index("CrtRestoreStep") == names.index("NormalizerProcessorStep") - 1
    assert names.index("CrtRestoreStep") > names.index("DeviceProcessorStep")

    # It restores: the preprocessor's image differs from the input, and says what it did.
    image = torch.from_numpy(meta_world_frames(1)[0].transpose(2, 0, 1).astype(np.float32) / 255.0)
    transition = preprocessor.to_transition({"observation.images.corner2": image,
                                             "observation.state": torch.zeros(4)})
    out = preprocessor._forward(transition)
    record = out["complementary_data"]["crt_restoration"]
    assert record["model_sha256"] == json.loads((inserted / cli.PREPROCESSOR).read_text())["steps"][2][
        "config"]["model_sha256"]
    assert [i["status"] for i in record["images"]] == ["RESTORED"] and record["elapsed_ms"] > 0
    assert not torch.equal(out["observation"]["observation.images.corner2"][0], image)

    # Act with it, through LeRobot's own loader.
    action = Actor(load_policy(str(inserted))).first_action("metaworld/button-press-topdown-v3", "",
                                                            {"corner2": meta_world_frames(1)[0]}, [0, 0.6, 0.2, 0.5])
    assert action.shape == (4,) and np.all(np.isfinite(action))

    # Remove: every file is what it was before the insert.
    removed = tmp_path / "removed"
    assert cli.main(["remove", "--policy.path", str(inserted), "--out", str(removed)]) == 0
    before = sorted(p.relative_to(POLICY) for p in POLICY.rglob("*") if p.is_file())
    after = sorted(p.relative_to(removed) for p in removed.rglob("*") if p.is_file())
    assert before == after
    for name in before:
        assert (POLICY / name).read_bytes() == (removed / name).read_bytes(), name
    # Inserting twice is refused; so is removing from a policy that has no step.
    with pytest.raises(cli.InsertError, match="already has a CrtRestoreStep"):
        cli.insert(str(inserted), tmp_path / "twice", model=MODEL)
    with pytest.raises(cli.InsertError, match="no CrtRestoreStep"):
        cli.remove(removed)


LEROBOT_ONLY = """
import sys, numpy as np, torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.factory import get_policy_class, make_pre_post_processors
from lerobot.utils.import_utils import register_third_party_plugins
register_third_party_plugins()  # what lerobot-eval does first: imports lerobot_policy_crt
path = sys.argv[1]
config = PreTrainedConfig.from_pretrained(path)
policy = get_policy_class(config.type).from_pretrained(path, config=config)
pre, post = make_pre_post_processors(config, pretrained_path=path)
image = torch.from_numpy(np.load(sys.argv[2])).permute(2, 0, 1).float() / 255.0
batch = pre({"observation.images.corner2": image, "observation.state": torch.tensor([0.0, 0.6, 0.2, 0.5])})
with torch.inference_mode():
    action = post(policy.select_action(batch))
print(type(pre.steps[2]).__module__, batch["crt_restoration"]["images"][0]["status"], action.flatten().tolist())
"""


def test_lerobot_alone_loads_the_inserted_policy(inserted, tmp_path):
    """A fresh interpreter that imports only LeRobot, as lerobot-eval does: the plugin distribution
    registers crt_pixel, the class-path entry brings in CrtRestoreStep, and it acts like we do."""
    frame = meta_world_frames(1)[0]
    np.save(tmp_path / "frame.npy", frame)
    done = subprocess.run([sys.executable, "-c", LEROBOT_ONLY, str(inserted), str(tmp_path / "frame.npy")],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    module, status, action = done.stdout.strip().splitlines()[-1].split(" ", 2)
    assert (module, status) == ("crt_bridge.restore.step", "RESTORED")
    ours = Actor(load_policy(str(inserted))).first_action("metaworld/button-press-topdown-v3", "",
                                                          {"corner2": frame}, [0.0, 0.6, 0.2, 0.5])
    np.testing.assert_allclose(json.loads(action), ours, atol=1e-6)


def test_the_saved_pipeline_holds_no_pickle(inserted):
    from safetensors import safe_open

    for path in (p for p in inserted.rglob("*") if p.is_file()):
        head = path.read_bytes()[:4]
        # A pickle starts with its protocol opcode (0x80), torch.save's zip with PK.
        assert not head.startswith((b"\x80", b"PK\x03\x04")), f"{path} looks like a pickle"
        assert path.suffix not in {".pt", ".pth", ".bin", ".pkl", ".ckpt"}, path
    for path in inserted.glob("*.safetensors"):
        with safe_open(str(path), framework="pt") as handle:  # refuses anything that is not safetensors
            assert list(handle.keys())
    entry = next(e for e in json.loads((inserted / cli.PREPROCESSOR).read_text())["steps"] if "class" in e)
    assert set(entry) == {"class", "config", "state_file"}
    assert all(isinstance(v, (str, int, float, type(None))) for v in entry["config"].values() if v is not None)
    with safe_open(str(inserted / entry["state_file"]), framework="pt") as handle:
        model = handle.get_tensor("model_onnx")
    assert model.dtype == torch.uint8 and model.numpy().tobytes() == MODEL.read_bytes()


def test_a_model_that_breaks_the_contract_is_refused_at_load(inserted, tmp_path):
    from lerobot.processor import PolicyProcessorPipeline

    with pytest.raises(ContractError, match="rank 2"):
        cli.insert(str(POLICY), tmp_path / "bad", model=FIXTURES / "wrong-rank.onnx")
    assert not (tmp_path / "bad").exists(), "a refused insert must leave nothing behind"
    assert cli.main(["insert", "--policy.path", str(POLICY), "--model", str(FIXTURES / "wrong-rank.onnx"),
                     "--out", str(tmp_path / "bad")]) == 2
    with pytest.raises(ValueError, match="needs a detector"):
        cli.insert(str(POLICY), tmp_path / "gated", model=MODEL, gate="detect")

    # A checkpoint whose state file was swapped for another model is refused when LeRobot loads it,
    # with the reason: first the pinned hash, then (with the pin rewritten) the contract itself.
    from safetensors.torch import save_file

    tampered = tmp_path / "tampered"
    shutil.copytree(inserted, tampered)
    wrong = (FIXTURES / "wrong-rank.onnx").read_bytes()
    save_file({"model_onnx": torch.frombuffer(bytearray(wrong), dtype=torch.uint8)}, str(tampered / cli.STATE_FILE))
    with pytest.raises(ContractError, match="sha256"):
        PolicyProcessorPipeline.from_pretrained(str(tampered), config_filename=cli.PREPROCESSOR)
    pipeline = json.loads((tampered / cli.PREPROCESSOR).read_text())
    ours = next(e for e in pipeline["steps"] if "class" in e)
    ours["config"]["model_sha256"] = ""
    (tampered / cli.PREPROCESSOR).write_text(json.dumps(pipeline))
    with pytest.raises(ContractError, match="rank 2"):
        PolicyProcessorPipeline.from_pretrained(str(tampered), config_filename=cli.PREPROCESSOR)
