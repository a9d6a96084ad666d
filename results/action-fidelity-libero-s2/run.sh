#!/usr/bin/env bash
# Action fidelity of the shipped LIBERO CRT for the third LIBERO policy (libero10-3task-chunk10-s2),
# measured before its test table (results/libero3-chunk10-s2-test/) was read, so that the proxy
# study there is a prediction. The frames and the probe are ../action-fidelity-libero/'s
# (scripts/libero-fidelity.sh); only the policy differs, and only the unrestored input and the
# shipped CRT are scored, the two the loop runs.
set -euo pipefail
cd "$(dirname "$0")/../.."
scripts/libero-fidelity.sh sim-bridge/checkpoints/libero10-3task-chunk10-s2 results/action-fidelity-libero-s2 \
  --baselines identity --model crt=models/libero.onnx
