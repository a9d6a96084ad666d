"""crt_bridge.binaries: one rule for where a Rust binary is, and which build it is."""

from __future__ import annotations

import logging
from pathlib import Path

import pytest

from crt_bridge import binaries


@pytest.fixture
def workspace(tmp_path, monkeypatch) -> Path:
    """A fake workspace with a debug build of `crt-node` only."""
    (tmp_path / "target" / "debug").mkdir(parents=True)
    (tmp_path / "target" / "debug" / "crt-node").write_text("")
    monkeypatch.setattr(binaries, "workspace_target", lambda profile="debug": tmp_path / "target" / profile)
    monkeypatch.delenv(binaries.BIN_DIR_VARIABLE, raising=False)
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    return tmp_path


def test_release_is_taken_where_it_is_built(workspace):
    (workspace / "target" / "release").mkdir()
    (workspace / "target" / "release" / "crt-node").write_text("")
    found = binaries.rust_binary("crt-node", profile="release")
    assert found == workspace / "target" / "release" / "crt-node"
    assert binaries.profile_of(found) == "release"
    assert binaries.profile_of(binaries.rust_binary("crt-node")) == "debug"


def test_a_missing_release_build_falls_back_to_debug_and_says_so(workspace, caplog):
    with caplog.at_level(logging.WARNING, logger="crt_bridge.binaries"):
        found = binaries.rust_binary("crt-node", profile="release")
    assert found == workspace / "target" / "debug" / "crt-node"
    assert "using the debug build" in caplog.text


def test_an_explicit_directory_wins_and_must_hold_the_binary(workspace, monkeypatch):
    monkeypatch.setenv(binaries.BIN_DIR_VARIABLE, str(workspace / "elsewhere"))
    with pytest.raises(binaries.MissingBinary, match="elsewhere"):
        binaries.rust_binary("crt-node", profile="release")
    with pytest.raises(binaries.MissingBinary, match="no corrupt-node"):
        monkeypatch.delenv(binaries.BIN_DIR_VARIABLE)
        binaries.rust_binary("corrupt-node")
