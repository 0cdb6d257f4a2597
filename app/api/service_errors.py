"""Service refusals (:mod:`app.services.common`) as problem details.

404 not found, 403 permission, 409 conflict (stale version, used recipe, replayed key), 413 too
large, 428 a versioned change without its version, 503 the cell's worker is not running, 422
invalid input with ``errors`` naming each field (``["body", "force_n"]``).
"""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from sqlalchemy.orm.exc import StaleDataError

from app.api.problems import problem
from app.services import common

STATUS: dict[type[common.ServiceError], int] = {
    common.NotFoundError: 404,
    common.PermissionDeniedError: 403,
    common.ConflictError: 409,
    common.PreconditionRequiredError: 428,
    common.TooLargeError: 413,
    common.InvalidInputError: 422,
    common.UnavailableError: 503,
}


def status_of(exc: common.ServiceError) -> int:
    for kind in type(exc).__mro__:
        if kind in STATUS:
            return STATUS[kind]
    return 400


async def _service_error(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, common.ServiceError)
    if isinstance(exc, common.InvalidInputError):
        where = "query" if request.method in ("GET", "HEAD") else "body"
        errors = [
            {
                "loc": list(loc)
                if loc[:1] in (("body",), ("query",), ("path",), ("header",))
                else [where, *loc],
                "msg": message,
                "type": "value_error",
            }
            for loc, message in exc.errors
        ]
        return problem(request, 422, str(exc), errors=errors)
    return problem(request, status_of(exc), str(exc))


async def _stale(request: Request, exc: Exception) -> JSONResponse:
    # A flush outside the services' own checks met a row changed meanwhile: still a conflict.
    return problem(request, 409, "the object was changed by someone else meanwhile: retry")


def install(app: FastAPI) -> None:
    app.add_exception_handler(common.ServiceError, _service_error)
    app.add_exception_handler(StaleDataError, _stale)
