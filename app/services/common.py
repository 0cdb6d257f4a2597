"""What every service module shares: the refusals, the role check, the audit row, a page.

A service function takes the acting user, checks the role and the input, and adds an
:class:`~app.models.AuditLog` row to the same session as its change, so both commit together
or not at all. A refused call raises a :class:`ServiceError` before changing anything; the API
maps each kind to its HTTP status (:mod:`app.api.service_errors`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, TypeVar

from sqlalchemy import Select, func, select
from sqlalchemy.orm import Session

from app.models import AuditLog, User, utcnow

MAX_PAGE = 200

T = TypeVar("T")

Loc = tuple[str | int, ...]


class ServiceError(Exception):
    """A refused operation; ``str(exc)`` is the one line a user sees."""


class NotFoundError(ServiceError):
    """404: no such object."""


class PermissionDeniedError(ServiceError):
    """403: the actor's role (or token scope) may not do this."""


class ConflictError(ServiceError):
    """409: the request is valid but clashes with the stored state."""


class VersionConflictError(ConflictError):
    """409: the change is based on a version that is no longer current."""


class PreconditionRequiredError(ServiceError):
    """428: a change to a versioned object that does not say which version it is based on."""


class TooLargeError(ServiceError):
    """413: the content is over a size limit."""


class UnavailableError(ServiceError):
    """503: something the request needs is not running now (the cell's worker restarting)."""


class InvalidInputError(ServiceError):
    """422: input that names a field; ``errors`` is ``[(loc, message)]``, loc a tuple."""

    def __init__(self, errors: Sequence[tuple[Loc, str]]) -> None:
        super().__init__("; ".join(dict.fromkeys(message for _loc, message in errors)))
        self.errors = list(errors)


def invalid(field: str, message: str) -> InvalidInputError:
    """One bad field: ``invalid("force_n", "must be positive")`` → "force_n: must be positive"."""
    return InvalidInputError([((field,), f"{field}: {message}")])


def has_control_characters(text: str) -> bool:
    """Whether ``text`` holds C0 control characters or DEL: PostgreSQL's text refuses NUL, and
    none of them belongs in a name, a reference or a header value."""
    return any(ord(c) < 32 or ord(c) == 127 for c in text)


def require(actor: User, roles: Sequence[str]) -> None:
    if not actor.active or actor.role not in roles:
        raise PermissionDeniedError(f"role {actor.role!r} may not do this")


def audit(
    session: Session,
    actor: User | None,
    action: str,
    object_type: str,
    object_id: object,
    before: dict[str, Any] | None,
    after: dict[str, Any] | None,
) -> None:
    """Add the audit row of a change to ``session``; it commits (or not) with the change."""
    session.add(
        AuditLog(
            actor_id=None if actor is None else actor.id,
            action=action,
            object_type=object_type,
            object_id=None if object_id is None else str(object_id),
            before=before,
            after=after,
            at=utcnow(),
        )
    )


def check_page(limit: int, offset: int) -> None:
    if isinstance(limit, bool) or not isinstance(limit, int) or not 1 <= limit <= MAX_PAGE:
        raise InvalidInputError([(("limit",), f"limit: must be 1 to {MAX_PAGE}")])
    if isinstance(offset, bool) or not isinstance(offset, int) or offset < 0:
        raise InvalidInputError([(("offset",), "offset: must be 0 or more")])


def page(session: Session, query: Select[T], *, limit: int, offset: int) -> tuple[list[T], int]:
    """One page of ``query`` (which must already be ordered) and the count of all its rows."""
    check_page(limit, offset)
    total = int(
        session.scalar(select(func.count()).select_from(query.order_by(None).subquery())) or 0
    )
    return list(session.scalars(query.limit(limit).offset(offset))), total
