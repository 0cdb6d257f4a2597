"""What the 3D scene's clicks and drags do, and the one thread that does all its database work.

A viser callback never touches the database, plans a path or draws: it puts a small work item
(:class:`Open`, :class:`Click`, :class:`Select`, :class:`Move`) on the :class:`SceneWorker`'s
queue and returns. One worker thread takes the items in order and performs each in a session
of its own, through the services the API uses, as the user behind that viser client (read
again from the database for every item: a deactivated user is refused):

- a click on the workpiece appends a waypoint (``source="clicked"``) with
  :func:`app.services.paths.append_waypoint`;
- a released transform gizmo moves the selected waypoint with
  :func:`app.services.paths.update_waypoint`, keeping its source (a hand-guided point moved
  in 3D is still hand-guided; the audit row records the move), based on the path version the
  scene showed (a path changed meanwhile by someone else is refused with a version conflict
  and the view reloads);
- opening a view, and every change seen since, reads the focus (workpiece, path, plan, job)
  through the services' read functions, which check the read role.

So the services check the role (operator or admin to edit paths) and write the audit row in
the same transaction as the change. A refused edit is shown to that client as a notification
and changes nothing; it never raises out of the worker. While idle the worker polls, about
once a second, the versions of what each view shows, so a change made through the API (a
waypoint typed in the table) reaches the 3D view too.

The click rule (:func:`pose_from_hit`): the click's ray hits the workpiece mesh at ``p`` with
the face normal ``n`` (turned to face the ray); the tool's z axis is ``-n`` (into the surface),
its x axis the direction of travel (from the previous waypoint to ``p``) projected onto the
tangent plane, or the base x axis projected when there is no previous waypoint (or the travel
is along the normal), and ``y = z × x``. The pose is stored as the pendant shows it: mm and a
rotation vector.
"""

from __future__ import annotations

import logging
import math
import queue
import re
import threading
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Protocol

import numpy as np
import numpy.typing as npt
import trimesh
from sqlalchemy import Engine, select
from sqlalchemy.orm import Session

from app.db import WRITE_OPTION, session_scope
from app.models import Job, RecipeVersion, TaughtPath, User, Waypoint, Workpiece
from app.services import jobs as job_svc
from app.services import paths as path_svc
from app.services import workpieces as wp_svc
from app.services.common import (
    ConflictError,
    InvalidInputError,
    PermissionDeniedError,
    ServiceError,
)
from core.bezier import CompositeBezier
from core.planner import Trajectory
from core.poses import MM_PER_M, matrix_from_rotvec, rotvec_from_matrix, rotvec_from_quat
from core.spin import matrix_from_axis_and_travel

log = logging.getLogger("polishcell.scene")

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "Click",
    "EdgeClick",
    "Focus",
    "FocusData",
    "Hit",
    "MeshCache",
    "Move",
    "Open",
    "SceneHost",
    "SceneWorker",
    "Select",
    "Snap",
    "TrajectoryData",
    "Viewer",
    "WaypointView",
    "WorkItem",
    "WorkpieceData",
    "cast_ray",
    "edge_click",
    "load_focus",
    "pose_from_hit",
    "stamp_of",
    "surface_normal_around",
    "tool_frame",
]

# --- what a client looks at -------------------------------------------------------------------

FocusKind = Literal["cell", "workpiece", "path", "plan", "job"]
_KINDS: dict[str, FocusKind] = {
    "workpiece": "workpiece",
    "path": "path",
    "plan": "plan",
    "job": "job",
}
_MAX_ID = 2**31 - 1
_ID = re.compile(r"[0-9]{1,10}")

#: The planned path is sampled this often for drawing (the job itself runs at the cell's rate).
PREVIEW_RATE_HZ = 50.0
#: At most this many points of a planned path are sent to the browser.
MAX_DRAWN_SAMPLES = 400
#: About this many orientation frames are drawn along a planned path (every N-th sample).
ORIENTATION_FRAMES = 24


def _positive_id(what: str, text: str | None) -> int:
    if text is None or not _ID.fullmatch(text) or not 1 <= int(text) <= _MAX_ID:
        raise ValueError(f"scene: {what} must be a positive integer, got {text!r}")
    return int(text)


_FIT = re.compile(r"(interpolate|composite|approximate)(?:-([0-9]{1,2}))?")


def plan_fit(text: str) -> dict[str, str | int]:
    """The planner's ``fit`` (and ``degree``) a scene address names: ``composite``,
    ``approximate-4``; raises ValueError for anything else."""
    m = _FIT.fullmatch(text)
    if m is None or (m.group(2) is not None and m.group(1) != "approximate"):
        raise ValueError(
            f"scene: fit must be interpolate, composite, approximate or approximate-<degree>, "
            f"got {text!r}"
        )
    out: dict[str, str | int] = {"fit": m.group(1)}
    if m.group(2) is not None:
        out["degree"] = int(m.group(2))
    return out


@dataclass(frozen=True)
class Focus:
    """The one context a browser tab shows: the cell alone, a workpiece, a path being taught,
    a path's plan (preview, read-only; with the speeds of a recipe version if given) or a job
    (its plan and, while it runs, the live TCP)."""

    kind: FocusKind = "cell"
    id: int | None = None
    recipe_version: int | None = None
    #: A plan's fit other than the default (the preview's choice): ``composite``,
    #: ``approximate`` or ``approximate-<degree>``.
    fit: str | None = None

    @classmethod
    def parse(
        cls,
        kind: str | None,
        ident: str | None,
        recipe_version: str | None = None,
        fit: str | None = None,
    ) -> Focus:
        """From a URL's ``/scene/{kind}/{id}[/recipe-version/{n}][/fit/{fit}]``; raises
        ValueError naming what is wrong."""
        if kind is None and ident is None and recipe_version is None and fit is None:
            return cls()
        if kind not in _KINDS:
            raise ValueError(f"scene: {kind!r} is not one of {', '.join(_KINDS)}")
        focus_id = _positive_id(f"{kind} id", ident)
        if recipe_version is None and fit is None:
            return cls(_KINDS[kind], focus_id)
        if kind not in ("path", "plan"):
            raise ValueError("scene: a recipe version or a fit goes with a path's plan only")
        version = None if recipe_version is None else _positive_id("recipe_version", recipe_version)
        if fit is not None:
            plan_fit(fit)  # refuses what is not a fit
            if fit == "interpolate":
                fit = None  # the default: one address for one view
        if version is None and fit is None:
            return cls("plan", focus_id)
        return cls("plan", focus_id, version, fit)

    @classmethod
    def from_query(cls, params: Mapping[str, str]) -> Focus:
        """From a page's query (``?path=3``, ``?plan=3&recipe_version=5&fit=composite``);
        other parameters are ignored. A path with a recipe version or a fit is its plan
        (read-only)."""
        given = [(key, params[key]) for key in _KINDS if key in params]
        version = params.get("recipe_version")
        fit = params.get("fit")
        if not given:
            if version is not None or fit is not None:
                raise ValueError("scene: recipe_version and fit need a path or plan")
            return cls()
        if len(given) > 1:
            raise ValueError(f"scene: one of {', '.join(_KINDS)} at a time")
        return cls.parse(*given[0], version, fit)

    @property
    def page_path(self) -> str:
        """The scene page's path: ``/scene/``, ``/scene/path/3/``,
        ``/scene/plan/3/recipe-version/5/`` (the client's websocket is the same path without
        the final slash)."""
        if self.id is None:
            return "/scene/"
        out = f"/scene/{self.kind}/{self.id}/"
        if self.recipe_version is not None:
            out += f"recipe-version/{self.recipe_version}/"
        if self.fit is not None:
            out += f"fit/{self.fit}/"
        return out

    def __str__(self) -> str:
        if self.id is None:
            return "the cell"
        extra = []
        if self.recipe_version is not None:
            extra.append(f"recipe version {self.recipe_version}")
        if self.fit is not None:
            extra.append(f"fit {self.fit}")
        return f"{self.kind} {self.id}" + (f" ({', '.join(extra)})" if extra else "")


@dataclass(frozen=True)
class Viewer:
    """Who is behind one viser client, and what that client shows."""

    user_id: int
    username: str
    role: str
    focus: Focus

    @property
    def may_edit(self) -> bool:
        """Whether the view offers editing (the services decide again on every edit)."""
        return self.focus.kind == "path" and self.role in path_svc.WRITE_ROLES


# --- what is drawn, as read from the database -------------------------------------------------


@dataclass(frozen=True, eq=False)
class WorkpieceData:
    id: int
    name: str
    mesh: trimesh.Trimesh  # its own frame, m
    T_base_mesh: FloatArray  # (4, 4), m
    key: tuple[str, str]  # (content hash, units): the mesh's identity


@dataclass(frozen=True, eq=False)
class WaypointView:
    index: int
    pose_mm_rad: FloatArray  # (6,)
    source: str


@dataclass(frozen=True, eq=False)
class TrajectoryData:
    """A planned path for drawing: at most :data:`MAX_DRAWN_SAMPLES` points, and the frames
    every ``step``-th sample (m, wxyz)."""

    p_m: FloatArray  # (n, 3)
    frame_p_m: FloatArray  # (k, 3)
    frame_wxyz: FloatArray  # (k, 4)
    step: int
    length_m: float
    duration_s: float
    #: The Bézier curve's control polygon (m): one rational curve's points, or a composite
    #: curve's segments' points joined (the shared ends once).
    control_m: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))


def control_polygon_m(traj: Trajectory) -> FloatArray:
    """The control points of the plan's position curve, in order, shape (k, 3), m."""
    curve = traj.path.fit.curve
    if isinstance(curve, CompositeBezier):
        parts = np.asarray(curve.bezier_segments(), dtype=np.float64)  # (N-1, 4, 3)
        if parts.size == 0:
            return np.zeros((0, 3))
        return np.vstack([parts[0, :1], parts[:, 1:].reshape(-1, 3)])
    return np.asarray(curve.control_points, dtype=np.float64).reshape(-1, 3)


@dataclass(frozen=True, eq=False)
class FocusData:
    """Everything one view draws for its focus. ``stamp`` identifies the stored state it was
    read from (versions), so the worker can tell when to read it again."""

    focus: Focus
    title: str
    stamp: tuple[object, ...] = ()
    workpiece: WorkpieceData | None = None
    path_id: int | None = None
    path_version: int | None = None
    waypoints: tuple[WaypointView, ...] = ()
    trajectory: TrajectoryData | None = None
    note: str = ""


def _T(pose_mm_rad: npt.ArrayLike) -> FloatArray:
    pose = np.asarray(pose_mm_rad, dtype=np.float64)
    T = np.eye(4)
    T[:3, :3] = matrix_from_rotvec(pose[3:])
    T[:3, 3] = pose[:3] / MM_PER_M
    return T


def _workpiece_T(wp: Workpiece) -> FloatArray:
    return _T(
        [wp.pose_x_mm, wp.pose_y_mm, wp.pose_z_mm, wp.pose_rx_rad, wp.pose_ry_rad, wp.pose_rz_rad]
    )


class MeshCache:
    """Workpiece meshes (m, own frame) by content: parsing an STL again for every click or
    reload would cost more than the rest. Used by the worker thread only."""

    def __init__(self, data_dir: Path, size: int = 4) -> None:
        self._data_dir = data_dir
        self._size = size
        self._meshes: OrderedDict[tuple[str, str], trimesh.Trimesh] = OrderedDict()

    def get(self, session: Session, actor: User, wp: Workpiece) -> WorkpieceData:
        key = (wp.mesh_sha256, wp.units)
        mesh = self._meshes.get(key)
        if mesh is None:
            mesh = wp_svc.load_mesh_m(session, actor, wp.id, self._data_dir)
            self._meshes[key] = mesh
            while len(self._meshes) > self._size:
                self._meshes.popitem(last=False)
        self._meshes.move_to_end(key)
        return WorkpieceData(wp.id, wp.name, mesh, _workpiece_T(wp), key)


def _trajectory(traj: Trajectory) -> TrajectoryData:
    n = traj.n_samples
    drawn = np.unique(np.linspace(0, n - 1, min(n, MAX_DRAWN_SAMPLES)).round().astype(int))
    step = max(1, n // ORIENTATION_FRAMES)
    frames = np.arange(0, n, step)
    return TrajectoryData(
        p_m=np.asarray(traj.p_base_m[drawn], dtype=np.float64),
        frame_p_m=np.asarray(traj.p_base_m[frames], dtype=np.float64),
        frame_wxyz=np.asarray(traj.q_base_tcp[frames], dtype=np.float64),
        step=step,
        length_m=float(traj.length_m),
        duration_s=float(traj.duration_s),
        control_m=control_polygon_m(traj),
    )


def _waypoint_views(poses: list[tuple[int, list[float], str]]) -> tuple[WaypointView, ...]:
    return tuple(WaypointView(i, np.asarray(p, dtype=np.float64), s) for i, p, s in poses)


def stamp_of(session: Session, focus: Focus) -> tuple[object, ...]:
    """The versions a view of ``focus`` depends on (no role check: it only says *whether* to
    read again, and the read checks the role)."""

    def workpiece(wp_id: int | None) -> tuple[object, ...]:
        wp = None if wp_id is None else session.get(Workpiece, wp_id)
        return ("no workpiece",) if wp is None else (wp.id, wp.version)

    if focus.id is None:
        return ()
    if focus.kind == "workpiece":
        return workpiece(focus.id)
    if focus.kind in ("path", "plan"):
        path = session.get(TaughtPath, focus.id)
        return ("missing",) if path is None else (path.version, *workpiece(path.workpiece_id))
    job = session.get(Job, focus.id)
    if job is None:
        return ("missing",)
    path = session.get(TaughtPath, job.path_id)
    # The state is in the caption ("job 5 (running)"): a view read while the job was ready
    # must not say so while it runs or after it stopped.
    return (job.id, job.state, *workpiece(None if path is None else path.workpiece_id))


def load_focus(session: Session, actor: User, focus: Focus, meshes: MeshCache) -> FocusData:
    """What a view of ``focus`` draws, read as ``actor`` through the services (which check the
    read role and raise :class:`ServiceError` for what does not exist)."""
    stamp = stamp_of(session, focus)
    if focus.id is None:
        return FocusData(focus, "the cell", stamp)
    if focus.kind == "workpiece":
        wp = wp_svc.get_workpiece(session, actor, focus.id)
        data = meshes.get(session, actor, wp)
        return FocusData(focus, f"workpiece {wp.id} · {wp.name}", stamp, workpiece=data)
    if focus.kind in ("path", "plan"):
        path = path_svc.get_path(session, actor, focus.id)
        rows = path_svc.waypoint_dicts(session, path)
        columns = ("x", "y", "z", "rx", "ry", "rz")
        waypoints = _waypoint_views(
            [(r["index"], [r[c] for c in columns], r["source"]) for r in rows]
        )
        note = ""
        trajectory = None
        if len(waypoints) >= 2:
            try:
                fit = {} if focus.fit is None else plan_fit(focus.fit)
                traj = path_svc.plan(
                    session,
                    actor,
                    path.id,
                    recipe_version_id=focus.recipe_version,
                    rate_hz=PREVIEW_RATE_HZ,
                    **fit,
                )
                trajectory = _trajectory(traj)
            except InvalidInputError as exc:
                note = f"does not plan: {exc}"
        workpiece = None
        if path.workpiece_id is not None:
            workpiece = meshes.get(
                session, actor, wp_svc.get_workpiece(session, actor, path.workpiece_id)
            )
        what = "teaching" if focus.kind == "path" else "plan of"
        fit_note = "" if focus.fit is None else f" · fit {focus.fit}"
        return FocusData(
            focus,
            f"{what} path {path.id} · {path.name} (version {path.version}){fit_note}",
            stamp,
            workpiece=workpiece,
            path_id=path.id,
            path_version=path.version,
            waypoints=waypoints,
            trajectory=trajectory,
            note=note,
        )
    job = job_svc.get_job(session, actor, focus.id)
    poses = np.asarray(job_svc.waypoints_of(job), dtype=np.float64).reshape(-1, 6)
    waypoints = _waypoint_views([(i, list(p), "job") for i, p in enumerate(poses)])
    note = ""
    trajectory = None
    version = session.get(RecipeVersion, job.recipe_version_id)
    options = {k: v for k, v in dict(job.plan_options).items() if k != "rate_hz"}
    try:
        trajectory = _trajectory(
            path_svc.plan_poses(
                poses,
                v_max_mm_per_s=None if version is None else version.v_max_mm_per_s,
                duration_s=None if version is None else version.duration_s,
                t_acc_s=None if version is None else version.t_acc_s,
                t_dec_s=None if version is None else version.t_dec_s,
                rate_hz=PREVIEW_RATE_HZ,
                **options,
            )
        )
    except (InvalidInputError, TypeError) as exc:
        note = f"does not plan: {exc}"
    job_path = session.get(TaughtPath, job.path_id)
    workpiece = None
    if job_path is not None and job_path.workpiece_id is not None:
        workpiece = meshes.get(
            session, actor, wp_svc.get_workpiece(session, actor, job_path.workpiece_id)
        )
    return FocusData(
        focus,
        f"job {job.id} ({job.state}) · path {job.path_id} version {job.path_version}",
        stamp,
        workpiece=workpiece,
        path_id=job.path_id,
        waypoints=waypoints,
        trajectory=trajectory,
        note=note,
    )


# --- click → pose -----------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Hit:
    """Where a ray meets a mesh, base frame: the point (m), the unit face normal turned
    against the ray, and the face."""

    point: FloatArray
    normal: FloatArray
    face: int


def cast_ray(
    mesh: trimesh.Trimesh,
    T_base_mesh: npt.ArrayLike,
    origin: npt.ArrayLike,
    direction: npt.ArrayLike,
) -> Hit | None:
    """The first hit of the ray ``origin + t·direction`` (t ≥ 0, base frame, m) on ``mesh``
    placed at ``T_base_mesh``; None if it misses."""
    T = np.asarray(T_base_mesh, dtype=np.float64)
    R, t = T[:3, :3], T[:3, 3]
    o = np.asarray(origin, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)
    norm = float(np.linalg.norm(d))
    if not (np.all(np.isfinite(o)) and np.all(np.isfinite(d)) and norm > 0.0):
        return None
    d = d / norm
    o_mesh, d_mesh = R.T @ (o - t), R.T @ d
    locations, _rays, faces = mesh.ray.intersects_location(
        o_mesh[None, :], d_mesh[None, :], multiple_hits=True
    )
    if len(locations) == 0:
        return None
    distance = (np.asarray(locations) - o_mesh) @ d_mesh
    ahead = np.flatnonzero(distance >= -1e-12)
    if ahead.size == 0:
        return None
    k = int(ahead[np.argmin(distance[ahead])])
    face = int(faces[k])
    normal = R @ np.asarray(mesh.face_normals[face], dtype=np.float64)
    normal /= np.linalg.norm(normal)
    if float(normal @ d) > 0.0:
        normal = -normal
    return Hit(R @ np.asarray(locations[k], dtype=np.float64) + t, normal, face)


def tool_frame(normal: npt.ArrayLike, travel: npt.ArrayLike | None) -> FloatArray:
    """The tool's rotation matrix (columns x, y, z in the base frame) at a surface point:
    z = -normal, x = ``travel`` projected onto the tangent plane (else base x, else base y),
    y = z × x: the spin rule of :mod:`core.spin`, which a reorder applies too."""
    return matrix_from_axis_and_travel(-np.asarray(normal, dtype=np.float64), travel)


#: A click whose face normal is farther than this from the surface around it (the previous
#: waypoint's, or for a first click the faces just around it) is on an edge or a side face:
#: the operator is warned and offered a snap to that surface (issue 19: a click near an edge
#: of a plate landed on its 10 mm side and gave a tool axis 90° off the top).
SHARP_NORMAL_DEG = 45.0
#: Face normals within this angle of each other are one surface.
SAME_SURFACE_DEG = 20.0
#: How far around a first click the surface is probed (m), by rays parallel to the click's.
PROBE_RADIUS_M = 0.010
PROBE_RAYS = 8
#: A snap starts this far inside the part from the clicked point (m), then meets the surface.
SNAP_INSET_M = 0.002
#: Where the snap's ray starts, outside the part along the surface's normal (m).
SNAP_RISE_M = 0.5


def _angle_deg(a: FloatArray, b: FloatArray) -> float:
    return math.degrees(math.acos(float(np.clip(a @ b, -1.0, 1.0))))


def surface_normal_around(
    mesh: trimesh.Trimesh, T_base_mesh: npt.ArrayLike, hit: Hit, direction: npt.ArrayLike
) -> FloatArray | None:
    """The normal of the surface most of the probes around ``hit`` meet (rays parallel to the
    click's, ``PROBE_RADIUS_M`` around it), base frame; None where fewer than 3 meet the mesh."""
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    u = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(d, u)
    normals = []
    for k in range(PROBE_RAYS):
        a = 2.0 * math.pi * k / PROBE_RAYS
        offset = PROBE_RADIUS_M * (math.cos(a) * u + math.sin(a) * v)
        probe = cast_ray(mesh, T_base_mesh, hit.point + offset - d, d)
        if probe is not None:
            normals.append(probe.normal)
    if len(normals) < 3:
        return None
    n = np.array(normals)
    agree = (n @ n.T) >= math.cos(math.radians(SAME_SURFACE_DEG))
    group = n[agree[int(np.argmax(agree.sum(axis=1)))]]
    mean = group.sum(axis=0)
    return np.asarray(mean / np.linalg.norm(mean), dtype=np.float64)


@dataclass(frozen=True)
class EdgeClick:
    """A click that landed on an edge: how far its normal is from the surface's (°), and
    the point on that surface it snaps to (None where the surface was not found)."""

    angle_deg: float
    snapped: Hit | None


def edge_click(
    mesh: trimesh.Trimesh,
    T_base_mesh: npt.ArrayLike,
    hit: Hit,
    direction: npt.ArrayLike,
    previous_mm_rad: npt.ArrayLike | None,
) -> EdgeClick | None:
    """None for a click on the surface its neighbours are on; else how far off it is and
    where it snaps to. The neighbours: the previous waypoint's surface (its tool axis
    reversed), or for a first waypoint the surface around the click."""
    if previous_mm_rad is not None:
        R = matrix_from_rotvec(np.asarray(previous_mm_rad, dtype=np.float64)[3:6])
        surface: FloatArray | None = -np.asarray(R[:, 2], dtype=np.float64)
    else:
        surface = surface_normal_around(mesh, T_base_mesh, hit, direction)
    if surface is None:
        return None
    angle = _angle_deg(hit.normal, surface)
    if angle <= SHARP_NORMAL_DEG:
        return None
    # Just inside the part from the clicked point, then along the surface's normal onto it.
    start = hit.point - SNAP_INSET_M * hit.normal + SNAP_RISE_M * surface
    snapped = cast_ray(mesh, T_base_mesh, start, -surface)
    if snapped is not None and _angle_deg(snapped.normal, surface) > SAME_SURFACE_DEG:
        snapped = None
    return EdgeClick(angle, snapped)


def pose_from_hit(hit: Hit, previous_mm_rad: npt.ArrayLike | None) -> FloatArray:
    """The waypoint a click makes, ``[x, y, z (mm), rx, ry, rz (rad)]``: at the hit point,
    tool z into the surface, tool x along the travel from the previous waypoint."""
    travel = None
    if previous_mm_rad is not None:
        travel = hit.point - np.asarray(previous_mm_rad, dtype=np.float64)[:3] / MM_PER_M
    R = tool_frame(hit.normal, travel)
    return np.concatenate([hit.point * MM_PER_M, rotvec_from_matrix(R)])


# --- the work items ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Open:
    """A client connected (or its view must be read again): draw its focus."""

    client_id: int


@dataclass(frozen=True)
class Click:
    """A click on the workpiece: the ray, base frame (m)."""

    client_id: int
    origin: tuple[float, float, float]
    direction: tuple[float, float, float]


@dataclass(frozen=True)
class Select:
    """A click on a waypoint: put the gizmo on it (no database change)."""

    client_id: int
    index: int | None


@dataclass(frozen=True)
class Move:
    """A released gizmo: waypoint ``index`` to this pose, base frame (m, wxyz)."""

    client_id: int
    index: int
    position: tuple[float, float, float]
    wxyz: tuple[float, float, float, float]


@dataclass(frozen=True)
class Snap:
    """The operator's answer to an edge warning: waypoint ``index``, as added at path version
    ``path_version``, to ``pose_mm_rad`` on the main surface."""

    client_id: int
    index: int
    path_version: int
    pose_mm_rad: tuple[float, float, float, float, float, float]


WorkItem = Open | Click | Select | Move | Snap


class SceneHost(Protocol):
    """What the worker needs of the scene server (:class:`web.scene.server.SceneServer`)."""

    def viewer(self, client_id: int) -> Viewer | None: ...

    def shown(self, client_id: int) -> FocusData | None: ...

    def show(self, client_id: int, data: FocusData) -> None: ...

    def select(self, client_id: int, index: int | None) -> None: ...

    def notify(self, client_id: int, title: str, body: str) -> None: ...

    def offer_snap(self, client_id: int, title: str, body: str, snap: Snap | None) -> None:
        """Warn about an edge click and offer ``snap`` (None: nothing to snap to)."""
        ...

    def client_ids(self) -> list[int]: ...


class SceneWorker:
    """The queue the scene's callbacks feed and the one thread that empties it."""

    def __init__(
        self, engine: Engine, data_dir: Path, host: SceneHost, *, poll_s: float = 1.0
    ) -> None:
        self._engine = engine
        self._write_engine = engine.execution_options(**{WRITE_OPTION: True})
        self._host = host
        self._poll_s = poll_s
        self.meshes = MeshCache(data_dir)
        self._queue: queue.Queue[WorkItem | None] = queue.Queue()
        self._thread: threading.Thread | None = None

    # -- the thread --

    def submit(self, item: WorkItem) -> None:
        """Queue ``item``; returns at once (this is all a viser callback does)."""
        self._queue.put(item)

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="scene-worker", daemon=True)
            self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        thread, self._thread = self._thread, None
        if thread is not None:
            self._queue.put(None)
            thread.join(timeout_s)

    def _run(self) -> None:
        while True:
            try:
                item = self._queue.get(timeout=self._poll_s)
            except queue.Empty:
                self._guard(self.poll)
                continue
            if item is None:
                return
            self._guard(self.perform, item)

    def _guard(self, work: Callable[..., None], *args: WorkItem) -> None:
        try:
            work(*args)
        except Exception:  # one bad item must not end the scene
            log.exception("scene: work item failed")

    # -- the work --

    def perform(self, item: WorkItem) -> None:
        """Do one item now, on the calling thread (the worker's; tests call it directly)."""
        if isinstance(item, Open):
            self.reload(item.client_id)
        elif isinstance(item, Select):
            self._host.select(item.client_id, item.index)
        elif isinstance(item, Click):
            self._click(item)
        elif isinstance(item, Snap):
            self._snap(item)
        else:
            self._move(item)

    def _actor(self, session: Session, viewer: Viewer) -> User:
        actor = session.get(User, viewer.user_id)
        if actor is None:
            raise PermissionDeniedError(f"user {viewer.username!r} no longer exists")
        return actor

    def reload(self, client_id: int) -> None:
        """Read the client's focus again and show it (a failure is shown as a note)."""
        viewer = self._host.viewer(client_id)
        if viewer is None:
            return
        try:
            with session_scope(self._engine) as session:
                data = load_focus(session, self._actor(session, viewer), viewer.focus, self.meshes)
        except ServiceError as exc:
            with session_scope(self._engine) as session:
                stamp = stamp_of(session, viewer.focus)
            data = FocusData(viewer.focus, str(viewer.focus), stamp, note=str(exc))
            self._host.notify(client_id, f"Cannot show {viewer.focus}", str(exc))
        except wp_svc.StoredMeshError as exc:
            data = FocusData(viewer.focus, str(viewer.focus), note=str(exc))
            self._host.notify(client_id, f"Cannot show {viewer.focus}", str(exc))
        self._host.show(client_id, data)

    def _refresh_path(self, path_id: int) -> None:
        """Show the change to every view of that path (theirs and the editor's)."""
        for client_id in self._host.client_ids():
            viewer = self._host.viewer(client_id)
            if viewer is None or viewer.focus.id != path_id:
                continue
            if viewer.focus.kind in ("path", "plan"):
                self.reload(client_id)

    def poll(self) -> None:
        """Read again the views whose stored state changed (by the API, another client)."""
        ids = self._host.client_ids()
        if not ids:
            return
        stale: list[int] = []
        with session_scope(self._engine) as session:
            for client_id in ids:
                viewer, shown = self._host.viewer(client_id), self._host.shown(client_id)
                if viewer is None or shown is None:
                    continue
                if stamp_of(session, viewer.focus) != shown.stamp:
                    stale.append(client_id)
        for client_id in stale:
            self.reload(client_id)

    def _editing(self, client_id: int) -> tuple[Viewer, int] | None:
        viewer = self._host.viewer(client_id)
        if viewer is None or viewer.focus.kind != "path" or viewer.focus.id is None:
            return None
        return viewer, viewer.focus.id

    def _click(self, item: Click) -> None:
        editing = self._editing(item.client_id)
        if editing is None:
            return
        viewer, path_id = editing
        try:
            with session_scope(self._write_engine) as session:
                actor = self._actor(session, viewer)
                path = path_svc.get_path(session, actor, path_id, for_update=True)
                if path.workpiece_id is None:
                    raise ConflictError(f"path {path_id} has no workpiece to click on")
                wp = wp_svc.get_workpiece(session, actor, path.workpiece_id)
                posed = self.meshes.get(session, actor, wp)
                hit = cast_ray(posed.mesh, posed.T_base_mesh, item.origin, item.direction)
                if hit is None:
                    raise InvalidInputError([((), "the click missed the workpiece")])
                last = session.scalars(
                    select(Waypoint)
                    .where(Waypoint.path_id == path_id)
                    .order_by(Waypoint.index.desc())
                    .limit(1)
                ).first()
                previous = (
                    None if last is None else [last.x, last.y, last.z, last.rx, last.ry, last.rz]
                )
                x, y, z, rx, ry, rz = (float(v) for v in pose_from_hit(hit, previous))
                row = path_svc.append_waypoint(
                    session,
                    actor,
                    path_id,
                    path_svc.WaypointData(x, y, z, rx, ry, rz, source="clicked"),
                )
                index, version = row.index, row.path.version
                edge = edge_click(posed.mesh, posed.T_base_mesh, hit, item.direction, previous)
                snap = None
                if edge is not None and edge.snapped is not None:
                    sx, sy, sz, srx, sry, srz = (
                        float(v) for v in pose_from_hit(edge.snapped, previous)
                    )
                    snap = Snap(item.client_id, index, version, (sx, sy, sz, srx, sry, srz))
        except (ServiceError, wp_svc.StoredMeshError) as exc:
            self._host.notify(item.client_id, "Waypoint not added", str(exc))
            return
        self._refresh_path(path_id)
        if edge is not None:
            where = "the previous waypoint's" if previous is not None else "the one around it"
            body = (
                f"Waypoint {index + 1} is on a face {edge.angle_deg:.0f}° off {where} surface "
                "(an edge or a side face?): its tool axis is that far off too."
            )
            if snap is None:
                body += " No main surface was found to snap it to: check it, or delete it."
            self._host.offer_snap(
                item.client_id, f"Waypoint {index + 1} may be on an edge", body, snap
            )

    def _snap(self, item: Snap) -> None:
        editing = self._editing(item.client_id)
        if editing is None:
            return
        viewer, path_id = editing
        x, y, z, rx, ry, rz = item.pose_mm_rad
        try:
            with session_scope(self._write_engine) as session:
                actor = self._actor(session, viewer)
                path_svc.update_waypoint(
                    session,
                    actor,
                    path_id,
                    item.index,
                    path_svc.WaypointData(x, y, z, rx, ry, rz, source="clicked"),
                    expected_version=item.path_version,
                )
        except ServiceError as exc:
            self._host.notify(item.client_id, f"Waypoint {item.index + 1} not snapped", str(exc))
            return
        self._refresh_path(path_id)

    def _move(self, item: Move) -> None:
        editing = self._editing(item.client_id)
        shown = self._host.shown(item.client_id)
        if editing is None or shown is None or shown.path_version is None:
            return
        viewer, path_id = editing
        position = np.asarray(item.position, dtype=np.float64) * MM_PER_M
        rotvec = rotvec_from_quat(np.asarray(item.wxyz, dtype=np.float64))
        x, y, z = (float(v) for v in position)
        rx, ry, rz = (float(v) for v in rotvec)
        try:
            with session_scope(self._write_engine) as session:
                actor = self._actor(session, viewer)
                path_svc.get_path(session, actor, path_id, for_update=True)
                # A moved waypoint keeps its source (how it was taught, as an edit in the
                # teach page's table does); the audit row records the move.
                source = session.scalar(
                    select(Waypoint.source).where(
                        Waypoint.path_id == path_id, Waypoint.index == item.index
                    )
                )
                path_svc.update_waypoint(
                    session,
                    actor,
                    path_id,
                    item.index,
                    path_svc.WaypointData(x, y, z, rx, ry, rz, source=source or "clicked"),
                    expected_version=shown.path_version,
                )
        except ServiceError as exc:
            self._host.notify(item.client_id, f"Waypoint {item.index + 1} not moved", str(exc))
            self.reload(item.client_id)  # the gizmo and the frame go back to the stored pose
            return
        self._refresh_path(path_id)
