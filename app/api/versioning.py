"""Optimistic concurrency: the version a change is based on, from ``If-Match`` or the body.

``If-Match`` takes ``3``, ``"3"`` or ``W/"3"`` (what the ETag of the object said). A malformed
header is a 422 naming it; header and body field disagreeing is a 422 naming ``version``; a
change that needs a version and got neither is a 428.

The changes that can only say their version in ``If-Match`` (a body that is a list or a CSV
file, a recipe version whose ETag is a digest of its fields) require it
(:func:`required_if_match`, 428 without) and answer a stale one as HTTP does, 412
Precondition Failed (:func:`precondition_failed`): two clients editing from the same ETag,
the second is refused instead of silently replacing the first's change.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from fastapi import HTTPException

from app.services.common import (
    InvalidInputError,
    PreconditionRequiredError,
    VersionConflictError,
)

_VERSION = re.compile("[0-9]{1,10}")


def if_match_version(header: str | None, what: str) -> int | None:
    """The version in ``If-Match``, or None when it was not sent."""
    if header is None:
        return None
    text = header.strip().removeprefix("W/").strip('"')
    if not _VERSION.fullmatch(text):
        raise InvalidInputError(
            [(("header", "If-Match"), f"If-Match: must be a {what} version, got {header!r}")]
        )
    return int(text)


def based_on_version(field: int | None, header: str | None, what: str) -> int | None:
    """The version from the body field or the header (they must agree), or None."""
    from_header = if_match_version(header, what)
    if field is not None and from_header is not None and field != from_header:
        raise InvalidInputError([(("version",), "version: differs from If-Match")])
    return field if field is not None else from_header


def required_version(field: int | None, header: str | None, what: str) -> int:
    """As :func:`based_on_version`, but a change without any version is refused (428)."""
    expected = based_on_version(field, header, what)
    if expected is None:
        raise PreconditionRequiredError(
            f"send the {what} version as If-Match or as the version field"
        )
    return expected


def required_if_match(header: str | None, what: str, look_up: Callable[[], object]) -> int:
    """The version in ``If-Match``; a change without it is refused (428) once ``look_up``
    (which raises for an unknown object: 404 comes first) has found the object."""
    expected = if_match_version(header, what)
    if expected is None:
        look_up()
        raise PreconditionRequiredError(
            f"send the {what} version you are changing as If-Match (its ETag)"
        )
    return expected


def if_match_tag(header: str | None, what: str, pattern: re.Pattern[str]) -> str | None:
    """The opaque tag in ``If-Match`` (``"tag"``, ``W/"tag"`` or ``tag``), which must match
    ``pattern`` (422 naming the header if not), or None when it was not sent."""
    if header is None:
        return None
    tag = header.strip().removeprefix("W/").strip('"')
    if not pattern.fullmatch(tag):
        raise InvalidInputError(
            [(("header", "If-Match"), f"If-Match: must be a {what} ETag, got {header!r}")]
        )
    return tag


@contextmanager
def precondition_failed() -> Iterator[None]:
    """Inside it, a change based on a version that is no longer current is 412, not 409."""
    try:
        yield
    except VersionConflictError as exc:
        raise HTTPException(412, str(exc)) from None


#: The response the routes that require If-Match document besides the shared ones.
PRECONDITION_FAILED: dict[int | str, dict[str, str]] = {
    412: {"description": "If-Match is not the current ETag: reload and retry"}
}
