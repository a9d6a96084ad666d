"""The ONNX contract crt-node checks at start-up, checked the same way in Python.

A generator: one input ``float32 [N, 3, H, W]`` with a dynamic N and either both spatial sides
fixed or both dynamic (then frames run at the nearest multiple of metadata ``crt.hw_multiple_of``);
one output (or one called ``restored``) of the same layout; optionally an output ``mask``
``[N, 1, H, W]`` for the ``blend`` gate; nothing else. A detector: the same input; an output
``score`` ``[N]`` or ``[N, 1]``; optionally ``kind_logits`` ``[N, K]`` with the K names in metadata
``crt.detector.kinds``; optionally its calibrated threshold in metadata ``crt.detector.threshold``.
The rules mirror ``services/crt-node/src/{onnx,model,detector}.rs``; the tests hold both to the same
fixture files.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass


class ContractError(ValueError):
    """The model does not fit the contract; the message says how."""


@dataclass(frozen=True)
class InputSize:
    """Fixed (``height``, ``width``) or dynamic in multiples of ``patch``."""

    height: int | None = None
    width: int | None = None
    patch: int = 1

    @property
    def fixed(self) -> bool:
        return self.height is not None

    def run_size(self, height: int, width: int) -> tuple[int, int]:
        """The size an image of ``height`` × ``width`` runs at (crt-node's ``InputSize::run_size``)."""
        if self.fixed:
            return self.height, self.width

        def fit(side: int) -> int:
            return max(((side + self.patch // 2) // self.patch) * self.patch, self.patch)

        return fit(height), fit(width)


def sha256_hex(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def session(model: bytes, *, threads: int, what: str):
    """An ONNX Runtime CPU session with crt-node's options (all graph optimisations, no spinning)."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.add_session_config_entry("session.intra_op.allow_spinning", "0")
    try:
        return ort.InferenceSession(model, sess_options=options, providers=["CPUExecutionProvider"])
    except Exception as err:  # noqa: BLE001 - onnxruntime raises several kinds
        raise ContractError(f"the {what} is not a loadable ONNX model: {err}") from err


def metadata(sess, key: str) -> str | None:
    return sess.get_modelmeta().custom_metadata_map.get(key)


def _dims(outlet) -> list[int]:
    """Shape with dynamic sides as -1; refuses anything but float32."""
    if outlet.type != "tensor(float)":
        raise ContractError(f"{outlet.name!r} is {outlet.type}; expected float32")
    return [d if isinstance(d, int) and d > 0 else -1 for d in outlet.shape]


def _image_dims(outlet) -> list[int]:
    dims = _dims(outlet)
    if len(dims) != 4:
        raise ContractError(f"{outlet.name!r} has rank {len(dims)} ({dims}); expected 4: [N, 3, H, W]")
    if dims[1] != 3:
        raise ContractError(f"{outlet.name!r} has {dims[1]} channels ({dims}); expected 3 (RGB) in NCHW layout")
    return dims


def image_input(sess) -> tuple[str, InputSize]:
    inputs = sess.get_inputs()
    if len(inputs) != 1:
        raise ContractError(f"expected exactly one input, found {len(inputs)}")
    (outlet,) = inputs
    dims = _image_dims(outlet)
    if dims[0] > 0:
        raise ContractError(f"input {outlet.name!r} has a fixed batch of {dims[0]}; the batch must be dynamic")
    if dims[2] > 0 and dims[3] > 0:
        return outlet.name, InputSize(height=dims[2], width=dims[3])
    if dims[2] > 0 or dims[3] > 0:
        raise ContractError(f"input {outlet.name!r} fixes one spatial side but not the other: {dims}")
    try:
        patch = int(metadata(sess, "crt.hw_multiple_of") or 1)
    except ValueError:
        patch = 1
    return outlet.name, InputSize(patch=max(patch, 1))


@dataclass(frozen=True)
class GeneratorIO:
    input: str
    size: InputSize
    restored: str
    mask: str | None


def check_generator(sess) -> GeneratorIO:
    input_name, size = image_input(sess)
    outputs = sess.get_outputs()
    if len(outputs) == 1:
        restored = outputs[0]
    else:
        named = [o for o in outputs if o.name == "restored"]
        if not named:
            raise ContractError(f"{len(outputs)} outputs {[o.name for o in outputs]} and none is called \"restored\"")
        restored = named[0]
    dims = _image_dims(restored)
    if size.fixed and dims[2] > 0 and (dims[2], dims[3]) != (size.height, size.width):
        raise ContractError(f"output {restored.name!r} is {dims[2]}x{dims[3]}, input is {size.height}x{size.width}")
    mask = next((o for o in outputs if o.name == "mask"), None)
    if mask is not None:
        mask_dims = _dims(mask)
        if len(mask_dims) != 4 or mask_dims[1] != 1:
            raise ContractError(f"mask output has dims {mask_dims}; expected [N, 1, H, W]")
    if len(outputs) - 1 - (mask is not None) > 0:
        raise ContractError(f"unexpected outputs {[o.name for o in outputs]}: expected \"restored\" and "
                            "optionally \"mask\"")
    return GeneratorIO(input_name, size, restored.name, mask.name if mask is not None else None)


@dataclass(frozen=True)
class DetectorIO:
    input: str
    size: InputSize
    kinds: tuple[str, ...]
    # Metadata crt.detector.threshold: the threshold calibrated on held-out scenes, if any.
    calibrated_threshold: float | None = None


def calibrated_threshold(text: str | None) -> float | None:
    """Metadata ``crt.detector.threshold``: absent is fine, anything but a number in [0, 1] is refused."""
    if text is None:
        return None
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0.0 <= value <= 1.0:
        raise ContractError(f"metadata crt.detector.threshold must be a number in [0, 1], not {text!r}")
    return value


def check_detector(sess) -> DetectorIO:
    input_name, size = image_input(sess)
    outputs = {o.name: o for o in sess.get_outputs()}
    if "score" not in outputs:
        raise ContractError("no output called \"score\"")
    dims = _dims(outputs["score"])
    if not (len(dims) == 1 or (len(dims) == 2 and dims[1] == 1)):
        raise ContractError(f"output \"score\" has dims {dims}; expected [N] or [N, 1]")
    kinds: tuple[str, ...] = ()
    if "kind_logits" in outputs:
        if len(_dims(outputs["kind_logits"])) != 2:
            raise ContractError(f"output \"kind_logits\" has dims {_dims(outputs['kind_logits'])}; expected [N, K]")
        names = metadata(sess, "crt.detector.kinds")
        if not names:
            raise ContractError("output kind_logits needs metadata crt.detector.kinds")
        kinds = tuple(names.split(","))
    return DetectorIO(input_name, size, kinds, calibrated_threshold(metadata(sess, "crt.detector.threshold")))
