"""Pytest fixtures every test folder shares (``sim-bridge/tests``, ``tests``, ``models/tests``).

At the repository root, so pytest loads it for every test below it (``make test`` runs pytest from
here); each folder's own ``conftest.py`` adds what only that folder needs. Test code stays out of
the packages.
"""

from __future__ import annotations

import socket
import subprocess

import pytest


def free_port() -> int:
    """A loopback port nobody listens on right now."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture
def port() -> int:
    """A fresh rendezvous port, so tests never meet each other's nodes."""
    return free_port()


@pytest.fixture
def another_port(port) -> int:
    """A second fresh port, for a test that runs two buses side by side."""
    while (other := free_port()) == port:
        pass
    return other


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
