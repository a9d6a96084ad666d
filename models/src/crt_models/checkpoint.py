"""Safetensors checkpoints (no pickle): tensors in the file, config and training state as JSON metadata.

A checkpoint file holds `generator.*` tensors and, for training checkpoints, `discriminator.*`,
`opt_g.*` / `opt_d.*` optimizer state tensors. The metadata (str -> str) holds `config`
(generator config JSON), `preset`, and `state` (epoch, step, RNG seeds, optimizer scalars).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file

from .generator import build_generator, config_from_dict


def weights_sha256(state: dict[str, torch.Tensor]) -> str:
    """A hash of the weights that does not depend on file layout: names and raw bytes, sorted."""
    h = hashlib.sha256()
    for name in sorted(state):
        t = state[name].detach().to("cpu").contiguous()
        h.update(name.encode())
        h.update(str(tuple(t.shape)).encode())
        h.update(str(t.dtype).encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def _flatten_optimizer(prefix: str, opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    sd = opt.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict = {"param_groups": sd["param_groups"], "state": {}}
    for pid, st in sd["state"].items():
        scalars["state"][str(pid)] = {}
        for k, v in st.items():
            if torch.is_tensor(v):
                tensors[f"{prefix}.{pid}.{k}"] = v.detach().cpu().contiguous()
            else:
                scalars["state"][str(pid)][k] = v
    return tensors, scalars


def _unflatten_optimizer(prefix: str, tensors: dict[str, torch.Tensor], scalars: dict) -> dict:
    state: dict = {}
    for pid, st in scalars["state"].items():
        state[int(pid)] = dict(st)
    for name, t in tensors.items():
        if not name.startswith(prefix + "."):
            continue
        _, pid, key = name.split(".", 2)
        state.setdefault(int(pid), {})[key] = t
    return {"state": state, "param_groups": scalars["param_groups"]}


def save_checkpoint(path: str | Path, generator: torch.nn.Module, *, preset: str, discriminator=None,
                    opt_g=None, opt_d=None, state: dict | None = None, extra: dict | None = None) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {f"generator.{k}": v.detach().cpu().contiguous() for k, v in generator.state_dict().items()}
    meta = {"config": json.dumps(generator.cfg.to_dict()), "preset": preset, "format": "crt-checkpoint/1"}
    if discriminator is not None:
        tensors.update({f"discriminator.{k}": v.detach().cpu().contiguous()
                        for k, v in discriminator.state_dict().items()})
        meta["discriminator_config"] = json.dumps(discriminator.cfg.to_dict())
    opt_meta = {}
    for name, opt in (("opt_g", opt_g), ("opt_d", opt_d)):
        if opt is not None:
            t, s = _flatten_optimizer(name, opt)
            tensors.update(t)
            opt_meta[name] = s
    meta["optimizers"] = json.dumps(opt_meta)
    meta["state"] = json.dumps(state or {})
    meta["extra"] = json.dumps(extra or {})
    tmp = path.with_suffix(path.suffix + ".tmp")
    save_file(tensors, str(tmp), metadata=meta)
    tmp.replace(path)  # atomic: a killed run never leaves a half-written checkpoint


def read_metadata(path: str | Path) -> dict[str, str]:
    with safe_open(str(path), framework="pt") as f:
        return dict(f.metadata() or {})


def load_generator(path: str | Path) -> tuple[torch.nn.Module, dict]:
    """The generator of a checkpoint (training or weights-only; either family) and its metadata."""
    meta = read_metadata(path)
    cfg = config_from_dict(json.loads(meta["config"]))
    tensors = load_file(str(path))
    model = build_generator(cfg)
    model.load_state_dict({k[len("generator."):]: v for k, v in tensors.items() if k.startswith("generator.")})
    return model.eval(), meta


def load_training_state(path: str | Path, generator, discriminator, opt_g, opt_d) -> dict:
    """Restores models and optimizers in place; returns the saved `state` dict."""
    meta = read_metadata(path)
    tensors = load_file(str(path))
    generator.load_state_dict({k[10:]: v for k, v in tensors.items() if k.startswith("generator.")})
    discriminator.load_state_dict({k[14:]: v for k, v in tensors.items() if k.startswith("discriminator.")})
    opts = json.loads(meta.get("optimizers", "{}"))
    if "opt_g" in opts:
        opt_g.load_state_dict(_unflatten_optimizer("opt_g", tensors, opts["opt_g"]))
    if "opt_d" in opts:
        opt_d.load_state_dict(_unflatten_optimizer("opt_d", tensors, opts["opt_d"]))
    return json.loads(meta.get("state", "{}"))


def init_generator_from(path: str | Path, generator: torch.nn.Module, discriminator=None) -> dict:
    """Warm-starts `generator` (and `discriminator`) from another run's weights; returns its metadata.

    The architectures must match, except that a generator with `mask_gate` may start from one
    without: the old head becomes the correction rows of the new one, and the mask rows keep their
    zero initialisation. Optimizer state and epoch counters are not carried over (a new run).
    """
    meta = read_metadata(path)
    source = config_from_dict(json.loads(meta["config"]))
    if {**source.to_dict(), "mask_gate": False} != {**generator.cfg.to_dict(), "mask_gate": False}:
        raise ValueError(f"{path}: generator config {source} does not match {generator.cfg}")
    tensors = load_file(str(path))
    weights = {k[len("generator."):]: v for k, v in tensors.items() if k.startswith("generator.")}
    own = generator.state_dict()
    for name in ("head.weight", "head.bias"):
        if weights[name].shape != own[name].shape:
            if not (generator.cfg.mask_gate and not source.mask_gate):
                raise ValueError(f"{path}: {name} has shape {tuple(weights[name].shape)}, "
                                 f"expected {tuple(own[name].shape)}")
            grown = own[name].clone()
            grown[: weights[name].shape[0]] = weights[name]
            weights[name] = grown
    generator.load_state_dict(weights)
    if discriminator is not None:
        d = {k[len("discriminator."):]: v for k, v in tensors.items() if k.startswith("discriminator.")}
        if d:
            discriminator.load_state_dict(d)
    return meta
