#!/usr/bin/env bash
# The main job on the embedded default: every node on one loopback Zenoh session.
# Today: a source publishes frames on robot/cam/raw, and crt-tap shows them arriving with their hops.
# Each stage that lands joins this script (corrupt-node, the sim bridge, crt-node, the VLA node).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${CRT_BIN_DIR:-target/debug}
PORT=${CRT_ZENOH_PORT:-7447}
FRAMES=${FRAMES:-10}

pids=()
trap 'kill "${pids[@]}" 2>/dev/null || true' EXIT

"$BIN/crt-tap" --key robot/cam/raw --count "$FRAMES" --timeout-s 30 --zenoh-port "$PORT" &
pids+=($!)
"$BIN/crt-probe" --key robot/cam/raw --count "$FRAMES" --width 224 --height 224 \
  --cameras corner2 --zenoh-port "$PORT"
wait "${pids[0]}"
