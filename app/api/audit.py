"""``/api/v1/audit``: the audit log, read only (admins; a token needs ``audit:read``).

``GET /audit`` answers a page of rows, newest first, filtered by who (``actor``, a username),
what (``action``: one action or a family, ``job`` for every ``job.*``; ``object_type``,
``object_id``) and when (``after`` inclusive, ``before`` exclusive, ISO 8601 with a
timezone). Every list is bounded (``limit`` ≤ 200). The table refuses UPDATE and DELETE.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Query
from pydantic import AwareDatetime

from app.api.audit_schemas import AuditPublic
from app.api.deps import CurrentUser, SessionDep, require_roles
from app.api.pagination import Limit, Offset, Page
from app.api.routing import api_router
from app.services import audit as svc

router = api_router(prefix="/audit", tags=["audit"])
ADMIN = require_roles(*svc.READ_ROLES)

Name = Annotated[
    str | None,
    Query(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$", description="a username"),
]
Action = Annotated[
    str | None,
    Query(
        min_length=1,
        max_length=64,
        pattern=r"^[a-z_]+(\.[a-z_]+)*$",
        description="an action (job.start) or a family of them (job)",
    ),
]
ObjectType = Annotated[
    str | None, Query(min_length=1, max_length=64, pattern=r"^[a-z_]+$", description="user, job…")
]
ObjectId = Annotated[
    str | None,
    Query(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.:-]+$", description="its id"),
]


@router.get("", dependencies=[ADMIN])
def list_audit(
    user: CurrentUser,
    session: SessionDep,
    actor: Name = None,
    action: Action = None,
    object_type: ObjectType = None,
    object_id: ObjectId = None,
    after: Annotated[
        AwareDatetime | None, Query(description="at or after this time (ISO 8601 with a timezone)")
    ] = None,
    before: Annotated[
        AwareDatetime | None, Query(description="before this time (ISO 8601 with a timezone)")
    ] = None,
    limit: Limit = 50,
    offset: Offset = 0,
) -> Page[AuditPublic]:
    """The audit log, newest first; filters combine (all must hold)."""
    filters = svc.AuditFilter(actor, action, object_type, object_id, after, before)
    entries, total = svc.list_audit(session, user, filters, limit=limit, offset=offset)
    items = [
        AuditPublic(
            id=e.row.id,
            at=e.row.at,
            actor_id=e.row.actor_id,
            actor=e.actor,
            action=e.row.action,
            object_type=e.row.object_type,
            object_id=e.row.object_id,
            before=e.row.before,
            after=e.row.after,
        )
        for e in entries
    ]
    return Page[AuditPublic](items=items, total=total, limit=limit, offset=offset)


@router.get("/actions", dependencies=[ADMIN])
def list_actions(user: CurrentUser, session: SessionDep) -> list[str]:
    """The actions the log holds (the choices of the audit page's filter)."""
    return svc.actions(session, user)
