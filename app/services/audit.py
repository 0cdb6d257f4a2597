"""Reading the audit log (admins): who did what to which object, when, newest first.

The log itself is written by every other service in the transaction of its change
(:func:`app.services.common.audit`); this module only reads it, a bounded page at a time.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import or_, select
from sqlalchemy.orm import Session, aliased

from app.models import AuditLog, User
from app.services.common import InvalidInputError, page, require

READ_ROLES = ("admin",)


@dataclass(frozen=True)
class AuditFilter:
    """``GET /audit`` filters; None does not filter, and all that are set must hold.

    ``actor`` is the acting user's name (a failed login has none: the name tried is in its
    ``after``). ``action`` is an action or a family of them: ``job`` matches ``job.start``
    and ``job.stop``, ``path.waypoint`` matches ``path.waypoint.append``. ``after`` is
    inclusive, ``before`` exclusive; both must be aware.
    """

    actor: str | None = None
    action: str | None = None
    object_type: str | None = None
    object_id: str | None = None
    after: datetime | None = None
    before: datetime | None = None


@dataclass(frozen=True)
class AuditEntry:
    row: AuditLog
    actor: str | None


def list_audit(
    session: Session, actor: User, f: AuditFilter, *, limit: int, offset: int
) -> tuple[list[AuditEntry], int]:
    """One page of the audit log, newest first, and how many rows match."""
    require(actor, READ_ROLES)
    errors = [
        ((name,), f"{name}: needs a timezone (e.g. 2024-05-01T08:00:00Z)")
        for name in ("after", "before")
        if getattr(f, name) is not None and getattr(f, name).tzinfo is None
    ]
    if errors:
        raise InvalidInputError(errors)
    who = aliased(User)
    query: Any = select(AuditLog).outerjoin(who, who.id == AuditLog.actor_id)
    if f.actor is not None:
        query = query.where(who.username == f.actor)
    if f.action is not None:
        query = query.where(
            or_(
                AuditLog.action == f.action,
                AuditLog.action.startswith(f"{f.action}.", autoescape=True),
            )
        )
    if f.object_type is not None:
        query = query.where(AuditLog.object_type == f.object_type)
    if f.object_id is not None:
        query = query.where(AuditLog.object_id == f.object_id)
    if f.after is not None:
        query = query.where(AuditLog.at >= f.after)
    if f.before is not None:
        query = query.where(AuditLog.at < f.before)
    rows, total = page(session, query.order_by(AuditLog.id.desc()), limit=limit, offset=offset)
    names = _usernames(session, {r.actor_id for r in rows if r.actor_id is not None})
    return [AuditEntry(r, names.get(r.actor_id) if r.actor_id else None) for r in rows], total


def _usernames(session: Session, ids: set[int]) -> dict[int, str]:
    if not ids:
        return {}
    found = session.execute(select(User.id, User.username).where(User.id.in_(ids)))
    return {int(i): str(name) for i, name in found}


def actions(session: Session, actor: User) -> list[str]:
    """The actions the log holds, for a filter's choices (a few dozen: code defines them)."""
    require(actor, READ_ROLES)
    query = select(AuditLog.action).distinct().order_by(AuditLog.action).limit(500)
    return [str(a) for a in session.scalars(query)]
