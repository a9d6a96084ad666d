#!/usr/bin/env bash
# The corruption gallery (docs/gallery/): every spec of `crt-corrupt --list-specs` applied to one
# clean Meta-World frame (corner2, 480²) and one LIBERO-10 frame (agentview, 360²), as
# thumbnails and one labelled contact sheet per benchmark.
#
#   scripts/make-gallery.sh              # renders the two frames (LIBERO takes ~40 s to load), then the rest
#   scripts/make-gallery.sh --no-render  # reuses docs/gallery/frames/*.png
#
# The corrupted frames are made at full resolution (seed 0, episode 0, step 0, the camera's own
# name), as the pipeline makes them, then shrunk (area average) to THUMB px for the individual
# PNGs (default 120: exactly 1/4 of Meta-World's side, 1/3 of LIBERO's) and TILE px for the
# contact sheets (default 96). frame-freeze is left
# out: on a single frame it repeats nothing, so it looks clean.
set -euo pipefail
cd "$(dirname "$0")/.."

VENV=${VENV:-.venv}
THUMB=${THUMB:-120}
TILE=${TILE:-96}
OUT=docs/gallery
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT

if [[ "${1:-}" != "--no-render" ]]; then
  "$VENV/bin/python" scripts/gallery.py frames "$OUT/frames"
fi

cargo build --release --locked -q -p crt-corruption --bin crt-corrupt
CORRUPT=target/release/crt-corrupt
"$CORRUPT" --list-specs | grep -v '^frame-freeze' > "$WORK/specs"

render() { # benchmark camera title
  local name=$1 camera=$2 title=$3 spec
  mkdir -p "$WORK/$name"
  while read -r spec; do
    "$CORRUPT" --corruption "$spec" --seed 0 --episode 0 --step 0 --camera "$camera" \
      "$OUT/frames/$name.png" "$WORK/$name/${spec//:/_}.png"
  done < "$WORK/specs"
  "$VENV/bin/python" scripts/gallery.py sheet "$WORK/$name" "$OUT/$name.png" \
    --clean "$OUT/frames/$name.png" --specs "$WORK/specs" --title "$title" --thumb "$THUMB" --tile "$TILE"
}

rm -rf "$OUT/thumbs"
render metaworld corner2 "Meta-World drawer-open-v3, corner2, 480x480 (seed 0, episode 0, step 0)"
render libero agentview "LIBERO-10 task 0, agentview, 360x360 (seed 0, episode 0, step 0)"
"$VENV/bin/python" scripts/gallery.py readme "$OUT" --specs "$WORK/specs" --thumb "$THUMB"
du -sh "$OUT"
