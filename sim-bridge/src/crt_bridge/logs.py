"""Logging for the console scripts: ours at INFO, third-party libraries (PyOpenGL, ...) at WARNING."""

from __future__ import annotations

import logging


def setup_logging(*names: str) -> None:
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    for name in ("crt_bridge", *names):
        logging.getLogger(name).setLevel(logging.INFO)
