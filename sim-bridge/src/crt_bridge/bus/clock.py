"""The clock every hop is stamped with."""

from __future__ import annotations

import time


def now_unix_ns() -> int:
    """Wall-clock Unix nanoseconds: hops compare stamps across processes, so not monotonic."""
    return time.time_ns()
