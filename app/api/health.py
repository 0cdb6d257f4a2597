"""``/healthz`` (the process is up) and ``/readyz`` (the database is reachable and migrated)."""

from __future__ import annotations

from typing import Any

from alembic.runtime.migration import MigrationContext
from fastapi import HTTPException, Request
from sqlalchemy.exc import SQLAlchemyError

from app.api.deps import public
from app.api.routing import api_router

router = api_router(tags=["health"])


@router.get("/healthz", dependencies=[public()])
def healthz() -> dict[str, str]:
    return {"status": "ok"}


@router.get("/readyz", dependencies=[public()])
def readyz(request: Request) -> dict[str, Any]:
    head = request.app.state.migration_head
    try:
        with request.app.state.engine.connect() as conn:
            current = MigrationContext.configure(conn).get_current_revision()
    except SQLAlchemyError as exc:
        raise HTTPException(503, f"database unreachable: {type(exc).__name__}") from None
    if current != head:
        raise HTTPException(
            503,
            f"database at revision {current or 'base'}, expected {head}; run polishcell db upgrade",
        )
    return {"status": "ready", "revision": current}
