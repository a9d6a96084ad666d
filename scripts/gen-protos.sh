#!/usr/bin/env bash
# Generates the Python wire types from protos/ (the Rust ones come from services/bus/build.rs).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${1:-.venv/bin/python}
OUT=sim-bridge/src/crt_bridge/bus/wire
"$PY" -m grpc_tools.protoc -Iprotos/crt/v1 --python_out="$OUT" --pyi_out="$OUT" protos/crt/v1/messages.proto
