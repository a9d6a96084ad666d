"""Shared fixtures of the cross-language, end-to-end tests.

The Rust binaries come from ``CRT_BIN_DIR`` (default: ``target/debug``, which ``make build``
fills); a missing binary fails the test with the command to run, rather than skipping it.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from crt_bridge.testing import port, spawn  # noqa: F401 (shared fixtures)

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def rust_bin():
    directory = Path(os.environ.get("CRT_BIN_DIR", REPO / "target" / "debug"))

    def locate(name: str) -> str:
        path = directory / name
        if not path.exists():
            pytest.fail(f"{path} is missing: build the Rust binaries first (make build)")
        return str(path)

    return locate
