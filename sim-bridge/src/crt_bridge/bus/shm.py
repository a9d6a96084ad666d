"""A frame publisher's shared-memory pool; mirrors ``crt_bus::shm``.

With shared memory on, Zenoh hands receivers on this host a reference to the publisher's buffer
instead of the bytes. From Python a message costs one copy more than from Rust: protobuf
serializes it into ``bytes`` first, and those are then copied into the pool's buffer (Rust
encodes straight into the buffer). A pool with no room for a message (receivers holding many
frames) is not an error: the message goes the network way, counted in :attr:`ShmPool.fallbacks`.
"""

from __future__ import annotations

import logging

import zenoh

log = logging.getLogger(__name__)

DEFAULT_POOL_BYTES = 32 << 20  # as crt_bus::shm::DEFAULT_POOL_BYTES


class ShmPool:
    def __init__(self, pool_bytes: int = DEFAULT_POOL_BYTES):
        import zenoh.shm  # only where the installed wheel was built with shared memory

        self._shm = zenoh.shm
        self.pool_bytes = pool_bytes
        self._provider = zenoh.shm.ShmProvider.default_backend(pool_bytes)
        self.written = 0
        self.fallbacks = 0

    def payload(self, serialized: bytes) -> zenoh.shm.ZShmMut | bytes:
        """``serialized`` copied into a buffer of the pool, or as it is (counted) when the pool
        has no room for it even after collecting the buffers receivers have let go of."""
        if not serialized:
            return serialized
        try:
            buffer = self._provider.alloc(len(serialized), policy=self._shm.GarbageCollect())
        except zenoh.ZError as err:
            self.fallbacks += 1
            if self.fallbacks == 1 or self.fallbacks % 100 == 0:
                log.warning("shared-memory pool of %d bytes has no room for %d (%s); sending over the network path "
                            "(%d so far)", self.pool_bytes, len(serialized), err, self.fallbacks)
            return serialized
        buffer[:] = serialized
        self.written += 1
        return buffer
