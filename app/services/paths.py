"""Taught paths and their waypoints: the operations the API and the 3D scene share.

Every function takes the acting user, checks the role and the input, and writes an
:class:`~app.models.AuditLog` row (actor, action, object, before, after) into the same session
as the change: both commit together or not at all. A refused call changes nothing and audits
nothing. Poses are millimetres and a rotation vector in radians, robot base frame.

Optimistic concurrency: ``TaughtPath.version`` goes up by one on every change (the path's
own fields or its waypoints); a change based on another version raises
:class:`VersionConflictError`.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt
from sqlalchemy import delete, func, insert, select
from sqlalchemy.orm import Session
from sqlalchemy.orm.attributes import set_committed_value
from sqlalchemy.orm.exc import StaleDataError

from app.formats.pose_csv import POSE_COLUMNS, CsvFormatError, parse_ur_poses_csv
from app.models import (
    WAYPOINT_SOURCES,
    Job,
    RecipeVersion,
    TaughtPath,
    User,
    Waypoint,
    Workpiece,
    utcnow,
)
from app.planning import names_for, planner_input, shown_issues
from app.services.common import (
    ConflictError,
    InvalidInputError,
    NotFoundError,
    VersionConflictError,
    audit,
    has_control_characters,
    page,
    require,
)
from core.planner import (
    PlannedMotion,
    PlannerInput,
    PlanningError,
    Trajectory,
    TrajectorySummary,
    plan_motion,
    plan_summary,
    plan_trajectory,
)
from core.poses import (
    matrix_from_rotvec,
    rotvec_from_matrix,
    rpy_from_rotvec,
)
from core.spin import respin_along_path

READ_ROLES = ("operator", "engineer", "admin", "mes")
WRITE_ROLES = ("operator", "admin")
MAX_WAYPOINTS = 10_000
MAX_NAME_CHARS = 255
OBJECT_TYPE = "path"
#: The waypoints whose spin about the tool axis is the path's, not the operator's: a click
#: fixes only the tool axis (core.spin), so their spin follows the order of the path.
SPIN_FROM_PATH_SOURCES = frozenset({"clicked"})

# Core speaks SI field names; the API speaks millimetres and waypoints.
#: The planner's fields as this API names them; the taught points are the waypoints.
_API_NAMES = names_for("api", points="waypoints")


class PathNotFoundError(NotFoundError):
    pass


@dataclass(frozen=True)
class WaypointData:
    """One pose to store: x, y, z in mm, rx, ry, rz (rotation vector) in rad."""

    x: float
    y: float
    z: float
    rx: float
    ry: float
    rz: float
    source: str = "typed"


# --- helpers ----------------------------------------------------------------------------------


_require = require


def _audit(
    session: Session,
    actor: User,
    action: str,
    object_id: int,
    before: dict[str, Any] | None,
    after: dict[str, Any] | None,
) -> None:
    audit(session, actor, action, OBJECT_TYPE, object_id, before, after)


def _state(path: TaughtPath) -> dict[str, Any]:
    return {
        "name": path.name,
        "workpiece_id": path.workpiece_id,
        "version": path.version,
        "waypoints": len(path.waypoints),
    }


def _pose(w: Waypoint) -> dict[str, Any]:
    return {
        "index": w.index,
        "x": w.x,
        "y": w.y,
        "z": w.z,
        "rx": w.rx,
        "ry": w.ry,
        "rz": w.rz,
        "source": w.source,
    }


def _data(w: Waypoint) -> WaypointData:
    return WaypointData(w.x, w.y, w.z, w.rx, w.ry, w.rz, w.source)


def _check_waypoints(
    waypoints: Iterable[WaypointData], loc: tuple[str | int, ...] = ("waypoints",)
) -> list[WaypointData]:
    rows = list(waypoints)
    if len(rows) > MAX_WAYPOINTS:
        raise InvalidInputError(
            [(loc, f"{loc[-1]}: {len(rows)} waypoints, more than the limit of {MAX_WAYPOINTS}")]
        )
    errors: list[tuple[tuple[str | int, ...], str]] = []
    for i, w in enumerate(rows):
        where = (*loc, i) if len(rows) > 1 or loc == ("waypoints",) else loc
        for name in POSE_COLUMNS:
            value = getattr(w, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                errors.append(((*where, name), f"{name}: must be a number, got {value!r}"))
            elif not math.isfinite(value):
                errors.append(((*where, name), f"{name}: must be finite, got {value}"))
        if w.source not in WAYPOINT_SOURCES:
            errors.append(
                (
                    (*where, "source"),
                    f"source: must be one of {', '.join(WAYPOINT_SOURCES)}, got {w.source!r}",
                )
            )
    if errors:
        raise InvalidInputError(errors)
    return rows


def _check_name(name: str) -> str:
    if not isinstance(name, str) or not name.strip() or len(name) > MAX_NAME_CHARS:
        raise InvalidInputError([(("name",), f"name: 1 to {MAX_NAME_CHARS} characters, not blank")])
    if has_control_characters(name):
        raise InvalidInputError([(("name",), "name: must not contain control characters")])
    return name


def _check_version(path: TaughtPath, expected: int | None) -> None:
    if expected is not None and expected != path.version:
        raise VersionConflictError(
            f"path {path.id} is at version {path.version}, not {expected}: reload and retry"
        )


def _flush(session: Session, path: TaughtPath) -> None:
    try:
        session.flush()
    except StaleDataError:
        raise VersionConflictError(
            f"path {path.id} was changed by someone else meanwhile: reload and retry"
        ) from None


def _touch(session: Session, path: TaughtPath) -> None:
    """Record a change of the path's waypoints on the path itself: its version goes up."""
    path.updated_at = utcnow()
    _flush(session, path)


def respin_clicked(rows: Sequence[WaypointData]) -> list[WaypointData]:
    """``rows`` with the spin of the clicked ones derived from the travel along the path in
    this order (:func:`core.spin.respin_along_path`); the rest as they are."""
    which = np.array([w.source in SPIN_FROM_PATH_SOURCES for w in rows], dtype=bool)
    if not which.any():
        return list(rows)
    p = np.array([[w.x, w.y, w.z] for w in rows], dtype=np.float64)
    R = matrix_from_rotvec(np.array([[w.rx, w.ry, w.rz] for w in rows], dtype=np.float64))
    rotvecs = rotvec_from_matrix(respin_along_path(p, R, which))
    out = list(rows)
    for i in (int(k) for k in np.flatnonzero(which)):
        rx, ry, rz = (float(v) for v in rotvecs[i])
        out[i] = replace(rows[i], rx=rx, ry=ry, rz=rz)
    return out


def _waypoint_row(path: TaughtPath, index: int, w: WaypointData) -> Waypoint:
    return Waypoint(path_id=path.id, index=index, **asdict(w))


def _set_waypoints(session: Session, path: TaughtPath, rows: Sequence[WaypointData]) -> None:
    """Replace the waypoints (indices 0…n-1): old rows go first, the unique index stays unique.

    Two statements, not the ORM collection: clearing and refilling ``path.waypoints`` with
    9,999 rows runs the backref's duplicate check per row (quadratic) and one unit-of-work
    object per row, seconds of Python that held the GIL and delayed every other request,
    stops included (benchmarks/bench_stop.py).
    """
    session.execute(
        delete(Waypoint).where(Waypoint.path_id == path.id),
        execution_options={"synchronize_session": "fetch"},
    )
    if rows:
        session.execute(
            insert(Waypoint),
            [{"path_id": path.id, "index": i, **asdict(w)} for i, w in enumerate(rows)],
        )
    # The collection, if loaded, is stale now; its next read is one SELECT.
    session.expire(path, ["waypoints"])
    _touch(session, path)


def _keep_path(row: Waypoint, path: TaughtPath) -> Waypoint:
    """``row`` with ``row.path`` set, without a query and without loading the collection.

    The session's identity map holds a clean path only weakly: once the service returns, the
    path is gone from it and the endpoint's ``row.path`` (for the ETag) was one more SELECT.
    """
    set_committed_value(row, "path", path)
    return row


def _at(path: TaughtPath, index: int) -> Waypoint:
    if 0 <= index < len(path.waypoints):
        w = path.waypoints[index]
        if w.index == index:
            return w
    raise PathNotFoundError(f"path {path.id} has no waypoint {index}")


# --- reading ----------------------------------------------------------------------------------


def get_path(
    session: Session, actor: User, path_id: int, *, for_update: bool = False
) -> TaughtPath:
    """The path; ``for_update`` locks its row until the transaction ends (PostgreSQL), so
    concurrent changes queue instead of failing on the version check they did not ask for."""
    _require(actor, READ_ROLES)
    path = session.get(TaughtPath, path_id, with_for_update=for_update)
    if path is None:
        raise PathNotFoundError(f"no path {path_id}")
    return path


def list_paths(
    session: Session, actor: User, *, limit: int = 50, offset: int = 0
) -> tuple[list[TaughtPath], int]:
    """One page of paths (oldest first) and the total count."""
    _require(actor, READ_ROLES)
    return page(session, select(TaughtPath).order_by(TaughtPath.id), limit=limit, offset=offset)


_WAYPOINT_COLUMNS = ("index", *POSE_COLUMNS, "source")


def waypoint_dicts(session: Session, path: TaughtPath) -> list[dict[str, Any]]:
    """The path's waypoints as plain dicts, read as rows: a 100-waypoint read is the hottest
    request, and building (then validating) ORM objects for it cost most of its time."""
    columns = [getattr(Waypoint, c) for c in _WAYPOINT_COLUMNS]
    rows = session.execute(
        select(*columns).where(Waypoint.path_id == path.id).order_by(Waypoint.index)
    )
    out = [dict(zip(_WAYPOINT_COLUMNS, row, strict=True)) for row in rows]
    if out:
        rpy = rpy_from_rotvec([[w["rx"], w["ry"], w["rz"]] for w in out])
        for w, angles in zip(out, rpy.tolist(), strict=True):
            w["rpy_rad"] = angles
    return out


def waypoints_csv(session: Session, actor: User, path_id: int) -> str:
    """The waypoints in the ``polishcell plan`` format (header x,y,z,rx,ry,rz; exact floats)."""
    path = get_path(session, actor, path_id)
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(POSE_COLUMNS)
    for w in path.waypoints:
        writer.writerow([repr(float(getattr(w, c))) for c in POSE_COLUMNS])
    return out.getvalue()


# --- changing the path ------------------------------------------------------------------------


def create_path(
    session: Session,
    actor: User,
    name: str,
    *,
    workpiece_id: int | None = None,
    waypoints: Iterable[WaypointData] = (),
) -> TaughtPath:
    _require(actor, WRITE_ROLES)
    _check_name(name)
    rows = _check_waypoints(waypoints)
    if workpiece_id is not None and session.get(Workpiece, workpiece_id) is None:
        raise InvalidInputError([(("workpiece_id",), f"workpiece_id: no workpiece {workpiece_id}")])
    now = utcnow()
    path = TaughtPath(name=name, workpiece_id=workpiece_id, created_at=now, updated_at=now)
    session.add(path)
    path.waypoints.extend(_waypoint_row(path, i, w) for i, w in enumerate(rows))
    session.flush()
    _audit(session, actor, "path.create", path.id, None, _state(path))
    return path


def rename_path(
    session: Session, actor: User, path_id: int, name: str, *, expected_version: int
) -> TaughtPath:
    _require(actor, WRITE_ROLES)
    path = get_path(session, actor, path_id, for_update=True)
    _check_name(name)
    _check_version(path, expected_version)
    before = _state(path)
    path.name = name
    path.updated_at = utcnow()
    _flush(session, path)
    _audit(session, actor, "path.update", path.id, before, _state(path))
    return path


def delete_path(
    session: Session, actor: User, path_id: int, *, expected_version: int | None = None
) -> None:
    _require(actor, WRITE_ROLES)
    path = get_path(session, actor, path_id, for_update=True)
    _check_version(path, expected_version)
    jobs = session.scalar(select(func.count()).select_from(Job).where(Job.path_id == path_id))
    if jobs:
        # A job's record must keep saying which path it polished.
        raise ConflictError(f"path {path_id} is used by {jobs} job(s) and cannot be deleted")
    before = _state(path)
    session.delete(path)
    _flush(session, path)
    _audit(session, actor, "path.delete", path_id, before, None)


# --- changing the waypoints -------------------------------------------------------------------


def append_waypoint(
    session: Session,
    actor: User,
    path_id: int,
    waypoint: WaypointData,
    *,
    expected_version: int | None = None,
) -> Waypoint:
    _require(actor, WRITE_ROLES)
    path = get_path(session, actor, path_id, for_update=True)
    (w,) = _check_waypoints([waypoint], ())
    _check_version(path, expected_version)
    # Counted, not loaded: appending to a long path must not read all of it. The path's row
    # lock (PostgreSQL) or the single writer (SQLite) keeps the count from going stale.
    n = int(
        session.scalar(
            select(func.count()).select_from(Waypoint).where(Waypoint.path_id == path.id)
        )
        or 0
    )
    if n >= MAX_WAYPOINTS:
        raise InvalidInputError([((), f"path {path.id} already has {MAX_WAYPOINTS} waypoints")])
    if n == 1:
        _respin_first(session, path, w)
    row = _waypoint_row(path, n, w)
    session.add(row)
    _touch(session, path)
    if "waypoints" in path.__dict__:
        # The collection was loaded earlier in this session: keep it true to the database.
        session.expire(path, ["waypoints"])
    _audit(
        session,
        actor,
        "path.waypoint.append",
        path.id,
        None,
        {**_pose(row), "version": path.version},
    )
    return _keep_path(row, path)


def _respin_first(session: Session, path: TaughtPath, second: WaypointData) -> None:
    """A clicked first point travels towards the second: its spin is set when that comes
    (until then it had base x, for want of a direction)."""
    first = session.scalars(
        select(Waypoint).where(Waypoint.path_id == path.id, Waypoint.index == 0)
    ).one()
    if first.source not in SPIN_FROM_PATH_SOURCES:
        return
    spun = respin_clicked([_data(first), replace(second, source="typed")])[0]
    first.rx, first.ry, first.rz = spun.rx, spun.ry, spun.rz


def update_waypoint(
    session: Session,
    actor: User,
    path_id: int,
    index: int,
    waypoint: WaypointData,
    *,
    expected_version: int | None = None,
) -> Waypoint:
    _require(actor, WRITE_ROLES)
    path = get_path(session, actor, path_id, for_update=True)
    row = _at(path, index)
    (w,) = _check_waypoints([waypoint], ())
    _check_version(path, expected_version)
    before = {**_pose(row), "version": path.version}
    for key, value in asdict(w).items():
        setattr(row, key, value)
    _touch(session, path)
    _audit(
        session,
        actor,
        "path.waypoint.update",
        path.id,
        before,
        {**_pose(row), "version": path.version},
    )
    return _keep_path(row, path)


def delete_waypoint(
    session: Session,
    actor: User,
    path_id: int,
    index: int,
    *,
    expected_version: int | None = None,
) -> TaughtPath:
    """Delete one waypoint; the ones after it move up by one index."""
    _require(actor, WRITE_ROLES)
    path = get_path(session, actor, path_id, for_update=True)
    row = _at(path, index)
    _check_version(path, expected_version)
    before = {**_pose(row), "version": path.version}
    rest = [_data(w) for w in path.waypoints if w is not row]
    # The travel around the gap changed: clicked points take their spin from it.
    _set_waypoints(session, path, respin_clicked(rest))
    _audit(session, actor, "path.waypoint.delete", path.id, before, {"version": path.version})
    return path


def reorder_waypoints(
    session: Session,
    actor: User,
    path_id: int,
    order: Sequence[int],
    *,
    expected_version: int | None = None,
) -> TaughtPath:
    """``order[k]`` is the current index of the waypoint that moves to index k."""
    _require(actor, WRITE_ROLES)
    path = get_path(session, actor, path_id, for_update=True)
    n = len(path.waypoints)
    if sorted(order) != list(range(n)):
        raise InvalidInputError(
            [(("order",), f"order: must be a permutation of 0…{n - 1} (each index once)")]
        )
    _check_version(path, expected_version)
    before = {"order": list(range(n)), "version": path.version}
    current = [_data(w) for w in path.waypoints]
    # The spin of a clicked point comes from the travel in the new order, as if it had been
    # clicked in that order (issue 19: jumps of over 150° between reordered points).
    _set_waypoints(session, path, respin_clicked([current[i] for i in order]))
    _audit(
        session,
        actor,
        "path.waypoints.reorder",
        path.id,
        before,
        {"order": list(order), "version": path.version},
    )
    return path


def replace_waypoints(
    session: Session,
    actor: User,
    path_id: int,
    waypoints: Iterable[WaypointData],
    *,
    expected_version: int | None = None,
    action: str = "path.waypoints.replace",
) -> TaughtPath:
    _require(actor, WRITE_ROLES)
    path = get_path(session, actor, path_id, for_update=True)
    rows = _check_waypoints(waypoints, ("body",))
    _check_version(path, expected_version)
    before = _state(path)
    _set_waypoints(session, path, rows)
    _audit(session, actor, action, path.id, before, _state(path))
    return path


def import_waypoints_csv(
    session: Session,
    actor: User,
    path_id: int,
    text: str,
    *,
    expected_version: int | None = None,
) -> TaughtPath:
    """Replace the waypoints by a ``polishcell plan`` CSV (source ``imported``)."""
    _require(actor, WRITE_ROLES)
    get_path(session, actor, path_id, for_update=True)
    try:
        poses = parse_ur_poses_csv(text)
    except CsvFormatError as exc:
        raise InvalidInputError([(("body",), str(exc))]) from None
    if poses.shape[0] > MAX_WAYPOINTS:
        raise InvalidInputError(
            [(("body",), f"{poses.shape[0]} rows, more than the limit of {MAX_WAYPOINTS}")]
        )
    rows = [
        WaypointData(**dict(zip(POSE_COLUMNS, map(float, pose), strict=True)), source="imported")
        for pose in poses
    ]
    return replace_waypoints(
        session,
        actor,
        path_id,
        rows,
        expected_version=expected_version,
        action="path.waypoints.import",
    )


# --- planning ---------------------------------------------------------------------------------


def _api_errors(errors: list[str]) -> InvalidInputError:
    return InvalidInputError(
        [
            ((name,), str(issue))
            for issue in shown_issues(errors, _API_NAMES, whole="waypoints", keep_unknown=True)
            for name in issue.fields
        ]
    )


_Planned = TypeVar("_Planned", Trajectory, TrajectorySummary)


def plan(session: Session, actor: User, path_id: int, **options: Any) -> Trajectory:
    """Plan the path's waypoints as ``polishcell plan`` does; raises :class:`InvalidInputError`.

    ``options`` are :func:`read_for_planning`'s. CPU-bound (tens of ms for a handful of points):
    call it off the event loop.
    """
    poses, kw = read_for_planning(session, actor, path_id, **options)
    return plan_poses(poses, **kw)


def summarize(session: Session, actor: User, path_id: int, **options: Any) -> TrajectorySummary:
    """What :func:`plan` reports about the path (:func:`core.planner.plan_summary`): the same
    numbers and warnings in about half the time, for a plan that is shown, not run."""
    poses, kw = read_for_planning(session, actor, path_id, **options)
    return summarize_poses(poses, **kw)


def plan_unsampled(
    session: Session, actor: User, path_id: int, *, max_samples: int, **options: Any
) -> PlannedMotion:
    """What :func:`plan` does before it samples (:func:`core.planner.plan_motion`), refusing a
    grid of more than ``max_samples``: for a trajectory sampled a window at a time."""
    poses, kw = read_for_planning(session, actor, path_id, **options)
    inp = replace(planner_input(poses, **kw), max_samples=max_samples)
    try:
        return plan_motion(inp)
    except PlanningError as exc:
        raise _api_errors(exc.errors) from None


def read_for_planning(
    session: Session,
    actor: User,
    path_id: int,
    *,
    recipe_version_id: int | None = None,
    **options: Any,
) -> tuple[npt.NDArray[np.float64], dict[str, Any]]:
    """The path's poses (n, 6) in mm/rad and the keyword arguments of :func:`plan_poses`
    (``options``: :func:`app.planning.planner_input`'s, its defaults where not given).

    A ``recipe_version_id`` supplies the speed or duration and the ramps instead; giving
    them too is an error. Read-only: no audit row. CPU-bound (tens of ms for a handful of
    points): call it off the event loop.
    """
    path = get_path(session, actor, path_id)
    poses = np.array(
        [[getattr(w, c) for c in POSE_COLUMNS] for w in path.waypoints], dtype=np.float64
    ).reshape(-1, 6)
    if poses.shape[0] < 2:
        raise InvalidInputError(
            [(("waypoints",), f"waypoints: a path needs at least 2, it has {poses.shape[0]}")]
        )
    if recipe_version_id is not None:
        clash = [name for name in _FROM_RECIPE if options.get(name) is not None]
        if clash:
            message = f"{', '.join(clash)}: come from the recipe version; do not send them too"
            raise InvalidInputError([((name,), message) for name in clash])
        recipe = session.get(RecipeVersion, recipe_version_id)
        if recipe is None:
            raise InvalidInputError(
                [
                    (
                        ("recipe_version_id",),
                        f"recipe_version_id: no recipe version {recipe_version_id}",
                    )
                ]
            )
        options.update({name: getattr(recipe, name) for name in _FROM_RECIPE})
    return poses, options


#: What a recipe version sets of a plan (its own field names are the planner options').
_FROM_RECIPE = ("v_max_mm_per_s", "duration_s", "t_acc_s", "t_dec_s")


def plan_poses(poses_mm_rad: npt.ArrayLike, **options: Any) -> Trajectory:
    """Plan waypoints given as an ``(n, 6)`` array of UR poses (mm, rad), base frame.

    What :func:`plan` does once it has read a path; a job's start plans its snapshot with it.
    ``options`` are :func:`planner_input`'s. Raises :class:`InvalidInputError` for what the
    planner refuses.
    """
    return _run_planner(plan_trajectory, planner_input(poses_mm_rad, **options))


def summarize_poses(poses_mm_rad: npt.ArrayLike, **options: Any) -> TrajectorySummary:
    """:func:`plan_poses`'s summary without its poses (:func:`core.planner.plan_summary`)."""
    return _run_planner(plan_summary, planner_input(poses_mm_rad, **options))


def _run_planner(planner: Callable[[PlannerInput], _Planned], inp: PlannerInput) -> _Planned:
    try:
        return planner(inp)
    except PlanningError as exc:
        raise _api_errors(exc.errors) from None
