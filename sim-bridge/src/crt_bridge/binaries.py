"""Where the Rust binaries are (crt-node, corrupt-node, crt-corrupt, ...): one rule for every caller.

1. ``$CRT_BIN_DIR``, when set: the binary must be there (a deployment, or one build chosen by hand);
2. else the workspace's ``target/<profile>`` (found by walking up from this package, so an editable
   install in the checkout finds its own build). ``make setup`` builds both profiles: ``debug``
   for the tests, ``release`` for what is measured or run for real (``make run``, ``crt-eval``,
   dataset writing, the benchmarks). Asked for ``release`` where only ``debug`` was built, it
   takes ``debug`` and logs a warning, so a number is never silently a debug build's;
3. else the ``PATH``.

A binary that is none of these is a :class:`MissingBinary` error that says how to build it.
"""

from __future__ import annotations

import logging
import os
import shutil
from pathlib import Path

BIN_DIR_VARIABLE = "CRT_BIN_DIR"
log = logging.getLogger(__name__)


class MissingBinary(FileNotFoundError):
    """A Rust binary that cannot be found; the message says where it looked and what to run."""


def workspace_target(profile: str = "debug") -> Path | None:
    """``<workspace>/target/<profile>`` of the checkout this package sits in, if there is one."""
    for parent in Path(__file__).resolve().parents:
        if (parent / "Cargo.toml").is_file() and (parent / "services").is_dir():
            return parent / "target" / profile
    return None


def rust_binary(name: str, bin_dir: str | Path | None = None, profile: str = "debug") -> Path:
    """The path of the Rust binary ``name``; ``bin_dir`` overrides ``$CRT_BIN_DIR``, which overrides
    ``profile`` (``debug`` or ``release``)."""
    explicit = bin_dir or os.environ.get(BIN_DIR_VARIABLE)
    if explicit:
        path = Path(explicit) / name
        if not path.is_file():
            raise MissingBinary(f"{path} is missing ({BIN_DIR_VARIABLE} / --bin-dir points there): build it, "
                                f"e.g. cargo build --release -p {name}")
        return path
    target = workspace_target(profile)
    if target is not None and (target / name).is_file():
        return target / name
    debug = workspace_target("debug")
    if profile != "debug" and debug is not None and (debug / name).is_file():
        log.warning("no %s build of %s in %s: using the debug build (make setup builds both)", profile, name, target)
        return debug / name
    found = shutil.which(name)
    if found:
        return Path(found)
    where = f"{target}, " if target is not None else ""
    raise MissingBinary(f"no {name} in {where}{BIN_DIR_VARIABLE} or PATH: build the workspace (make build) "
                        f"or set {BIN_DIR_VARIABLE}")


def profile_of(path: Path) -> str:
    """``release``, ``debug`` or ``unknown``: which build a binary path is (recorded beside numbers)."""
    parent = path.resolve().parent.name
    return parent if parent in ("release", "debug") else "unknown"
