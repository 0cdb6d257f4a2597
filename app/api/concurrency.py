"""How many requests run at once, and one write at a time on SQLite.

FastAPI runs a request's sync steps (the session, the authentication, the endpoint) in its
threadpool one after the other; between them the request keeps its database connection
without holding a thread. Let in more requests than the pool has connections and every thread
can end up waiting for a connection that a request waiting for a thread holds: the server
stalls until the pool times out, then answers 500. So at most :data:`MAX_IN_FLIGHT` requests
are inside the app at once (fewer than the pool's connections and the threadpool's threads);
the rest wait here, on the event loop, holding nothing.

SQLite has one writer at a time. Writers that meet inside SQLite wait by its busy handler's
sleep-and-retry (1 to 100 ms naps, no order); queued here instead they go in arrival order
and none waits longer than the writes ahead of it.

A stop waits for neither (:func:`is_stop`): ``POST /api/v1/cell/stop`` (and ``/abort``),
``/api/v1/jobs/{id}/stop`` and ``/api/v1/jobs/{id}/abort`` pass straight through, because a
stop queued behind a 50 MB upload or a 9,999-row import arrived seconds late or never. Their
routes take no slot-bound resource either: they are async, read no shared connection and
reach the worker through shared memory (docs/worker.md, "Stops"). :class:`ArrivalMiddleware`,
the outermost, stamps each request's arrival before any middleware works on it, which is
what a stop's delay is measured from.
"""

from __future__ import annotations

import asyncio
import re
import time
from collections.abc import Mapping
from typing import Any

from starlette.types import ASGIApp, Receive, Scope, Send

#: Requests inside the app at once; below app.db.POOL_SIZE and the threadpool's 40 threads.
#: On one GIL and two cores more gain nothing: each request in flight adds a step to every
#: turn of the event loop and a contender for the GIL, and a stop (which takes no slot) waits
#: for both.
MAX_IN_FLIGHT = 8
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
#: The stop routes (under the API prefix of app.main), which no other request may delay.
_STOP_PATH = re.compile(r"/api/v1/(?:cell/(?:stop|abort)|jobs/[^/]+/(?:stop|abort))")
#: Where :class:`ArrivalMiddleware` leaves the arrival time in the request's scope.
ARRIVAL_KEY = "polishcell.arrival_ns"


def is_stop(scope: Mapping[str, Any]) -> bool:
    """A request to one of the stop routes."""
    return scope.get("method") == "POST" and _STOP_PATH.fullmatch(scope.get("path", "")) is not None


def arrival_ns(scope: Mapping[str, Any]) -> int:
    """The request's arrival, CLOCK_MONOTONIC in ns (now, if it was not stamped)."""
    stamped = scope.get(ARRIVAL_KEY)
    return int(stamped) if stamped is not None else time.monotonic_ns()


class ArrivalMiddleware:
    """The outermost middleware: each HTTP request's arrival time, before any other work."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http":
            scope[ARRIVAL_KEY] = time.monotonic_ns()
        await self.app(scope, receive, send)


class ConcurrencyLimitMiddleware:
    def __init__(self, app: ASGIApp, *, max_in_flight: int, serialize_writes: bool) -> None:
        self.app = app
        self.max_in_flight = max_in_flight
        self.serialize_writes = serialize_writes
        # Created on first use: they must belong to the event loop that serves the requests.
        self._slots: asyncio.Semaphore | None = None
        self._writer: asyncio.Lock | None = None

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or is_stop(scope):
            await self.app(scope, receive, send)
            return
        if self._slots is None:
            self._slots = asyncio.Semaphore(self.max_in_flight)
            self._writer = asyncio.Lock()
        assert self._writer is not None
        if self.serialize_writes and scope.get("method", "GET") not in SAFE_METHODS:
            # The writer's turn first, then a slot: writers queued behind a long upload hold
            # no slot, so they never crowd the readers out.
            async with self._writer, self._slots:
                await self.app(scope, receive, send)
        else:
            async with self._slots:
                await self.app(scope, receive, send)
