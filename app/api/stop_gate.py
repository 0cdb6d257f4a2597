"""The stop gate: a stop that may stop is written to the worker's stop word before routing.

Between a stop's arrival and its route's endpoint lie the router's matching, FastAPI's
dependency machinery and the exception middlewares: under load (20 readers, uploads,
imports) a millisecond or more of Python, any part of which can lose the GIL to another
thread for a switch interval or more. Here, just inside the session middleware, the same
checks the route makes — the credential from the cache (:mod:`app.api.credential_cache`),
its CSRF token, the role, the token's scope, and for a job that it is the one on the cell —
come first, then the word (:meth:`app.services.cell.CellRuntime.post_stop_early`); the route
then finds the stop written (:data:`POSTED_KEY`) and only answers and records it.

The gate never decides a refusal: a credential that is not cached, a check that fails, a job
that is not running here all pass on untouched, and the route answers as it always did
(401, 403, 404, 409, 503), reading what it must on the stop path's own threads. So the gate
can only make an allowed stop earlier, never let through one the route would refuse.
"""

from __future__ import annotations

import re
from typing import Any

from fastapi import HTTPException
from starlette.requests import Request
from starlette.types import ASGIApp, Receive, Scope, Send

from app.api.concurrency import arrival_ns, is_stop
from app.api.deps import cached_credential, stop_allowed
from app.services import jobs as job_svc
from app.services.cell import STOP_ROLES, CellRuntime, PostedStop
from app.worker.stop_word import StopKind

#: Where the gate leaves the :class:`~app.services.cell.PostedStop` in the request's scope.
POSTED_KEY = "polishcell.posted_stop"
_JOB_STOP = re.compile(r"/api/v1/jobs/(\d{1,18})/(stop|abort)")


def posted_stop(request: Request) -> PostedStop | None:
    """The stop the gate wrote for this request, if it did."""
    found = request.scope.get(POSTED_KEY)
    return found if isinstance(found, PostedStop) else None


def _what(path: str) -> tuple[StopKind, int, tuple[str, ...]] | None:
    """``(kind, job_id, roles)`` of a stop route's path (job 0: the cell's stop)."""
    if path == "/api/v1/cell/stop":
        return "stop", 0, STOP_ROLES
    if path == "/api/v1/cell/abort":
        return "abort", 0, STOP_ROLES
    match = _JOB_STOP.fullmatch(path)
    if match is None:
        return None
    kind: StopKind = "abort" if match.group(2) == "abort" else "stop"
    return kind, int(match.group(1)), tuple(job_svc.WRITE_ROLES)


async def _post(scope: Scope) -> None:
    what = _what(scope.get("path", ""))
    if what is None:
        return
    kind, job_id, roles = what
    request = Request(scope)
    try:
        credential = await cached_credential(request)
        if credential is None or not stop_allowed(credential.user, request, roles):
            return
    except HTTPException:
        return  # refused: the route says why
    runtime: CellRuntime = request.app.state.cell
    posted = runtime.post_stop_early(credential.user, kind, job_id, arrival_ns(scope))
    if posted is not None:
        scope[POSTED_KEY] = posted


class StopGateMiddleware:
    """Inside the session middleware (a cookie's session is decoded), outside everything
    that can queue or route."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and is_stop(scope):
            await _post(scope)
        await self.app(scope, receive, send)


__all__: list[Any] = ["POSTED_KEY", "StopGateMiddleware", "posted_stop"]
