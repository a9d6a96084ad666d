"""``CrtRestoreStep``: crt-node's restoration as a LeRobot observation processor step.

It sits in a saved policy's ``policy_preprocessor.json`` as a ``"class"`` entry, which LeRobot
imports on load, so any policy (SmolVLA, pi0.5, ACT, ours) restores its camera images in-process
with nothing but ``pip install crt-bridge[lerobot]``: no fork, no registry, no network.

- **Where**: after the batch and device steps, before normalisation: images arrive as float32
  ``[B, 3, H, W]`` in [0, 1], the policy's convention, and leave the same way.
- **What**: exactly what crt-node does (:mod:`crt_bridge.restore.restorer`), images taken to 8-bit
  RGB and back as on the wire, so the policy sees the pixels it would see behind crt-node.
- **Record**: per image what happened (restored, passed through, failed; the detector's score),
  in the transition's complementary data under ``crt_restoration``, with the time it took.
- **State**: the model file itself. ``state_dict`` holds the ONNX bytes (and the detector's) as
  uint8 tensors, which LeRobot saves as safetensors beside the JSON and loads back from the
  checkpoint folder or the hub; the config pins their sha256 and a mismatch is refused at load.
  No path is saved, so the checkpoint can move.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from lerobot.processor import ObservationProcessorStep, TransitionKey

from crt_bridge.restore import contract
from crt_bridge.restore.pixels import F32, chw_to_rgb8
from crt_bridge.restore.restorer import Detector, Generator, Restorer, read_model

IMAGE_PREFIX = "observation.images."
RECORD_KEY = "crt_restoration"
CLASS_PATH = "crt_bridge.restore.step.CrtRestoreStep"


class StepNotReady(RuntimeError):
    """The step was built from a config and its state (the model) never came."""


@dataclass
class CrtRestoreStep(ObservationProcessorStep):
    """Restores the policy's camera images with a CRT ONNX model (see the module docstring).

    Build it with ``model_path`` (and ``detector_path`` for ``gate="detect"``); LeRobot rebuilds it
    from the saved config and then loads the model from the step's state file.
    """

    model_sha256: str = ""
    model_id: str = ""
    gate: str = "always"
    # None: the detector's calibrated threshold, else 0.5 (crt-node's rule); saved resolved.
    threshold: float | None = None
    detector_sha256: str | None = None
    detector_id: str | None = None
    # The observation keys to restore; None restores every observation.images.* key.
    image_keys: list[str] | None = None
    threads: int = 1
    # Only to build the step from files; never saved (the bytes travel in the state file).
    model_path: str | None = None
    detector_path: str | None = None
    _model: bytes | None = field(default=None, init=False, repr=False)
    _detector: bytes | None = field(default=None, init=False, repr=False)
    _restorer: Restorer | None = field(default=None, init=False, repr=False)
    _record: dict | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.gate not in ("always", "detect", "blend"):
            raise ValueError(f"unknown gate {self.gate!r}: expected always, detect or blend")
        if self.model_path is not None:
            model, stem = read_model(self.model_path)
            detector, detector_stem = read_model(self.detector_path) if self.detector_path else (None, None)
            self.model_id = self.model_id or stem
            self.detector_id = self.detector_id or detector_stem
            self._build(model, detector)

    # -- the model ------------------------------------------------------------------------------

    def _build(self, model: bytes, detector: bytes | None) -> None:
        """Checks the files against the config's pins and the contract, then builds the restorer."""
        for what, data, pinned in (("model", model, self.model_sha256), ("detector", detector, self.detector_sha256)):
            if data is not None and pinned and contract.sha256_hex(data) != pinned:
                raise contract.ContractError(f"the {what} has sha256 {contract.sha256_hex(data)}, the step's config "
                                             f"pins {pinned}: the checkpoint's state file is not the one it was "
                                             "saved with")
        if self.gate == "detect" and detector is None:
            raise ValueError("gate 'detect' needs a detector (detector_path, or a detector in the state file)")
        generator = Generator(model, model_id=self.model_id, threads=self.threads)
        gate_detector = Detector(detector, model_id=self.detector_id or "detector", threads=self.threads) \
            if detector is not None else None
        self._restorer = Restorer(generator, gate_detector, gate=self.gate, threshold=self.threshold)
        self.threshold = self._restorer.threshold
        self._model, self._detector = model, detector
        self.model_sha256 = generator.sha256
        self.model_id = generator.id
        if gate_detector is not None:
            self.detector_sha256, self.detector_id = gate_detector.sha256, gate_detector.id

    def get_config(self) -> dict[str, Any]:
        return {"model_sha256": self.model_sha256, "model_id": self.model_id, "gate": self.gate,
                "threshold": self.threshold, "detector_sha256": self.detector_sha256,
                "detector_id": self.detector_id, "image_keys": self.image_keys, "threads": self.threads}

    def state_dict(self) -> dict[str, torch.Tensor]:
        if self._model is None:
            return {}
        state = {"model_onnx": torch.frombuffer(bytearray(self._model), dtype=torch.uint8)}
        if self._detector is not None:
            state["detector_onnx"] = torch.frombuffer(bytearray(self._detector), dtype=torch.uint8)
        return state

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        if "model_onnx" not in state:
            raise StepNotReady(f"the step's state has no model_onnx (keys: {sorted(state)})")
        as_bytes = lambda tensor: tensor.to(torch.uint8).contiguous().numpy().tobytes()  # noqa: E731
        detector = state.get("detector_onnx")
        self._build(as_bytes(state["model_onnx"]), as_bytes(detector) if detector is not None else None)

    # -- the transition -------------------------------------------------------------------------

    def __call__(self, transition):
        started = time.perf_counter()
        self._record = None
        out = super().__call__(transition)
        if self._record is not None:
            self._record["elapsed_ms"] = 1e3 * (time.perf_counter() - started)
            complementary = dict(out.get(TransitionKey.COMPLEMENTARY_DATA) or {})
            complementary[RECORD_KEY] = self._record
            out[TransitionKey.COMPLEMENTARY_DATA] = complementary
        return out

    def observation(self, observation: dict[str, Any]) -> dict[str, Any]:
        if self._restorer is None:
            raise StepNotReady("CrtRestoreStep has no model: build it with model_path, or load it with its "
                               "state file (policy_preprocessor_*.safetensors) beside the pipeline's JSON")
        keys = self.image_keys or sorted(k for k in observation if k.startswith(IMAGE_PREFIX))
        missing = [k for k in keys if k not in observation]
        if missing:
            raise KeyError(f"CrtRestoreStep: the observation has no {missing} (it has {sorted(observation)})")
        images, cameras, where = [], [], []
        for key in keys:
            batch = _as_batch(key, observation[key])
            for index in range(batch.shape[0]):
                images.append(_to_rgb8(batch[index]))
                cameras.append(key if batch.shape[0] == 1 else f"{key}[{index}]")
                where.append((key, index))
        restored, self._record = self._restorer.restore(images, cameras)
        out = dict(observation)
        for key in keys:
            original = observation[key]
            planes = [_to_chw(image) for image, (k, _) in zip(restored, where, strict=True) if k == key]
            tensor = torch.from_numpy(np.stack(planes)).reshape(original.shape)
            out[key] = tensor.to(device=original.device, dtype=original.dtype)
        return out

    def transform_features(self, features):
        return features  # same keys, shapes and types out as in


def _as_batch(key: str, value) -> torch.Tensor:
    if not isinstance(value, torch.Tensor) or not value.is_floating_point():
        raise TypeError(f"CrtRestoreStep: {key} is {type(value).__name__} "
                        f"{getattr(value, 'dtype', '')}; expected a float tensor in [0, 1] (the policy's convention)")
    if value.ndim == 3:
        value = value.unsqueeze(0)
    if value.ndim != 4 or value.shape[1] != 3:
        raise ValueError(f"CrtRestoreStep: {key} has shape {list(value.shape)}; expected [B, 3, H, W] or [3, H, W]")
    return value


def _to_rgb8(chw: torch.Tensor) -> np.ndarray:
    """float [0, 1] (3, H, W) -> uint8 (H, W, 3); exact for images that came from 8 bits."""
    return chw_to_rgb8(chw.detach().to("cpu", torch.float32).numpy())


def _to_chw(image: np.ndarray) -> np.ndarray:
    return image.transpose(2, 0, 1).astype(F32) / F32(255.0)
