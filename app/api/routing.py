"""The route class every router of the service uses.

:class:`Route` wraps a sync endpoint with :func:`app.api.deps.finishing`, so the request's
session is committed and closed in the endpoint's own threadpool step instead of one more
step after it (see :class:`app.api.deps.RequestDb`). ``tests/app/test_routing.py`` checks that
every route with a session is one.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from fastapi.routing import APIRoute

from app.api.deps import finishing


class Route(APIRoute):
    def __init__(self, path: str, endpoint: Any, **kwargs: Any) -> None:
        super().__init__(path, finishing(endpoint), **kwargs)


def api_router(**kwargs: Any) -> APIRouter:
    """An :class:`~fastapi.APIRouter` whose routes are :class:`Route`."""
    kwargs.setdefault("route_class", Route)
    return APIRouter(**kwargs)
