"""Asking a node's queryable, retried until someone answers; mirrors ``crt_bus::query``."""

from __future__ import annotations

import time

import zenoh


class Unanswered(TimeoutError):
    """No queryable answered on a key before the deadline."""


class Refused(RuntimeError):
    """A queryable answered with an error reply; the message is its text."""

    def __init__(self, key: str, text: str):
        super().__init__(f"{key} refused: {text}")
        self.key = key
        self.text = text


# One get's own timeout and the pause between unanswered tries (as crt_bus::query).
ASK_ATTEMPT_TIMEOUT_S = 2.0
ASK_RETRY_PAUSE_S = 0.05


def _session_timeout(reply) -> bool:
    """The error reply Zenoh itself gives a get that a queryable matched but did not answer within
    the attempt's timeout (a busy node), from the session or the routing in between: the text
    "Timeout", which no node of ours replies with. Not an answer, so the question is asked again."""
    return reply.err.payload.to_bytes() == b"Timeout"


def ask(session: zenoh.Session, key: str, payload: bytes | None = None, patience: float = 10.0) -> bytes:
    """The payload of the first reply on ``key``, asked again until a reply comes or ``patience``
    seconds pass. A get that no queryable matched ends at once with no reply, exactly like one to
    a node that is gone; only asking again tells a node still being discovered from a dead one.

    Raises :class:`Refused` on a node's error reply, :class:`Unanswered` when nobody answered in time.
    """
    started = time.monotonic()
    deadline = started + patience
    attempts = 0
    while True:
        attempts += 1
        attempt_timeout = max(0.001, min(ASK_ATTEMPT_TIMEOUT_S, deadline - time.monotonic()))
        for reply in session.get(key, payload=payload, timeout=attempt_timeout):
            if reply.ok is not None:
                return reply.ok.payload.to_bytes()
            if _session_timeout(reply):
                continue
            raise Refused(key, reply.err.payload.to_bytes().decode(errors="replace"))
        if time.monotonic() + ASK_RETRY_PAUSE_S >= deadline:
            raise Unanswered(f"no reply on {key} after {attempts} tries over {time.monotonic() - started:.2f} s")
        time.sleep(ASK_RETRY_PAUSE_S)
