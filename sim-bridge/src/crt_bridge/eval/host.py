"""Which machine's numerics an episode ran under: its CPU's vector extensions and the numeric
libraries' versions, named by a short id.

Why it is recorded: a protocol run replays episode for episode on one machine, not across machines
whose CPUs differ. ONNX Runtime and PyTorch choose their kernels by the vector extensions the CPU
has (AVX2, AVX-512, ...), so the same frame can come out of the CRT or the policy a rounding apart,
and in a closed loop a rounding apart becomes another trajectory within a few hundred steps
(``results/libero3-chunk10-s2-test/README.md``: three episodes of one condition rerun on the next
sitting's machine gave that machine's outcomes, not the first's). With each episode's host id in
the log, a paired comparison can tell the pairs that ran under one set of numerics from the rest.
"""

from __future__ import annotations

import functools
import hashlib
import json
import platform
from importlib import metadata
from pathlib import Path

# The CPU flags that change which kernels the numeric libraries pick; the rest (virtualisation,
# power management) change nothing a float sees.
VECTOR_FLAGS = (
    "sse4_1", "sse4_2", "avx", "avx2", "fma", "f16c", "avx512f", "avx512dq", "avx512bw", "avx512vl",
    "avx512_vnni", "avx512_bf16", "avx512_fp16", "amx_tile", "amx_bf16", "amx_int8", "avx_vnni",
)
LIBRARIES = ("onnxruntime", "torch", "mujoco", "numpy")
CPUINFO = Path("/proc/cpuinfo")


def describe(cpuinfo: str | None = None, libraries: dict[str, str] | None = None) -> dict:
    """The machine as its numerics see it: CPU model, vector extensions, library versions."""
    if cpuinfo is None:
        cpuinfo = CPUINFO.read_text() if CPUINFO.exists() else ""
    fields: dict[str, str] = {}
    for line in cpuinfo.splitlines():  # the first processor's block is every processor's here
        key, _, value = line.partition(":")
        fields.setdefault(key.strip(), value.strip())
    flags = set(fields.get("flags", "").split())
    return {
        "cpu": fields.get("model name") or platform.processor() or platform.machine(),
        "vector_extensions": [flag for flag in VECTOR_FLAGS if flag in flags],
        "libraries": _library_versions() if libraries is None else libraries,
    }


def host_id(description: dict) -> str:
    """12 hex digits naming a description: equal ids, equal numerics."""
    return hashlib.sha256(json.dumps(description, sort_keys=True).encode()).hexdigest()[:12]


@functools.cache
def this_host() -> tuple[str, dict]:
    """This process's host: (id, description), read once."""
    description = describe()
    return host_id(description), description


def _library_versions() -> dict[str, str]:
    versions = {}
    for name in LIBRARIES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "absent"
    return versions
