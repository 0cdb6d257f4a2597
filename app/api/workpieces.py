"""``/api/v1/workpieces``: uploaded meshes (STL, OBJ, PLY) and their poses in the base frame.

Operators, engineers, admins and the MES read; operators, engineers and admins upload and
change. The upload is ``multipart/form-data`` and limited to ``Settings.max_upload_bytes``
(413 past it). A change needs the version it is based on (``If-Match: <version>`` or a
``version`` field; neither is a 428); a stale version is a 409 problem. Responses carrying a
workpiece send its version as ``ETag``; the mesh download sends the file's SHA-256.
"""

from __future__ import annotations

from collections.abc import Callable, Coroutine
from typing import Annotated, Any
from urllib.parse import quote

from fastapi import APIRouter, Form, Header, Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse
from sqlalchemy.orm import Session
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.api.deps import CurrentUser, SessionDep, require_roles
from app.api.pagination import Limit, Offset, Page
from app.api.routing import Route
from app.api.versioning import required_version
from app.api.workpiece_schemas import (
    WorkpieceCreate,
    WorkpiecePoseUpdate,
    WorkpiecePublic,
    WorkpieceUpdate,
)
from app.config.settings import Settings
from app.malloc_tuning import release_after_large_upload
from app.models import User, Workpiece
from app.services import workpieces as svc


class _Route(Route):
    """A body the parser cannot split (broken multipart) is bad input like any other: 422."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def route(request: Request) -> Response:
            try:
                return await handler(request)
            except StarletteHTTPException as exc:
                if exc.status_code != 400:
                    raise
                detail = exc.detail if isinstance(exc.detail, str) else "unreadable body"
                error = {"type": "body_unreadable", "loc": ("body",), "msg": detail, "input": None}
                raise RequestValidationError([error]) from None

        return route


router = APIRouter(prefix="/workpieces", tags=["workpieces"], route_class=_Route)

READ = require_roles(*svc.READ_ROLES)
WRITE = require_roles(*svc.WRITE_ROLES)
MEDIA_TYPES = {"stl": "model/stl", "obj": "model/obj", "ply": "application/ply"}

IfMatch = Annotated[
    str | None,
    Header(alias="If-Match", description="the workpiece version the change is based on"),
]


def _settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


def _etag(response: Response, wp: Workpiece) -> None:
    response.headers["ETag"] = f'"{wp.version}"'


def _disposition(filename: str) -> str:
    """``attachment; filename="…"``, plus RFC 6266's ``filename*`` for a non-ASCII name."""
    fallback = "".join(c if 32 <= ord(c) < 127 and c not in '"\\' else "_" for c in filename)
    value = f'attachment; filename="{fallback}"'
    if fallback != filename:
        value += f"; filename*=UTF-8''{quote(filename, safe='')}"
    return value


def _create(form: WorkpieceCreate, user: User, session: Session, settings: Settings) -> Workpiece:
    # One byte past the limit is enough to know it is over.
    data = form.file.file.read(settings.max_upload_bytes + 1)
    return svc.create_workpiece(
        session,
        user,
        data,
        form.file.filename or "",
        data_dir=settings.data_dir,
        max_bytes=settings.max_upload_bytes,
        max_faces=settings.max_mesh_faces,
        name=form.name,
        units=form.units,
    )


@router.post("", status_code=201, dependencies=[WRITE])
def upload_workpiece(
    form: Annotated[WorkpieceCreate, Form(media_type="multipart/form-data")],
    request: Request,
    user: CurrentUser,
    session: SessionDep,
    response: Response,
) -> WorkpiecePublic:
    """Upload a mesh as a new workpiece, posed at the base frame's origin."""
    settings = _settings(request)
    try:
        wp = _create(form, user, session, settings)
    finally:
        # The file and its arrays are freed by now; give large ones back to the system.
        release_after_large_upload(form.file.size or 0)
    _etag(response, wp)
    response.headers["Location"] = f"{request.url.path}/{wp.id}"
    return WorkpiecePublic.of(wp)


@router.get("", dependencies=[READ])
def list_workpieces(
    user: CurrentUser, session: SessionDep, limit: Limit = 50, offset: Offset = 0
) -> Page[WorkpiecePublic]:
    """List the workpieces, oldest first."""
    rows, total = svc.list_workpieces(session, user, limit=limit, offset=offset)
    return Page[WorkpiecePublic](
        items=[WorkpiecePublic.of(wp) for wp in rows], total=total, limit=limit, offset=offset
    )


@router.get("/{workpiece_id}", dependencies=[READ])
def get_workpiece(
    workpiece_id: int, user: CurrentUser, session: SessionDep, response: Response
) -> WorkpiecePublic:
    """One workpiece: its mesh's summary and its pose."""
    wp = svc.get_workpiece(session, user, workpiece_id)
    _etag(response, wp)
    return WorkpiecePublic.of(wp)


@router.patch("/{workpiece_id}", dependencies=[WRITE])
def update_workpiece(
    workpiece_id: int,
    body: WorkpieceUpdate,
    user: CurrentUser,
    session: SessionDep,
    response: Response,
    if_match: IfMatch = None,
) -> WorkpiecePublic:
    """Rename a workpiece."""
    expected = required_version(body.version, if_match, "workpiece")
    wp = svc.rename_workpiece(session, user, workpiece_id, body.name, expected_version=expected)
    _etag(response, wp)
    return WorkpiecePublic.of(wp)


@router.put("/{workpiece_id}/pose", dependencies=[WRITE])
def set_pose(
    workpiece_id: int,
    body: WorkpiecePoseUpdate,
    user: CurrentUser,
    session: SessionDep,
    response: Response,
    if_match: IfMatch = None,
) -> WorkpiecePublic:
    """Place a workpiece: its mesh frame in the base frame (mm, rotation vector in rad)."""
    expected = required_version(body.version, if_match, "workpiece")
    pose = svc.Pose(**body.model_dump(exclude={"version"}))
    wp = svc.set_pose(session, user, workpiece_id, pose, expected_version=expected)
    _etag(response, wp)
    return WorkpiecePublic.of(wp)


@router.get(
    "/{workpiece_id}/mesh",
    dependencies=[READ],
    response_class=FileResponse,
    responses={
        200: {
            "description": "the stored file, byte for byte",
            "content": {t: {} for t in (*MEDIA_TYPES.values(), "application/octet-stream")},
        },
    },
)
def download_mesh(
    workpiece_id: int, request: Request, user: CurrentUser, session: SessionDep
) -> FileResponse:
    """Download the workpiece's mesh file as it was uploaded."""
    wp = svc.get_workpiece(session, user, workpiece_id)
    path = svc.mesh_path(session, user, workpiece_id, _settings(request).data_dir)
    return FileResponse(
        path,
        media_type=MEDIA_TYPES.get(wp.format, "application/octet-stream"),
        headers={
            "ETag": f'"{wp.mesh_sha256}"',
            "Content-Disposition": _disposition(wp.original_filename),
        },
        stat_result=path.stat(),
    )
