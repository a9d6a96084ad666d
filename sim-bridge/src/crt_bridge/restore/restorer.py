"""crt-node's restorer in Python: a frame's images through a gate, a model and a detector.

Gates, as in ``services/crt-node/src/restorer.rs``: ``always`` restores every image; ``detect`` runs
the detector first and passes the images it scores below the threshold through untouched, bit for
bit; ``blend`` keeps the model's output only where its own mask says the image is corrupted. Images
that run at the same size go through the model as one batch. A failed inference leaves its images
as they came, marked ``FAILED``; a failed detector restores (the safe side) and records no score.
Images are RGB8 ``(H, W, 3)``, the wire's format; the record has the wire's field names.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from crt_bridge.restore import contract
from crt_bridge.restore.pixels import F32, chw_to_rgb8, resize_rgb8, rgb8_to_chw

log = logging.getLogger(__name__)

GATES = ("always", "detect", "blend")
RESTORED, PASSED_THROUGH, FAILED = "RESTORED", "PASSED_THROUGH", "FAILED"
# The detect gate's threshold when neither the caller nor the detector's metadata gives one.
DEFAULT_THRESHOLD = 0.5


def _load(model: bytes, model_id: str, threads: int, what: str, contract_name: str, check):
    """(sha256, session, checked I/O, id) of an ONNX file, or a ContractError that says what is off."""
    session = contract.session(model, threads=threads, what=what)
    try:
        io = check(session)
    except contract.ContractError as err:
        raise contract.ContractError(f"{what} {model_id} does not fit the {contract_name} contract: {err}") from err
    return contract.sha256_hex(model), session, io, contract.metadata(session, "crt.model_id") or model_id


class Generator:
    """A CRT generator checked against the contract; ``run`` maps a batch to (restored, mask)."""

    def __init__(self, model: bytes, *, model_id: str, threads: int = 1):
        self.sha256, self.session, self.io, self.id = _load(model, model_id, threads, "model",
                                                            "restoration", contract.check_generator)

    @property
    def has_mask(self) -> bool:
        return self.io.mask is not None

    def run(self, batch: np.ndarray, *, with_mask: bool) -> tuple[np.ndarray, np.ndarray | None]:
        names = [self.io.restored] + ([self.io.mask] if with_mask else [])
        outputs = self.session.run(names, {self.io.input: batch})
        restored = np.asarray(outputs[0], dtype=F32)
        if restored.shape != batch.shape:
            raise RuntimeError(f"model returned shape {list(restored.shape)}, expected {list(batch.shape)}")
        mask = None
        if with_mask:
            mask = np.asarray(outputs[1], dtype=F32)
            want = (batch.shape[0], 1, *batch.shape[2:])
            if mask.shape != want:
                raise RuntimeError(f"model returned a mask of shape {list(mask.shape)}, expected {list(want)}")
        return restored, mask


@dataclass
class Detection:
    score: float
    kind: str | None


class Detector:
    """The detect gate's classifier; ``run`` scores a batch (NaN counts as corrupted)."""

    def __init__(self, model: bytes, *, model_id: str, threads: int = 1):
        self.sha256, self.session, self.io, self.id = _load(model, model_id, threads, "detector", "detector",
                                                            contract.check_detector)

    def run(self, batch: np.ndarray) -> list[Detection]:
        names = ["score"] + (["kind_logits"] if self.io.kinds else [])
        outputs = self.session.run(names, {self.io.input: batch})
        scores = np.asarray(outputs[0], dtype=F32).reshape(-1)
        if scores.size != batch.shape[0]:
            raise RuntimeError(f"detector returned {scores.size} scores for {batch.shape[0]} images")
        kinds: list[str | None] = [None] * batch.shape[0]
        if self.io.kinds:
            logits = np.asarray(outputs[1], dtype=F32).reshape(batch.shape[0], -1)
            if logits.shape[1] != len(self.io.kinds):
                raise RuntimeError(f"detector returned {logits.shape[1]} kind logits for {len(self.io.kinds)} kinds")
            kinds = [self.io.kinds[int(np.argmax(row))] for row in logits]
        return [Detection(1.0 if np.isnan(s) else float(np.clip(s, 0.0, 1.0)), k)
                for s, k in zip(scores, kinds, strict=True)]


def read_model(path: str | Path) -> tuple[bytes, str]:
    """A model file's bytes and its id (the file stem, unless its metadata names one)."""
    path = Path(path)
    try:
        return path.read_bytes(), path.stem
    except OSError as err:
        raise contract.ContractError(f"cannot read {path}: {err}") from err


def detect_threshold(detector_path: str | Path) -> float:
    """The threshold the detect gate uses for this detector by default (crt-node's rule): its
    calibrated one (metadata ``crt.detector.threshold``), else 0.5."""
    detector = Detector(read_model(detector_path)[0], model_id="detector")
    calibrated = detector.io.calibrated_threshold
    return calibrated if calibrated is not None else DEFAULT_THRESHOLD


class Restorer:
    """Restores lists of RGB8 images and says, per image, what it did."""

    def __init__(self, generator: Generator, detector: Detector | None = None, *, gate: str = "always",
                 threshold: float | None = None):
        """``threshold`` (gate ``detect``): default the detector's calibrated one, else 0.5, as crt-node."""
        if gate not in GATES:
            raise ValueError(f"unknown gate {gate!r}: expected one of {', '.join(GATES)}")
        if gate == "detect" and detector is None:
            raise ValueError("gate 'detect' needs a detector model")
        if threshold is None:
            calibrated = detector.io.calibrated_threshold if detector is not None else None
            threshold = calibrated if calibrated is not None else DEFAULT_THRESHOLD
        if gate == "detect" and not 0.0 <= threshold <= 1.0:
            raise ValueError(f"threshold {threshold} is outside [0, 1]")
        if gate == "blend" and not generator.has_mask:
            raise ValueError(f"gate 'blend' needs a model with a \"mask\" output; {generator.id} has none")
        self.generator, self.detector, self.gate, self.threshold = generator, detector, gate, threshold

    def restore(self, images: list[np.ndarray], cameras: list[str]) -> tuple[list[np.ndarray], dict]:
        """The restored images (new arrays; the inputs are not touched) and the restoration record."""
        out = [image for image in images]
        detections = self._detect(images)
        statuses = [FAILED] * len(images)
        to_restore = []
        for index, detection in enumerate(detections):
            if self.gate == "detect" and detection is not None and detection.score < self.threshold:
                statuses[index] = PASSED_THROUGH
            else:
                to_restore.append(index)
        for size, group in _groups(images, to_restore, self.generator.io.size):
            try:
                restored = self._run_group(images, group, size)
            except Exception as err:  # noqa: BLE001 - any inference failure leaves the images as they came
                log.warning("inference failed, passing %d images on unrestored: %s", len(group), err)
                continue
            for index, image in zip(group, restored, strict=True):
                out[index], statuses[index] = image, RESTORED
        record = {
            "model_id": self.generator.id, "model_sha256": self.generator.sha256, "mode": self.gate,
            "images": [{"camera": camera, "status": status,
                        "detector_score": None if detection is None else detection.score,
                        "detected_corruption": None if detection is None else detection.kind}
                       for camera, status, detection in zip(cameras, statuses, detections, strict=True)],
        }
        return out, record

    def _detect(self, images: list[np.ndarray]) -> list[Detection | None]:
        detections: list[Detection | None] = [None] * len(images)
        if self.gate != "detect":
            return detections
        for size, group in _groups(images, list(range(len(images))), self.detector.io.size):
            try:
                verdicts = self.detector.run(_batch(images, group, size))
            except Exception as err:  # noqa: BLE001 - a failed detector restores, the safe side
                log.warning("detector failed, restoring these %d images: %s", len(group), err)
                continue
            for index, verdict in zip(group, verdicts, strict=True):
                detections[index] = verdict
        return detections

    def _run_group(self, images: list[np.ndarray], group: list[int], size: tuple[int, int]) -> list[np.ndarray]:
        batch = _batch(images, group, size)
        blend = self.gate == "blend"
        restored, mask = self.generator.run(batch, with_mask=blend)
        if blend:
            mask = np.clip(np.nan_to_num(mask, nan=1.0), F32(0.0), F32(1.0))
            restored = mask * restored + (F32(1.0) - mask) * batch
        results = []
        for slot, index in enumerate(group):
            image = chw_to_rgb8(restored[slot])
            height, width = images[index].shape[:2]
            results.append(image if image.shape[:2] == (height, width) else resize_rgb8(image, height, width))
        return results


def _batch(images: list[np.ndarray], group: list[int], size: tuple[int, int]) -> np.ndarray:
    """``images[group]`` as one float32 NCHW batch at ``size`` (resized where they are not)."""
    height, width = size
    return np.stack([rgb8_to_chw(images[i] if images[i].shape[:2] == size else resize_rgb8(images[i], height, width))
                     for i in group])


def _groups(images: list[np.ndarray], indices: list[int], size: contract.InputSize) -> list[tuple[tuple, list]]:
    """``indices`` grouped by the size each image runs at, in order of first appearance."""
    groups: dict[tuple[int, int], list[int]] = {}
    for index in indices:
        height, width = images[index].shape[:2]
        groups.setdefault(size.run_size(height, width), []).append(index)
    return list(groups.items())
