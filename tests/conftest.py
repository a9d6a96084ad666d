"""Shared fixtures of the cross-language, end-to-end tests.

The Rust binaries come from ``CRT_BIN_DIR`` (default: ``target/debug``, which ``make build``
fills); a missing binary fails the test with the command to run, rather than skipping it.
"""

from __future__ import annotations

import os
import socket
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture
def port() -> int:
    """A fresh rendezvous port, so tests never meet each other's nodes."""
    return free_port()


@pytest.fixture
def rust_bin():
    directory = Path(os.environ.get("CRT_BIN_DIR", REPO / "target" / "debug"))

    def locate(name: str) -> str:
        path = directory / name
        if not path.exists():
            pytest.fail(f"{path} is missing: build the Rust binaries first (make build)")
        return str(path)

    return locate


@pytest.fixture
def spawn():
    """Starts processes and guarantees they are gone after the test."""
    started: list[subprocess.Popen] = []

    def start(*args: str, **kwargs) -> subprocess.Popen:
        process = subprocess.Popen(list(args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kwargs)
        started.append(process)
        return process

    yield start
    for process in started:
        if process.poll() is None:
            process.kill()
        process.wait(timeout=10)
