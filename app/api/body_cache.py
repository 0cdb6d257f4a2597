"""Serialized response bodies kept by a key that changes whenever the body would.

A path's body (its fields and every waypoint as JSON) is the most-read thing the service
serves: a teach page or an MES reloads it far more often than it changes, and building it
again (one more query, a hundred rows, the JSON) was over a third of a read's CPU time. The
key holds everything the body is made of that is not behind the version: a path's
``version`` goes up with every change of its fields or its waypoints (the ETag promises
that already), and ``workpiece_id`` can change without it (``ON DELETE SET NULL``).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Hashable

#: Bodies kept at most, in bytes: a few hundred typical paths, or three at the 10,000-waypoint
#: cap.
DEFAULT_MAX_BYTES = 32 * 1024 * 1024


class BodyCache:
    """Bodies by key, least recently used dropped first once ``max_bytes`` are held.

    Thread-safe: endpoints run on the threadpool.
    """

    def __init__(self, max_bytes: int = DEFAULT_MAX_BYTES) -> None:
        if max_bytes <= 0:
            raise ValueError(f"max_bytes must be positive, not {max_bytes}")
        self.max_bytes = max_bytes
        self._bodies: OrderedDict[Hashable, bytes] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def get(self, key: Hashable) -> bytes | None:
        with self._lock:
            body = self._bodies.get(key)
            if body is None:
                self.misses += 1
                return None
            self._bodies.move_to_end(key)
            self.hits += 1
            return body

    def put(self, key: Hashable, body: bytes) -> None:
        if len(body) > self.max_bytes:
            return
        with self._lock:
            old = self._bodies.pop(key, None)
            if old is not None:
                self._bytes -= len(old)
            self._bodies[key] = body
            self._bytes += len(body)
            while self._bytes > self.max_bytes:
                _, dropped = self._bodies.popitem(last=False)
                self._bytes -= len(dropped)

    @property
    def size_bytes(self) -> int:
        return self._bytes

    def __len__(self) -> int:
        return len(self._bodies)
