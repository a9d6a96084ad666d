"""Shared fixtures of the cross-language, end-to-end tests.

The Rust binaries are found as every caller finds them (:mod:`crt_bridge.binaries`: ``CRT_BIN_DIR``,
else the workspace's ``target/debug``); a missing binary fails the test with the command to run,
rather than skipping it.
"""

from __future__ import annotations

import pytest

from crt_bridge.binaries import MissingBinary, rust_binary


@pytest.fixture
def rust_bin():
    def locate(name: str) -> str:
        try:
            return str(rust_binary(name))
        except MissingBinary as missing:
            pytest.fail(str(missing))

    return locate
