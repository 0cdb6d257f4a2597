"""Live data for the websocket clients: the latest snapshot and a short log of events.

The worker's events reach the main process on the supervisor's pump thread; websocket
clients wait on the event loop. :class:`LiveHub` sits between them: :meth:`publish` (any
thread) stores a message and wakes the loop with ``call_soon_threadsafe``; :meth:`wait`
(the loop) returns what a client has not seen yet. A slow client never holds anyone up: it
gets the newest snapshot (older ones are simply skipped) and the events still in the log; one
that fell further behind than the log is told how many it missed.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from collections import deque
from typing import Any

__all__ = ["LiveHub"]

#: Non-snapshot events kept for clients that are behind.
EVENT_LOG_SIZE = 512


class LiveHub:
    """See the module docstring. Messages are JSON-ready dicts with a ``type``."""

    def __init__(self, log_size: int = EVENT_LOG_SIZE) -> None:
        self._lock = threading.Lock()
        self._seq = 0
        self._events: deque[tuple[int, dict[str, Any]]] = deque(maxlen=log_size)
        self._snapshot: tuple[int, dict[str, Any]] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._wake: asyncio.Event | None = None

    @property
    def seq(self) -> int:
        return self._seq

    @property
    def snapshot(self) -> dict[str, Any] | None:
        found = self._snapshot
        return None if found is None else found[1]

    def publish(self, message: dict[str, Any]) -> None:
        """Store ``message`` (thread-safe) and wake the waiting clients."""
        with self._lock:
            self._seq += 1
            item = (self._seq, message)
            if message.get("type") == "snapshot":
                self._snapshot = item
            else:
                self._events.append(item)
            loop = self._loop
        if loop is not None and not loop.is_closed():
            # RuntimeError: the loop closed meanwhile (shutdown).
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(self._set)

    def _set(self) -> None:
        if self._wake is not None:
            self._wake.set()

    def since(self, after: int) -> tuple[int, list[dict[str, Any]], int]:
        """``(last seq, messages newer than after, how many events were missed)``."""
        with self._lock:
            out = [m for s, m in self._events if s > after]
            missed = 0
            if self._events and after < self._events[0][0] - 1:
                missed = self._events[0][0] - 1 - after
            snap = self._snapshot
            if snap is not None and snap[0] > after:
                out.append(snap[1])
            return self._seq, out, missed

    async def wait(self, after: int, timeout_s: float) -> tuple[int, list[dict[str, Any]], int]:
        """Like :meth:`since`, waiting up to ``timeout_s`` for something newer than ``after``."""
        loop = asyncio.get_running_loop()
        if self._loop is not loop:
            self._loop = loop
            self._wake = asyncio.Event()
        assert self._wake is not None
        if self._seq <= after:
            self._wake.clear()
            # Re-check after clearing: a publish between the first check and the clear would
            # otherwise be slept through.
            if self._seq <= after:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._wake.wait(), timeout_s)
        return self.since(after)
