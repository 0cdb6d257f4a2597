"""``/api/v1/paths``: taught paths and their waypoints (JSON and the ``polishcell plan`` CSV).

Operators, engineers, admins and the MES read; operators and admins change. Every change is
audited in its own transaction (:mod:`app.services.paths`). ``PATCH`` needs the version it is
based on (``If-Match: <version>`` or a ``version`` field); replacing the waypoints (JSON or
CSV) needs ``If-Match`` (428 without, 412 when stale); the other changes check ``If-Match``
when it is sent. A stale version is otherwise a 409 problem. Responses carrying a path send
its version as ``ETag``.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Body, Header, HTTPException, Request, Response
from fastapi import Path as PathParam
from fastapi.responses import JSONResponse

from app.api.body_cache import BodyCache
from app.api.deps import CurrentUser, SessionDep, require_roles
from app.api.pagination import Limit, Offset
from app.api.params import PathId
from app.api.path_schemas import (
    MAX_WAYPOINTS,
    PathCreate,
    PathList,
    PathPublic,
    PathSummary,
    PathUpdate,
    WaypointCreate,
    WaypointPublic,
    WaypointReorder,
    WaypointUpdate,
)
from app.api.routing import api_router
from app.api.versioning import (
    PRECONDITION_FAILED,
    if_match_version,
    precondition_failed,
    required_if_match,
    required_version,
)
from app.models import TaughtPath
from app.services import paths as svc

router = api_router(prefix="/paths", tags=["paths"])

READ = require_roles(*svc.READ_ROLES)
WRITE = require_roles(*svc.WRITE_ROLES)
CSV_MEDIA_TYPE = "text/csv"

IfMatch = Annotated[
    str | None, Header(alias="If-Match", description="the path version the change is based on")
]
WaypointList = Annotated[list[WaypointCreate], Body(max_length=MAX_WAYPOINTS)]
CsvBody = Annotated[bytes, Body(media_type=CSV_MEDIA_TYPE)]
WaypointIndex = Annotated[int, PathParam(ge=0, le=MAX_WAYPOINTS, description="waypoint index")]


def _etag(response: Response, path: TaughtPath) -> None:
    response.headers["ETag"] = f'"{path.version}"'


def _data(w: WaypointCreate) -> svc.WaypointData:
    return svc.WaypointData(**w.model_dump())


def _waypoints(path: TaughtPath) -> list[WaypointPublic]:
    return [WaypointPublic.model_validate(w) for w in path.waypoints]


# --- paths ------------------------------------------------------------------------------------


@router.post("", status_code=201, dependencies=[WRITE])
def create_path(
    body: PathCreate, request: Request, user: CurrentUser, session: SessionDep, response: Response
) -> PathPublic:
    """Create a path, optionally on a workpiece and with its first waypoints."""
    path = svc.create_path(
        session,
        user,
        body.name,
        workpiece_id=body.workpiece_id,
        waypoints=[_data(w) for w in body.waypoints],
    )
    _etag(response, path)
    response.headers["Location"] = f"{request.url.path}/{path.id}"
    return PathPublic.model_validate(path)


@router.get("", dependencies=[READ])
def list_paths(
    user: CurrentUser,
    session: SessionDep,
    limit: Limit = 50,
    offset: Offset = 0,
) -> PathList:
    """One page of paths (oldest first), without their waypoints."""
    rows, total = svc.list_paths(session, user, limit=limit, offset=offset)
    return PathList(
        items=[PathSummary.model_validate(p) for p in rows],
        total=total,
        limit=limit,
        offset=offset,
    )


@router.get("/{path_id}", dependencies=[READ], response_model=PathPublic)
def get_path(path_id: PathId, request: Request, user: CurrentUser, session: SessionDep) -> Response:
    """A path with its waypoints; the ETag is its version."""
    path = svc.get_path(session, user, path_id)
    summary = PathSummary.model_validate(path).model_dump(mode="json")
    # Everything the body is made of besides the waypoints, which change only with the
    # version (app.api.body_cache).
    key = ("path", *summary.values())
    cache: BodyCache = request.app.state.bodies
    body = cache.get(key)
    if body is None:
        # Built from rows and sent as is: the same body as PathPublic (a test compares
        # them), without validating a hundred waypoints that came out of the database.
        summary["waypoints"] = svc.waypoint_dicts(session, path)
        body = bytes(JSONResponse(summary).body)
        cache.put(key, body)
    return Response(body, media_type="application/json", headers={"ETag": f'"{path.version}"'})


@router.patch("/{path_id}", dependencies=[WRITE])
def update_path(
    path_id: PathId,
    body: PathUpdate,
    user: CurrentUser,
    session: SessionDep,
    response: Response,
    if_match: IfMatch = None,
) -> PathPublic:
    """Rename a path; needs the version it is based on (If-Match or version)."""
    expected = required_version(body.version, if_match, "path")
    path = svc.rename_path(session, user, path_id, body.name, expected_version=expected)
    _etag(response, path)
    return PathPublic.model_validate(path)


@router.delete("/{path_id}", status_code=204, dependencies=[WRITE])
def delete_path(
    path_id: PathId, user: CurrentUser, session: SessionDep, if_match: IfMatch = None
) -> Response:
    """Delete a path and its waypoints (409 if a job used it)."""
    svc.delete_path(session, user, path_id, expected_version=if_match_version(if_match, "path"))
    return Response(status_code=204)


# --- waypoints --------------------------------------------------------------------------------


@router.get("/{path_id}/waypoints", dependencies=[READ])
def get_waypoints(
    path_id: PathId, user: CurrentUser, session: SessionDep, response: Response
) -> list[WaypointPublic]:
    """The waypoints in order (mm, rad, base frame)."""
    path = svc.get_path(session, user, path_id)
    _etag(response, path)
    return _waypoints(path)


@router.put("/{path_id}/waypoints", dependencies=[WRITE], responses=PRECONDITION_FAILED)
def replace_waypoints(
    path_id: PathId,
    body: WaypointList,
    user: CurrentUser,
    session: SessionDep,
    response: Response,
    if_match: IfMatch = None,
) -> list[WaypointPublic]:
    """Replace all waypoints by a JSON list (at most 10,000); needs If-Match (428 without,
    412 when stale): it replaces everything, so it must know what it replaces."""
    expected = required_if_match(if_match, "path", lambda: svc.get_path(session, user, path_id))
    with precondition_failed():
        path = svc.replace_waypoints(
            session, user, path_id, [_data(w) for w in body], expected_version=expected
        )
    _etag(response, path)
    return _waypoints(path)


@router.post("/{path_id}/waypoints", status_code=201, dependencies=[WRITE])
def append_waypoint(
    path_id: PathId,
    body: WaypointCreate,
    user: CurrentUser,
    session: SessionDep,
    response: Response,
    if_match: IfMatch = None,
) -> WaypointPublic:
    """Append one waypoint at the end."""
    row = svc.append_waypoint(
        session, user, path_id, _data(body), expected_version=if_match_version(if_match, "path")
    )
    _etag(response, row.path)
    return WaypointPublic.model_validate(row)


@router.post("/{path_id}/waypoints/reorder", dependencies=[WRITE])
def reorder_waypoints(
    path_id: PathId,
    body: WaypointReorder,
    user: CurrentUser,
    session: SessionDep,
    response: Response,
    if_match: IfMatch = None,
) -> list[WaypointPublic]:
    """Reorder: order[k] is the current index of the waypoint that moves to k."""
    path = svc.reorder_waypoints(
        session, user, path_id, body.order, expected_version=if_match_version(if_match, "path")
    )
    _etag(response, path)
    return _waypoints(path)


@router.put("/{path_id}/waypoints/{index}", dependencies=[WRITE])
def update_waypoint(
    path_id: PathId,
    index: WaypointIndex,
    body: WaypointUpdate,
    user: CurrentUser,
    session: SessionDep,
    response: Response,
    if_match: IfMatch = None,
) -> WaypointPublic:
    """Replace the pose (and source) of one waypoint."""
    row = svc.update_waypoint(
        session,
        user,
        path_id,
        index,
        _data(body),
        expected_version=if_match_version(if_match, "path"),
    )
    _etag(response, row.path)
    return WaypointPublic.model_validate(row)


@router.delete("/{path_id}/waypoints/{index}", dependencies=[WRITE])
def delete_waypoint(
    path_id: PathId,
    index: WaypointIndex,
    user: CurrentUser,
    session: SessionDep,
    response: Response,
    if_match: IfMatch = None,
) -> list[WaypointPublic]:
    """Delete one waypoint; the rest are renumbered 0…n-2. Returns the remaining waypoints."""
    path = svc.delete_waypoint(
        session, user, path_id, index, expected_version=if_match_version(if_match, "path")
    )
    _etag(response, path)
    return _waypoints(path)


# --- CSV ----------------------------------------------------------------------------------------


@router.get(
    "/{path_id}/waypoints.csv",
    dependencies=[READ],
    response_class=Response,
    responses={200: {"content": {CSV_MEDIA_TYPE: {}}}},
)
def export_waypoints_csv(path_id: PathId, user: CurrentUser, session: SessionDep) -> Response:
    """The waypoints as CSV in the `polishcell plan` format (x,y,z,rx,ry,rz)."""
    text = svc.waypoints_csv(session, user, path_id)
    return Response(text, media_type=CSV_MEDIA_TYPE)


@router.put("/{path_id}/waypoints.csv", dependencies=[WRITE], responses=PRECONDITION_FAILED)
def import_waypoints_csv(
    path_id: PathId,
    user: CurrentUser,
    session: SessionDep,
    response: Response,
    body: CsvBody = b"",
    if_match: IfMatch = None,
) -> list[WaypointPublic]:
    """Replace the waypoints by a CSV in the ``polishcell plan`` format (source ``imported``);
    needs If-Match (428 without, 412 when stale)."""
    # Before the file is read: a request that cannot succeed costs nothing.
    expected = required_if_match(if_match, "path", lambda: svc.get_path(session, user, path_id))
    try:
        text = body.decode("utf-8")
    except UnicodeDecodeError:
        raise HTTPException(422, "body: not UTF-8 text") from None
    with precondition_failed():
        path = svc.import_waypoints_csv(session, user, path_id, text, expected_version=expected)
    _etag(response, path)
    return _waypoints(path)
