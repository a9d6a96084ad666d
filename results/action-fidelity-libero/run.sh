#!/usr/bin/env bash
# Action fidelity of the shipped LIBERO CRT, the paper's ViT family and the classical baselines for
# the chunked LIBERO policy (scripts/libero-fidelity.sh has the frames and the probe).
set -euo pipefail
cd "$(dirname "$0")/../.."
scripts/libero-fidelity.sh sim-bridge/checkpoints/libero10-3task-chunk10 results/action-fidelity-libero \
  --baselines identity,median,nlm,telea --model crt=models/libero.onnx --model vit=models/libero-demo-vit.onnx
