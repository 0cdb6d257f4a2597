"""Workpieces: uploaded meshes (STL, OBJ, PLY) and their poses, shared by the API and the 3D scene.

A mesh file is validated with trimesh and stored unchanged under its SHA-256,
``<data_dir>/meshes/<sha256>.<ext>``: the same bytes uploaded twice make two workpieces (two
poses of one part) and one file. The file is written before the row, so a committed row never
points at a file that was not there; a refused upload writes no file, no row and no audit.

The pose is where the mesh's own frame sits in the robot base frame: millimetres and a rotation
vector in radians (the UR pendant's convention). Every change audits its before and after in
the caller's session and needs the version it is based on (:class:`VersionConflictError`).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import math
import os
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from sqlalchemy import select
from sqlalchemy.orm import Session
from sqlalchemy.orm.exc import StaleDataError

from app.models import MESH_FORMATS, MESH_UNITS, User, Workpiece, utcnow
from app.services.common import (
    InvalidInputError,
    NotFoundError,
    TooLargeError,
    VersionConflictError,
    audit,
    has_control_characters,
    invalid,
    page,
    require,
)
from app.services.mesh_facts import (
    MeshError,
    MeshFacts,
    check_arrays,
    declared_faces,
    degenerate,
    is_binary_stl,
    mesh_facts,
    read_binary_triangles,
)
from core.poses import MM_PER_M

READ_ROLES = ("operator", "engineer", "admin", "mes")
WRITE_ROLES = ("operator", "engineer", "admin")
#: The most faces any stored mesh may have; an upload's own limit is
#: ``Settings.max_mesh_faces`` (2 million by default), at most this.
MAX_FACES = 5_000_000
MAX_NAME_CHARS = 255
MESH_DIR = "meshes"
OBJECT_TYPE = "workpiece"
# Ids are 32-bit columns: a larger one cannot exist, and PostgreSQL refuses to compare with it.
_MAX_ID = 2**31 - 1


class WorkpieceNotFoundError(NotFoundError):
    pass


class StoredMeshError(RuntimeError):
    """The stored file no longer matches its hash: the data directory is damaged."""


@dataclass(frozen=True)
class Pose:
    """Mesh frame in the base frame: x, y, z in mm, rx, ry, rz (rotation vector) in rad."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    rx: float = 0.0
    ry: float = 0.0
    rz: float = 0.0


_POSE_COLUMNS = {
    "x": "pose_x_mm",
    "y": "pose_y_mm",
    "z": "pose_z_mm",
    "rx": "pose_rx_rad",
    "ry": "pose_ry_rad",
    "rz": "pose_rz_rad",
}


# --- helpers ----------------------------------------------------------------------------------


def _file_error(message: str) -> InvalidInputError:
    return invalid("file", message)


def pose_of(wp: Workpiece) -> Pose:
    return Pose(**{name: getattr(wp, column) for name, column in _POSE_COLUMNS.items()})


def _state(wp: Workpiece) -> dict[str, Any]:
    return {
        "name": wp.name,
        "original_filename": wp.original_filename,
        "mesh_sha256": wp.mesh_sha256,
        "format": wp.format,
        "units": wp.units,
        "size_bytes": wp.size_bytes,
        "n_faces": wp.n_faces,
        "pose": asdict(pose_of(wp)),
        "version": wp.version,
    }


def _check_name(name: object) -> str:
    if (
        not isinstance(name, str)
        or not name.strip()
        or len(name) > MAX_NAME_CHARS
        or has_control_characters(name)
    ):
        raise invalid("name", f"1 to {MAX_NAME_CHARS} characters, not blank, no control characters")
    return name


def _split_filename(filename: str) -> tuple[str, str, str]:
    """``(base name, stem, format)``; browsers may send a whole client-side path."""
    base = filename.replace("\\", "/").rsplit("/", 1)[-1].strip()
    allowed = ", ".join(f".{f}" for f in MESH_FORMATS)
    if not base:
        raise _file_error(f"the upload has no file name; send one ending in {allowed}")
    if len(base) > MAX_NAME_CHARS or has_control_characters(base):
        raise _file_error(
            f"the file name must be at most {MAX_NAME_CHARS} characters, no control characters"
        )
    stem, dot, ext = base.rpartition(".")
    fmt = ext.lower() if dot else ""
    if fmt not in MESH_FORMATS:
        raise _file_error(f"{base!r} is not a mesh file: the name must end in {allowed}")
    return base, stem or base, fmt


def _check_pose(pose: Pose) -> Pose:
    errors: list[tuple[tuple[str | int, ...], str]] = []
    for name, value in asdict(pose).items():
        if isinstance(value, bool) or not isinstance(value, int | float):
            errors.append(((name,), f"{name}: must be a number, got {value!r}"))
        elif not math.isfinite(value):
            errors.append(((name,), f"{name}: must be finite, got {value}"))
    if errors:
        raise InvalidInputError(errors)
    return Pose(**{k: float(v) for k, v in asdict(pose).items()})


def _check_version(wp: Workpiece, expected: int) -> None:
    if expected != wp.version:
        raise VersionConflictError(
            f"workpiece {wp.id} is at version {wp.version}, not {expected}: reload and retry"
        )


def _flush(session: Session, wp: Workpiece) -> None:
    try:
        session.flush()
    except StaleDataError:
        raise VersionConflictError(
            f"workpiece {wp.id} was changed by someone else meanwhile: reload and retry"
        ) from None


# --- the mesh ---------------------------------------------------------------------------------


def _undecodable(data: bytes, fmt: str) -> str | None:
    """Why text-only input is not text, else None (trimesh's own fallback needs a codec guesser
    this service does not install, and would only guess)."""
    if fmt == "ply" or (fmt == "stl" and is_binary_stl(data)):
        return None
    try:
        data.decode("utf-8")
    except UnicodeDecodeError as exc:
        if fmt == "stl":
            return (
                "not a binary STL (its size does not match the face count in its header) "
                f"and not UTF-8 text (byte {exc.start})"
            )
        return f"not UTF-8 text (byte {exc.start})"
    return None


def _reason(exc: Exception) -> str:
    text = " ".join(str(exc).split())[:200]
    return text or type(exc).__name__


def _load_unprocessed(data: bytes, fmt: str) -> trimesh.Trimesh:
    unreadable = f"not a readable {fmt.upper()} mesh"
    why = _undecodable(data, fmt)
    if why is not None:
        raise _file_error(f"{unreadable}: {why}")
    try:
        # Unprocessed first: processing would silently drop non-finite vertices.
        mesh = trimesh.load_mesh(io.BytesIO(data), file_type=fmt, process=False)
    except Exception as exc:  # a parser fails on hostile bytes in any way it likes
        raise _file_error(f"{unreadable}: {_reason(exc)}") from None
    if not isinstance(mesh, trimesh.Trimesh):
        raise _file_error(f"{unreadable}: it holds a {type(mesh).__name__}, not a triangle mesh")
    return mesh


def _mesh_error(exc: MeshError, fmt: str) -> InvalidInputError:
    if exc.malformed:
        return _file_error(f"not a readable {fmt.upper()} mesh: {exc}")
    return _file_error(str(exc))


def _check_declared(data: bytes, fmt: str, max_faces: int) -> None:
    declared = declared_faces(data, fmt)
    if declared is not None and declared > max_faces:
        raise _file_error(
            f"{declared:,} faces, more than the limit of {max_faces:,} (refused from the "
            "file's header, before it was parsed)"
        )


def check_mesh(data: bytes, fmt: str, *, max_faces: int = MAX_FACES) -> MeshFacts:
    """What an upload stores about the mesh in ``data`` (:class:`MeshFacts`, file units),
    else InvalidInputError naming ``file``.

    The face count the header declares is checked against ``max_faces`` before anything is
    parsed. A binary PLY of triangles or a binary STL is read as views of ``data`` and
    summarised without trimesh's tables (:mod:`app.services.mesh_facts`): the peak is about
    twice the file. A mesh that is one point or has no area is refused.
    """
    _check_declared(data, fmt, max_faces)
    try:
        arrays = read_binary_triangles(data, fmt)
        if arrays is None:
            mesh = _load_unprocessed(data, fmt)
            arrays = (np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces))
            del mesh
        vertices, faces = arrays
        check_arrays(vertices, faces, max_faces)
        facts = mesh_facts(vertices, faces)
    except MeshError as exc:
        raise _mesh_error(exc, fmt) from None
    why = degenerate(facts)
    if why is not None:
        raise _file_error(f"not a surface: {why}")
    return facts


def parse_mesh(data: bytes, fmt: str, *, max_faces: int = MAX_FACES) -> trimesh.Trimesh:
    """The mesh in ``data`` (vertices merged, in the file's units), else InvalidInputError.

    A binary PLY of triangles or a binary STL is built from :func:`read_binary_triangles`:
    trimesh's own PLY loader keeps the file's raw elements in ``metadata`` (354 MB for a
    38 MB file of 2 million faces, and the scene caches four meshes); built from the
    arrays it keeps 72 MB. Other files are loaded by trimesh, without that raw copy.
    """
    _check_declared(data, fmt, max_faces)
    unreadable = f"not a readable {fmt.upper()} mesh"
    try:
        arrays = read_binary_triangles(data, fmt)
        if arrays is None:
            mesh = _load_unprocessed(data, fmt)
            mesh.metadata.pop("_ply_raw", None)
        else:
            mesh = trimesh.Trimesh(
                np.asarray(arrays[0], dtype=np.float64),
                np.asarray(arrays[1], dtype=np.int64),
                process=False,
            )
        del arrays
        check_arrays(np.asarray(mesh.vertices), np.asarray(mesh.faces), max_faces)
    except MeshError as exc:
        raise _mesh_error(exc, fmt) from None
    try:
        mesh.process()
    except Exception as exc:
        raise _file_error(f"{unreadable}: {_reason(exc)}") from None
    return mesh


def _bounds_mm(bounds: np.ndarray, units: str) -> list[list[float]]:
    scale = MM_PER_M if units == "m" else 1.0
    return [[float(v) * scale for v in row] for row in np.asarray(bounds)]


def mesh_file(data_dir: Path, sha256: str, fmt: str) -> Path:
    return Path(data_dir) / MESH_DIR / f"{sha256}.{fmt}"


def _fsync_dir(directory: Path) -> None:
    # Makes the rename durable; not every platform can open a directory.
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _store(target: Path, data: bytes) -> None:
    """Write ``data`` to ``target`` atomically; a complete file of that hash is kept as it is."""
    target.parent.mkdir(parents=True, exist_ok=True)
    with contextlib.suppress(FileNotFoundError):
        if target.stat().st_size == len(data):
            return
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".part")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    _fsync_dir(target.parent)


# --- reading ----------------------------------------------------------------------------------


def get_workpiece(session: Session, actor: User, workpiece_id: int) -> Workpiece:
    require(actor, READ_ROLES)
    wp = session.get(Workpiece, workpiece_id) if 1 <= workpiece_id <= _MAX_ID else None
    if wp is None:
        raise WorkpieceNotFoundError(f"no workpiece {workpiece_id}")
    return wp


def list_workpieces(
    session: Session, actor: User, *, limit: int = 50, offset: int = 0
) -> tuple[list[Workpiece], int]:
    """One page of workpieces (oldest first) and the total count."""
    require(actor, READ_ROLES)
    return page(session, select(Workpiece).order_by(Workpiece.id), limit=limit, offset=offset)


def mesh_path(session: Session, actor: User, workpiece_id: int, data_dir: Path) -> Path:
    """The stored mesh file of a workpiece; NotFoundError if it is missing from ``data_dir``."""
    wp = get_workpiece(session, actor, workpiece_id)
    path = mesh_file(data_dir, wp.mesh_sha256, wp.format)
    if not path.is_file():
        raise WorkpieceNotFoundError(
            f"workpiece {wp.id}: its mesh file {path.name} is missing from the data directory"
        )
    return path


def load_mesh_m(
    session: Session, actor: User, workpiece_id: int, data_dir: Path
) -> trimesh.Trimesh:
    """The workpiece's mesh with vertices in metres, in its own frame (not posed)."""
    wp = get_workpiece(session, actor, workpiece_id)
    data = mesh_path(session, actor, workpiece_id, data_dir).read_bytes()
    if hashlib.sha256(data).hexdigest() != wp.mesh_sha256:
        raise StoredMeshError(f"workpiece {wp.id}: the stored mesh file does not match its hash")
    mesh = parse_mesh(data, wp.format)
    if wp.units == "mm":
        mesh.vertices = np.asarray(mesh.vertices) / MM_PER_M
    return mesh


# --- changing ---------------------------------------------------------------------------------


def create_workpiece(
    session: Session,
    actor: User,
    data: bytes,
    filename: str,
    *,
    data_dir: Path,
    max_bytes: int,
    max_faces: int = MAX_FACES,
    name: str | None = None,
    units: str = "mm",
) -> Workpiece:
    """A new workpiece from a mesh file's bytes, posed at the base frame's origin."""
    require(actor, WRITE_ROLES)
    if len(data) > max_bytes:
        raise TooLargeError(f"file: over the limit of {max_bytes} bytes")
    original, stem, fmt = _split_filename(filename)
    name = _check_name(stem if name is None else name)
    if units not in MESH_UNITS:
        raise invalid("units", f"must be one of {', '.join(MESH_UNITS)}, got {units!r}")
    if not data:
        raise _file_error("the file is empty")
    facts = check_mesh(data, fmt, max_faces=max_faces)
    sha256 = hashlib.sha256(data).hexdigest()
    _store(mesh_file(data_dir, sha256, fmt), data)
    now = utcnow()
    wp = Workpiece(
        name=name,
        mesh_sha256=sha256,
        original_filename=original,
        format=fmt,
        units=units,
        size_bytes=len(data),
        n_vertices=facts.n_vertices,
        n_faces=facts.n_faces,
        watertight=facts.watertight,
        # The column is typed as a dict, but the models document (and store) [min, max] rows.
        bounds_mm=_bounds_mm(facts.bounds, units),
        created_at=now,
        updated_at=now,
    )
    session.add(wp)
    session.flush()
    audit(session, actor, "workpiece.create", OBJECT_TYPE, wp.id, None, _state(wp))
    return wp


def set_pose(
    session: Session, actor: User, workpiece_id: int, pose: Pose, *, expected_version: int
) -> Workpiece:
    """Place the workpiece: ``pose`` is its mesh frame in the base frame (mm, rad)."""
    require(actor, WRITE_ROLES)
    wp = get_workpiece(session, actor, workpiece_id)
    pose = _check_pose(pose)
    _check_version(wp, expected_version)
    before = {"pose": asdict(pose_of(wp)), "version": wp.version}
    for name, column in _POSE_COLUMNS.items():
        setattr(wp, column, getattr(pose, name))
    wp.updated_at = utcnow()
    _flush(session, wp)
    after = {"pose": asdict(pose_of(wp)), "version": wp.version}
    audit(session, actor, "workpiece.pose", OBJECT_TYPE, wp.id, before, after)
    return wp


def rename_workpiece(
    session: Session, actor: User, workpiece_id: int, name: str, *, expected_version: int
) -> Workpiece:
    require(actor, WRITE_ROLES)
    wp = get_workpiece(session, actor, workpiece_id)
    _check_name(name)
    _check_version(wp, expected_version)
    before = {"name": wp.name, "version": wp.version}
    wp.name = name
    wp.updated_at = utcnow()
    _flush(session, wp)
    audit(
        session,
        actor,
        "workpiece.update",
        OBJECT_TYPE,
        wp.id,
        before,
        {"name": wp.name, "version": wp.version},
    )
    return wp
