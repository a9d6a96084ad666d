"""The Corruption Restoration Transformer (CRT): generator, discriminator, training, ONNX export."""

import os

# OpenMP spin-waiting made ViT training 6-10x slower on this shared 2-core host (docs/ARCHITECTURE.md).
# It has to be set before torch (libgomp) starts, hence here.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from .generator import PRESETS, CRTGenerator, GeneratorConfig, get_config  # noqa: E402, F401
