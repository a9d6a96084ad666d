"""Where the Rust binaries are (crt-node, corrupt-node, crt-corrupt, ...): one rule for every caller.

1. ``$CRT_BIN_DIR``, when set: the binary must be there (a deployment, or a release build that
   ``CRT_BIN_DIR=target/release`` selects);
2. else the workspace's ``target/debug``, which ``make setup`` builds (found by walking up from
   this package, so an editable install in the checkout finds its own build);
3. else the ``PATH``.

A binary that is none of these is a :class:`MissingBinary` error that says how to build it.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

BIN_DIR_VARIABLE = "CRT_BIN_DIR"


class MissingBinary(FileNotFoundError):
    """A Rust binary that cannot be found; the message says where it looked and what to run."""


def workspace_target(profile: str = "debug") -> Path | None:
    """``<workspace>/target/<profile>`` of the checkout this package sits in, if there is one."""
    for parent in Path(__file__).resolve().parents:
        if (parent / "Cargo.toml").is_file() and (parent / "services").is_dir():
            return parent / "target" / profile
    return None


def rust_binary(name: str, bin_dir: str | Path | None = None) -> Path:
    """The path of the Rust binary ``name``; ``bin_dir`` overrides ``$CRT_BIN_DIR``."""
    explicit = bin_dir or os.environ.get(BIN_DIR_VARIABLE)
    if explicit:
        path = Path(explicit) / name
        if not path.is_file():
            raise MissingBinary(f"{path} is missing ({BIN_DIR_VARIABLE} / --bin-dir points there): build it, "
                                f"e.g. cargo build --release -p {name}")
        return path
    target = workspace_target()
    if target is not None and (target / name).is_file():
        return target / name
    found = shutil.which(name)
    if found:
        return Path(found)
    where = f"{target}, " if target is not None else ""
    raise MissingBinary(f"no {name} in {where}{BIN_DIR_VARIABLE} or PATH: build the workspace (make build) "
                        f"or set {BIN_DIR_VARIABLE}")
