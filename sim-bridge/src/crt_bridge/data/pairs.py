"""Paired (corrupted, clean) sets from a clean set: ``crt-corrupt --pairs``, the one writer.

The Rust corruption engine (the one corrupt-node runs) corrupts every frame of the clean set in one
process, with the frame's own episode, step and camera and in bus order, so the draws are the ones
corrupt-node makes for that frame on the bus. Its format (``pairs.jsonl`` + ``meta.json``, the
clean frames linked in) is defined in ``services/corruption/src/bin/crt-corrupt/pairs.rs`` and read
by ``crt_models.data.read_pairs``.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

from crt_bridge.binaries import rust_binary
from crt_bridge.data.clean_set import INDEX, PAIRS


class PairingFailed(RuntimeError):
    """crt-corrupt refused the clean set or the spec; the message is its own."""


def build_pairs(clean: Path, out: Path, *, spec: str, seed: int, binary: str | None = None) -> int:
    """Corrupts every image of the clean set ``clean`` into the paired set ``out``; returns the
    pair count."""
    if not (clean / INDEX).exists():
        raise FileNotFoundError(f"{clean} is not a clean set: {INDEX} is missing (make one with crt-dataset metaworld)")
    if (out / PAIRS).exists():
        raise FileExistsError(f"{out} already holds a paired set ({PAIRS}); pick a new folder")
    corrupt = binary or str(rust_binary("crt-corrupt", profile="release"))
    command = [corrupt, "--pairs", "--corruption", spec, "--seed", str(seed), str(clean), str(out)]
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        raise PairingFailed(f"crt-corrupt --pairs failed on {clean}: {result.stderr.strip()}")
    return json.loads((out / "meta.json").read_text())["pairs"]
