"""``/api/v1/limits``: the engineer's cell limits (one resource, no id).

Every reading role may read them; engineers and admins replace them. ``PUT`` takes every
value and the version it is based on, as ``If-Match: <version>`` or a ``version`` field; a
stale version is a 409 problem, neither is a 428. Responses send the version as ``ETag``. A
limit above the served cell file's cap (force, command speed) is a 422 naming the field, the
value and the cap.
Stored recipe versions are not changed by new limits: a version past them is refused when it
is edited, validated (an error in the report) or run.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Header, Request, Response

from app.api.deps import CurrentUser, SessionDep, require_roles
from app.api.recipe_schemas import LimitsPublic, LimitsUpdate
from app.api.routing import api_router
from app.api.versioning import required_version
from app.models import CellLimits
from app.services import cell_limits as svc

router = api_router(prefix="/limits", tags=["limits"])

READ = require_roles(*svc.READ_ROLES)
WRITE = require_roles(*svc.WRITE_ROLES)


def get_caps(request: Request) -> svc.CellCaps:
    """The caps of the cell this service serves (its runtime holds the file it was read from)."""
    return svc.CellCaps.of(request.app.state.cell.cell)


Caps = Annotated[svc.CellCaps, Depends(get_caps)]

IfMatch = Annotated[
    str | None, Header(alias="If-Match", description="the limits version the change is based on")
]


def _public(limits: CellLimits, response: Response) -> LimitsPublic:
    response.headers["ETag"] = f'"{limits.version}"'
    return LimitsPublic.model_validate(limits)


@router.get("", dependencies=[READ])
def get_limits(user: CurrentUser, session: SessionDep, response: Response) -> LimitsPublic:
    """The cell limits (created with the defaults on first read); ETag is the version."""
    return _public(svc.get_limits(session, user), response)


@router.put(
    "",
    dependencies=[WRITE],
    responses={
        409: {"description": "the limits changed since the version the request is based on"},
        428: {"description": "no version given (If-Match or the version field)"},
    },
)
def put_limits(
    body: LimitsUpdate,
    user: CurrentUser,
    session: SessionDep,
    response: Response,
    caps: Caps,
    if_match: IfMatch = None,
) -> LimitsPublic:
    """Replace every limit (none above the cell file's caps); audited with the values before
    and after."""
    expected = required_version(body.version, if_match, "limits")
    data = svc.LimitsData(**body.model_dump(exclude={"version"}))
    limits = svc.update_limits(session, user, data, expected_version=expected, caps=caps)
    return _public(limits, response)
