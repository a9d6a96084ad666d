"""The corruption detector behind crt-node's ``--gate detect``: restore only what is corrupted.

A small fully convolutional classifier (a stride-4 patch stem, three stride-2 conv blocks, global
average and max pooling) with two heads: ``score``, the probability that the image carries a
corruption, and ``kind_logits`` over the corruption kinds it was trained on. Global pooling makes
it size-agnostic: crt-node runs it at the frame's own size (any multiple of 4). Its training,
export and evaluation (``crt-detector``) are in :mod:`crt_models.train_detector`.

ONNX contract (see services/crt-node/src/detector.rs): input ``image`` float32 [N,3,H,W] in [0,1],
outputs ``score`` [N] and ``kind_logits`` [N,K], metadata ``crt.detector.kinds``.
"""

from __future__ import annotations

import torch
from torch import nn

# The stem's 4x4 stride-4 patches need sides that are multiples of 4; the padded stride-2 blocks
# after it take any size.
MULTIPLE = 4


class CorruptionDetector(nn.Module):
    def __init__(self, kinds: int, width: int = 32):
        super().__init__()

        def block(cin: int, cout: int, stride: int) -> nn.Sequential:
            return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1), nn.BatchNorm2d(cout), nn.GELU())

        self.stem = nn.Sequential(nn.Conv2d(3, width, 4, 4), nn.BatchNorm2d(width), nn.GELU())
        self.body = nn.Sequential(
            block(width, width, 1),
            block(width, 2 * width, 2),
            block(2 * width, 2 * width, 2),
            block(2 * width, 4 * width, 2),
        )
        # Average pooling sees spread-out artifacts (noise, lines); max pooling sees local ones
        # (a drop, the square) that an average over a big frame would wash out.
        self.score_head = nn.Linear(8 * width, 1)
        self.kind_head = nn.Linear(8 * width, kinds)

    def features(self, image: torch.Tensor) -> torch.Tensor:
        x = self.body(self.stem(image * 2.0 - 1.0))
        return torch.cat([x.mean(dim=(2, 3)), x.amax(dim=(2, 3))], dim=1)

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        f = self.features(image)
        return self.score_head(f).squeeze(1), self.kind_head(f)


class ExportWrapper(nn.Module):
    """What the ONNX graph computes: probabilities, not logits, for the score."""

    def __init__(self, detector: CorruptionDetector):
        super().__init__()
        self.detector = detector

    def forward(self, image: torch.Tensor):
        logit, kinds = self.detector(image)
        return torch.sigmoid(logit), kinds
