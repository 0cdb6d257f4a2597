"""The 3D scene of the operator application: a viser server on loopback, one view per client.

:class:`SceneServer` runs a :class:`viser.ViserServer` bound to ``127.0.0.1`` on a free port.
Browsers never reach it directly: the app serves viser's page and relays its websocket behind
the user's session (:mod:`web.scene.proxy`). Everything is drawn per client
(``client.scene``), in the robot base frame (m), +z up:

- the arm: a simple UR10 (UR10e for an e-Series cell) from its DH parameters — links as thick
  line segments through the joint frames' origins and the tool from the flange to the TCP,
  and small frames at the joints — posed by the closed-form inverse kinematics of the actual
  TCP pose (:mod:`core.ur_kinematics`, the solution nearest the previous frame's);
- the live TCP frame and, during a job, a force arrow along the tool axis ending at the TCP
  (length ∝ the measured force, colour from green to red with ``|F − F_desired|``), in the
  cell's view and in that job's view only (:func:`shows_force`);
- the focus of that client (:class:`web.scene.edits.Focus`): the workpiece mesh at its pose,
  the waypoints as labelled frames, the planned path as a spline with orientation frames every
  N-th sample; for an operator or admin teaching a path, a click on the mesh adds a waypoint
  and a transform gizmo on the selected waypoint moves it.

When a view first has something to show, its client's camera is pointed at it
(:func:`framed_points`, :func:`frame_sphere`): at the centre of what is in focus, from above
and in front (:data:`VIEW_DIRECTION`), as far as fits its bounding sphere in the client's
field of view; so the view's centre is the focus's centre. No shadows and no environment map:
the cell PC may render in software.

The live part is updated by :class:`LiveUpdater`, a thread that reads the cell's latest
snapshot (``CellRuntime.snapshot``: the service's copy of what the worker reported, never the
control loop itself) at most 30 times a second and moves the same handles in place. The focus
part is drawn by the scene worker thread (:mod:`web.scene.edits`), which also updates its
handles in place where it can. Callbacks only enqueue work.

Which user is behind a viser client: the proxy authenticates the browser, registers a one-time
ticket for that user and focus (:meth:`SceneServer.admit`) and opens its upstream connection
to ``ws://127.0.0.1:<port>/polishcell-ticket/<ticket>``. A low-level connect callback of
viser's websocket server (it runs when the connection opens, before any message) reads the
ticket from the connection's request path and binds the viewer to that ``client_id``; a
connection without a valid ticket (someone else on this machine) is closed at once. viser has
no public way to see the upgrade request of a client, so this reads one of its internals
through :func:`web.scene.viser_internals.live_connection`, where every use of viser's
internals is kept and tests/app/test_scene.py pins them. Unlike serialising connects behind
a lock, a ticket cannot be taken by the wrong connection, and tabs connect concurrently.
"""

from __future__ import annotations

import logging
import math
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt
import viser
from sqlalchemy import Engine
from viser import infra

from app.worker.commands import Snapshot
from core.poses import (
    MM_PER_M,
    matrix_from_rotvec,
    quat_from_matrix,
    quat_from_rotvec,
    tool_axis_from_quat,
)
from core.ur_kinematics import (
    UR10,
    UR10E,
    T_base_flange_from_pose_base_tcp,
    URParameters,
    joint_frames,
    joints_from_T_base_flange,
    nearest_solution,
)
from web.scene.edits import (
    Click,
    Focus,
    FocusData,
    Move,
    Open,
    SceneWorker,
    Select,
    Snap,
    Viewer,
    WaypointView,
    WorkItem,
    WorkpieceData,
)
from web.scene.viser_internals import live_connection, silence_viser_banner

if TYPE_CHECKING:
    from app.config.cell import CellSpec
    from app.services.cell import CellRuntime

log = logging.getLogger("polishcell.scene")

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "MAX_HZ",
    "ArmModel",
    "ArmPose",
    "ClientView",
    "Framing",
    "LiveFrame",
    "LiveUpdater",
    "LiveView",
    "SceneServer",
    "arm_parameters",
    "bounding_sphere",
    "force_colour",
    "frame_sphere",
    "framed_points",
    "live_frame",
    "shows_force",
]

#: The live part is redrawn at most this often.
MAX_HZ = 30.0
#: The path of the upstream websocket that carries a ticket.
TICKET_PREFIX = "/polishcell-ticket/"
#: The force arrow: metres per newton (10 N → 40 mm).
FORCE_ARROW_M_PER_N = 0.004
#: |F − F_desired| at which the arrow is fully red (green at 0, yellow at half of it).
FORCE_ERROR_RED_N = 5.0
#: A start that keeps the drawn arm in the elbow-up, tool-down branch.
HOME_Q = np.array([0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0])

_LINK_RGB = (150, 155, 165)
_TOOL_RGB = (235, 140, 30)
_MESH_RGB = (170, 190, 215)
_PATH_RGB = (30, 110, 230)
_CONTROL_RGB = (140, 140, 150)
_TAUGHT_RGB = (120, 120, 120)
_GREEN = np.array([40.0, 190.0, 60.0])
_YELLOW = np.array([240.0, 200.0, 0.0])
_RED = np.array([220.0, 30.0, 30.0])


# --- the arm ----------------------------------------------------------------------------------


def arm_parameters(cell: CellSpec) -> URParameters:
    """The arm to draw: a UR10e for an e-Series cell, else the paper's UR10."""
    return UR10E if getattr(cell.robot.config, "model", "cb3") == "e-series" else UR10


@dataclass(frozen=True, eq=False)
class ArmPose:
    q: FloatArray  # (6,), rad
    frames: FloatArray  # (7, 4, 4): base, links 1…6 (6 = the flange), base frame, m
    T_base_tcp: FloatArray  # (4, 4)

    def segments(self) -> FloatArray:
        """(7, 2, 3): the six links between the joint frames' origins, and flange → TCP.

        For a UR arm every DH link has either ``d`` or ``a`` non-zero, never both, so the
        straight line between successive origins *is* the link of the DH model."""
        origins = self.frames[:, :3, 3]
        out = np.empty((7, 2, 3))
        out[:6, 0], out[:6, 1] = origins[:6], origins[1:]
        out[6, 0], out[6, 1] = origins[6], self.T_base_tcp[:3, 3]
        return out


class ArmModel:
    """The drawn arm: IK of the TCP pose, kept on the branch nearest the last one drawn."""

    def __init__(self, dh: URParameters, tcp_m_rad: npt.ArrayLike) -> None:
        self.dh = dh
        self._tcp = np.asarray(tcp_m_rad, dtype=np.float64)
        T = np.eye(4)
        T[:3, :3] = matrix_from_rotvec(self._tcp[3:])
        T[:3, 3] = self._tcp[:3]
        self._T_flange_tcp = T
        self._q = HOME_Q.copy()

    def solve(self, pose_base_tcp_m_rad: npt.ArrayLike) -> ArmPose | None:
        """The arm holding the TCP at ``pose`` (m, rad); None if out of reach."""
        T_base_flange = T_base_flange_from_pose_base_tcp(pose_base_tcp_m_rad, self._tcp)
        solutions = joints_from_T_base_flange(T_base_flange, self.dh, q6_singular=self._q[5])
        q = nearest_solution(solutions, self._q)
        if q is None:
            return None
        self._q = q
        frames = joint_frames(q, self.dh)
        return ArmPose(q, frames, frames[6] @ self._T_flange_tcp)


# --- the live part ----------------------------------------------------------------------------


def force_colour(error_n: float) -> tuple[int, int, int]:
    """Green at no error, yellow at half of :data:`FORCE_ERROR_RED_N`, red from it on."""
    t = min(max(abs(error_n) / FORCE_ERROR_RED_N, 0.0), 1.0) if math.isfinite(error_n) else 1.0
    green, yellow, red = _GREEN, _YELLOW, _RED
    mixed = green + (yellow - green) * (2 * t) if t < 0.5 else yellow + (red - yellow) * (2 * t - 1)
    r, g, b = (round(float(v)) for v in mixed)
    return r, g, b


@dataclass(frozen=True, eq=False)
class LiveFrame:
    """What the live part shows for one snapshot (base frame, m)."""

    t: float
    mode: str
    job_id: int | None  # the job the cell runs (job mode), else None
    tcp_position: FloatArray  # (3,)
    tcp_wxyz: FloatArray  # (4,)
    arm: ArmPose | None
    force_points: FloatArray | None  # (1, 2, 3): from behind the tool to the TCP
    force_rgb: tuple[int, int, int]


def live_frame(snapshot: Snapshot, arm: ArmModel) -> LiveFrame | None:
    """The live part for ``snapshot``; None when its pose is not finite."""
    pose = np.asarray(snapshot.pose_act, dtype=np.float64)
    if pose.shape != (6,) or not np.all(np.isfinite(pose)):
        return None
    pose_arm = arm.solve(pose)
    wxyz = quat_from_rotvec(pose[3:])
    points = None
    rgb = force_colour(0.0)
    force = float(snapshot.force_measured_n)
    if snapshot.mode == "job" and math.isfinite(force):
        tool_z = tool_axis_from_quat(wxyz)
        tip = pose[:3]
        points = np.array([[tip - tool_z * force * FORCE_ARROW_M_PER_N, tip]])
        rgb = force_colour(force - float(snapshot.force_desired_n))
    job_id = snapshot.job_id if snapshot.mode == "job" else None
    return LiveFrame(
        snapshot.t, snapshot.mode, job_id, pose[:3].copy(), wxyz, pose_arm, points, rgb
    )


def shows_force(focus: Focus, frame: LiveFrame) -> bool:
    """Whether a view of ``focus`` draws the force arrow of ``frame``: the cell's live view
    (``/scene/``) during any job, a job's view during that job only; no other view (a path
    being taught or previewed is not what the cell is polishing)."""
    if frame.force_points is None:
        return False
    if focus.kind == "cell":
        return True
    return focus.kind == "job" and frame.job_id is not None and frame.job_id == focus.id


class LiveView:
    """One client's live handles: created once, then only moved. ``focus`` decides whether
    the force arrow shows (:func:`shows_force`)."""

    def __init__(self, scene: viser.SceneApi, focus: Focus | None = None) -> None:
        self.focus = Focus() if focus is None else focus
        #: The last frame shown (the job view's camera framing includes its TCP).
        self.latest: LiveFrame | None = None
        colours = np.array([[_LINK_RGB] * 2] * 6 + [[_TOOL_RGB] * 2], dtype=np.uint8)
        self.links = scene.add_line_segments(
            "/cell/arm/links", np.zeros((7, 2, 3)), colours, thickness=0.05, visible=False
        )
        self.joints = scene.add_batched_axes(
            "/cell/arm/joints",
            np.tile([1.0, 0.0, 0.0, 0.0], (7, 1)),
            np.zeros((7, 3)),
            axes_length=0.07,
            axes_radius=0.004,
            visible=False,
        )
        self.tcp = scene.add_frame("/cell/tcp", axes_length=0.08, axes_radius=0.005, visible=False)
        self.force = scene.add_arrows(
            "/cell/force",
            np.zeros((1, 2, 3)),
            np.array([force_colour(0.0)], dtype=np.uint8),
            shaft_radius=0.004,
            head_radius=0.01,
            head_length=0.02,
            visible=False,
        )

    def show(self, frame: LiveFrame) -> None:
        self.latest = frame
        self.tcp.position = frame.tcp_position
        self.tcp.wxyz = frame.tcp_wxyz
        self.tcp.visible = True
        if frame.arm is not None:
            self.links.points = frame.arm.segments().astype(np.float32)
            self.joints.batched_positions = frame.arm.frames[:, :3, 3].astype(np.float32)
            self.joints.batched_wxyzs = quat_from_matrix(frame.arm.frames[:, :3, :3]).astype(
                np.float32
            )
        self.links.visible = self.joints.visible = frame.arm is not None
        force = shows_force(self.focus, frame)
        if force and frame.force_points is not None:
            self.force.points = frame.force_points.astype(np.float32)
            self.force.colors = np.array([frame.force_rgb], dtype=np.uint8)
        if self.force.visible != force:
            self.force.visible = force


class LiveUpdater:
    """The thread that redraws the live part from the runtime's snapshot, at most ``max_hz``
    (≤ :data:`MAX_HZ`) times a second, only when there is a new snapshot and only while
    ``wanted()`` (someone has a scene open: the arm's inverse kinematics 30 times a second
    for nobody cost the service several per cent of a core)."""

    def __init__(
        self,
        read: Callable[[], Snapshot | None],
        arm: ArmModel,
        publish: Callable[[LiveFrame], None],
        *,
        max_hz: float = MAX_HZ,
        wanted: Callable[[], bool] = lambda: True,
    ) -> None:
        self._read = read
        self._arm = arm
        self._publish = publish
        self._wanted = wanted
        self.period_s = 1.0 / min(max_hz, MAX_HZ)
        self.updates = 0
        self.latest: LiveFrame | None = None
        self._last: Snapshot | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def tick(self) -> bool:
        """Publish the latest snapshot if it is new and wanted; whether it did."""
        if not self._wanted():
            return False
        snapshot = self._read()
        if snapshot is None or snapshot is self._last:
            return False
        self._last = snapshot
        frame = live_frame(snapshot, self._arm)
        if frame is None:
            return False
        self.latest = frame
        self._publish(frame)
        self.updates += 1
        return True

    def frame_now(self) -> LiveFrame | None:
        """The live part as of the latest snapshot, for a scene that has just opened."""
        snapshot = self._read()
        if snapshot is None or snapshot is self._last:
            return self.latest
        return live_frame(snapshot, self._arm)

    def _run(self) -> None:
        due = time.monotonic()
        while not self._stop.wait(max(due - time.monotonic(), 0.0)):
            started = time.monotonic()
            try:
                self.tick()
            except Exception:
                log.exception("scene: live update failed")
            # From this tick's start: never two ticks closer than the period.
            due = started + self.period_s

    def start(self) -> None:
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="scene-live", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        thread, self._thread = self._thread, None
        if thread is not None:
            self._stop.set()
            thread.join(2.0)


# --- the camera -------------------------------------------------------------------------------

#: A focus is seen from this direction (unit, from what is looked at towards the camera, base
#: frame): from the front of the cell (+x, the side the arm works on, where the operator
#: stands across the table) turned 30° towards −y, and 45° above.
VIEW_AZIMUTH_RAD = math.radians(-30.0)
VIEW_ELEVATION_RAD = math.radians(45.0)
VIEW_DIRECTION = np.array(
    [
        math.cos(VIEW_ELEVATION_RAD) * math.cos(VIEW_AZIMUTH_RAD),
        math.cos(VIEW_ELEVATION_RAD) * math.sin(VIEW_AZIMUTH_RAD),
        math.sin(VIEW_ELEVATION_RAD),
    ]
)
#: The camera's up: the base frame's +z.
VIEW_UP = np.array([0.0, 0.0, 1.0])
#: Nothing is framed smaller than a sphere of this radius (m): one waypoint, a short stroke.
MIN_FRAMED_RADIUS_M = 0.05
#: The framed sphere is this much larger than the one that just holds the focus: a margin for
#: the frames drawn at the ends of a path and for the operator's first click near an edge.
FRAME_MARGIN = 1.15
#: The vertical field of view until a client has reported its own (three.js's and viser's).
DEFAULT_FOV_RAD = math.radians(75.0)


@dataclass(frozen=True, eq=False)
class Framing:
    """Where a view's camera goes: it looks at ``centre`` from :data:`VIEW_DIRECTION`, far
    enough that the sphere of ``radius`` around it fills the narrower field of view."""

    centre: FloatArray  # (3,), m
    radius: float  # m
    position: FloatArray  # (3,), m
    up: FloatArray  # (3,)

    @property
    def look_at(self) -> FloatArray:
        return self.centre

    @property
    def distance(self) -> float:
        return float(np.linalg.norm(self.position - self.centre))


def bounding_sphere(points: npt.ArrayLike) -> tuple[FloatArray, float] | None:
    """The centre of the points' axis-aligned bounding box and the radius about it that holds
    them all (at least :data:`MIN_FRAMED_RADIUS_M`); None without a finite point."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) == 0:
        return None
    centre = (p.min(axis=0) + p.max(axis=0)) / 2
    radius = float(np.max(np.linalg.norm(p - centre, axis=1)))
    return centre, max(radius, MIN_FRAMED_RADIUS_M)


def _mesh_points(wp: WorkpieceData) -> FloatArray:
    """The workpiece's vertices in the base frame (m)."""
    T = wp.T_base_mesh
    vertices = np.asarray(wp.mesh.vertices, dtype=np.float64)
    return vertices @ T[:3, :3].T + T[:3, 3]


def framed_points(data: FocusData, tcp_m: npt.ArrayLike | None = None) -> FloatArray | None:
    """What a view of ``data`` frames when it opens (base frame, m), None for nothing:

    - a workpiece, and a path being taught: the workpiece's mesh; a path without a workpiece
      its waypoints (and its planned path);
    - a plan: the planned path and its waypoints (the workpiece if there are none);
    - a job: the same, and the TCP ``tcp_m`` when it is known;
    - the cell: nothing (the server's initial camera).
    """
    kind = data.focus.kind
    if kind == "cell":
        return None
    mesh = None if data.workpiece is None else _mesh_points(data.workpiece)
    parts: list[FloatArray] = [
        np.array([w.pose_mm_rad[:3] / MM_PER_M for w in data.waypoints]).reshape(-1, 3)
    ]
    if data.trajectory is not None:
        parts.append(np.asarray(data.trajectory.p_m, dtype=np.float64).reshape(-1, 3))
    if kind == "job" and tcp_m is not None:
        parts.append(np.asarray(tcp_m, dtype=np.float64).reshape(-1, 3))
    path = np.concatenate(parts)
    if kind in ("workpiece", "path") and mesh is not None:
        return mesh
    if kind == "workpiece":
        return None
    if len(path):
        return path
    return mesh


def frame_sphere(
    centre: npt.ArrayLike, radius: float, fov_rad: float = DEFAULT_FOV_RAD, aspect: float = 1.0
) -> Framing:
    """The camera that fits the sphere (``centre``, ``radius``, widened by
    :data:`FRAME_MARGIN`) in a vertical field of view ``fov_rad`` with the image's width /
    height ``aspect``: it looks at the centre from :data:`VIEW_DIRECTION` at
    ``FRAME_MARGIN · radius / sin(half the narrower field of view)``."""
    c = np.asarray(centre, dtype=np.float64)
    fov = fov_rad if math.isfinite(fov_rad) and 0.0 < fov_rad < math.pi else DEFAULT_FOV_RAD
    horizontal = 2.0 * math.atan(math.tan(fov / 2.0) * aspect) if aspect > 0 else fov
    half = min(fov, horizontal) / 2.0
    distance = FRAME_MARGIN * radius / math.sin(half)
    return Framing(c, radius, c + VIEW_DIRECTION * distance, VIEW_UP.copy())


def _client_fov(camera: viser.CameraHandle) -> tuple[float, float]:
    """The client's vertical field of view and aspect (defaults before its first report)."""
    try:
        fov = float(camera.fov)
        aspect = float(camera.image_width) / float(camera.image_height)
    except (AssertionError, ZeroDivisionError):
        return DEFAULT_FOV_RAD, 1.0
    if not (math.isfinite(aspect) and aspect > 0):
        aspect = 1.0
    return fov, aspect


# --- one client's focus -----------------------------------------------------------------------


def _wxyz(pose_mm_rad: FloatArray) -> FloatArray:
    return quat_from_rotvec(pose_mm_rad[3:])


class ClientView:
    """Everything one client sees. :meth:`show` runs on the scene worker only; the live
    handles are moved by the updater."""

    def __init__(
        self, client: viser.ClientHandle, viewer: Viewer, submit: Callable[[WorkItem], None]
    ) -> None:
        self.client = client
        self.viewer = viewer
        self.data: FocusData | None = None
        self._submit = submit
        scene = client.scene
        self._scene = scene
        # No shadows and no environment map, a hemisphere light instead: the cell PC's
        # browser may well render in software (no GPU), where the shadow maps and the
        # environment map's prefiltering cost most of a frame.
        scene.configure_default_lights(enabled=True, cast_shadow=False)
        scene.configure_environment_map(hdri=None)
        scene.add_light_hemisphere(
            "/cell/light", sky_color=(255, 255, 255), ground_color=(110, 110, 120), intensity=1.2
        )
        scene.add_grid("/cell/floor", width=3.0, height=3.0, cell_size=0.1, section_size=0.5)
        scene.add_frame("/cell/base", axes_length=0.15, axes_radius=0.006)
        self.live = LiveView(scene, viewer.focus)
        self._info = client.gui.add_markdown(f"**{viewer.focus}**")
        # Collapsed to its title bar: open it covered a quarter of a small view and took the
        # clicks meant for the mesh (issue 19). The operator opens it with its + button.
        client.gui.main_panel.minimize()
        self._mesh: viser.MeshHandle | None = None
        self._mesh_key: tuple[int, tuple[str, str]] | None = None
        self.waypoints: list[viser.FrameHandle] = []
        self._shown_waypoints: tuple[WaypointView, ...] = ()
        self._labels: list[viser.LabelHandle] = []
        self.path: viser.SplineCatmullRomHandle | None = None
        self.control: viser.LineSegmentsHandle | None = None
        self.orientations: viser.BatchedAxesHandle | None = None
        self.gizmo: viser.TransformControlsHandle | None = None
        self.selected: int | None = None
        self._drag_index: int | None = None
        #: The camera set when the view opened (None until there was something to frame).
        self.framing: Framing | None = None
        if viewer.may_edit:
            self.gizmo = scene.add_transform_controls(
                "/focus/gizmo", scale=0.15, depth_test=False, visible=False
            )
            self.gizmo.on_update(self._on_gizmo)

    # -- callbacks: they only enqueue --

    def _on_gizmo(self, event: viser.TransformControlsEvent) -> None:
        if event.phase == "start":
            self._drag_index = self.selected
        elif event.phase == "end" and self._drag_index is not None:
            x, y, z = (float(v) for v in event.target.position)
            qw, qx, qy, qz = (float(v) for v in event.target.wxyz)
            self._submit(Move(self.client.client_id, self._drag_index, (x, y, z), (qw, qx, qy, qz)))
            self._drag_index = None

    def _on_mesh_click(self, event: viser.SceneNodePointerEvent[viser.MeshHandle]) -> None:
        self._submit(Click(self.client.client_id, event.ray_origin, event.ray_direction))

    def _select_callback(
        self, index: int
    ) -> Callable[[viser.SceneNodePointerEvent[viser.FrameHandle]], None]:
        def select(_event: viser.SceneNodePointerEvent[viser.FrameHandle]) -> None:
            self._submit(Select(self.client.client_id, index))

        return select

    # -- drawing (the worker) --

    def show(self, data: FocusData) -> None:
        """Draw ``data``, moving the handles already there (:attr:`data` is set last)."""
        self._show_workpiece(data)
        self._show_waypoints(data.waypoints)
        self._show_path(data)
        self.select(self.selected)
        lines = [f"**{data.title}**"]
        if data.note:
            lines.append(f"⚠ {data.note}")
        if data.trajectory is not None:
            tr = data.trajectory
            lines.append(
                f"planned: {tr.length_m * MM_PER_M:.0f} mm, {tr.duration_s:.1f} s;"
                f" a frame every {tr.step} samples"
            )
        if self.viewer.may_edit:
            lines.append(
                "Click the workpiece to add a waypoint; click a waypoint, then drag the gizmo"
                " to move it."
            )
        elif self.viewer.focus.kind == "path":
            lines.append(
                f"View only: you are signed in as {self.viewer.role}; operators and admins"
                " teach paths."
            )
        self._info.content = "\n\n".join(lines)
        if self.framing is None:
            self.frame(data)
        self.data = data

    def frame(self, data: FocusData) -> Framing | None:
        """Point this client's camera at what ``data`` is about (:func:`framed_points`),
        once per view: the first drawing with something to frame sets it, later ones leave
        the operator's camera alone."""
        tcp = None if self.live.latest is None else self.live.latest.tcp_position
        points = framed_points(data, tcp)
        sphere = None if points is None else bounding_sphere(points)
        if sphere is None:
            return None
        framing = frame_sphere(*sphere, *_client_fov(self.client.camera))
        camera = self.client.camera
        try:
            camera.up_direction = framing.up
            # Position first: viser's position setter carries the look-at point along.
            camera.position = framing.position
            camera.look_at = framing.look_at
        except (AssertionError, ValueError):  # no camera state yet: the next drawing frames
            log.debug("scene: client %d has no camera yet", self.client.client_id)
            return None
        self.framing = framing
        return framing

    def _show_workpiece(self, data: FocusData) -> None:
        wp = data.workpiece
        if wp is None:
            if self._mesh is not None:
                self._mesh.remove()
                self._mesh, self._mesh_key = None, None
            return
        position = wp.T_base_mesh[:3, 3]
        wxyz = quat_from_matrix(wp.T_base_mesh[:3, :3])
        key = (wp.id, wp.key)
        if self._mesh is not None and self._mesh_key == key:
            self._mesh.position, self._mesh.wxyz = position, wxyz
        else:
            if self._mesh is not None:
                self._mesh.remove()
            self._mesh = self._scene.add_mesh_simple(
                "/focus/workpiece",
                np.asarray(wp.mesh.vertices, dtype=np.float32),
                np.asarray(wp.mesh.faces, dtype=np.uint32),
                color=_MESH_RGB,
                side="double",
                position=position,
                wxyz=wxyz,
            )
            self._mesh_key = key
            if self.viewer.focus.kind == "path":
                # Every role's click reaches the service: an operator's adds a waypoint, any
                # other role is told in a notification why it does not.
                self._mesh.on_click(self._on_mesh_click)

    def _show_waypoints(self, waypoints: tuple[WaypointView, ...]) -> None:
        self._shown_waypoints = waypoints
        for i, w in enumerate(waypoints):
            position, wxyz = w.pose_mm_rad[:3] / MM_PER_M, _wxyz(w.pose_mm_rad)
            text = f"{w.index + 1}"
            if i < len(self.waypoints):
                self.waypoints[i].position, self.waypoints[i].wxyz = position, wxyz
                if self._labels[i].text != text:
                    self._labels[i].text = text
                continue
            frame = self._scene.add_frame(
                f"/focus/waypoints/{i}",
                axes_length=0.04,
                axes_radius=0.003,
                position=position,
                wxyz=wxyz,
            )
            if self.viewer.may_edit:
                frame.on_click(self._select_callback(i))
            self.waypoints.append(frame)
            self._labels.append(
                self._scene.add_label(f"/focus/waypoints/{i}/label", text, position=(0, 0, -0.02))
            )
        while len(self.waypoints) > len(waypoints):
            self._labels.pop().remove()
            self.waypoints.pop().remove()

    def _show_path(self, data: FocusData) -> None:
        tr = data.trajectory
        if tr is not None:
            points, colour = tr.p_m, _PATH_RGB
        else:
            points = np.array([w.pose_mm_rad[:3] / MM_PER_M for w in data.waypoints]).reshape(-1, 3)
            colour = _TAUGHT_RGB
        if len(points) >= 2:
            if self.path is None:
                self.path = self._scene.add_spline_catmull_rom(
                    "/focus/path", points, thickness=0.004, color=colour
                )
            else:
                self.path.points = points.astype(np.float32)
                self.path.color = colour
        elif self.path is not None:
            self.path.remove()
            self.path = None
        control = None if tr is None else tr.control_m
        if control is not None and len(control) >= 2:
            # The Bézier curve's control polygon (a plan's preview): thin, grey, straight.
            segments = np.stack([control[:-1], control[1:]], axis=1).astype(np.float32)
            if self.control is not None and len(self.control.points) == len(segments):
                self.control.points = segments
            else:
                if self.control is not None:
                    self.control.remove()
                self.control = self._scene.add_line_segments(
                    "/focus/control_polygon", segments, colors=_CONTROL_RGB, thickness=0.0015
                )
        elif self.control is not None:
            self.control.remove()
            self.control = None
        if tr is not None and len(tr.frame_p_m) > 0:
            wxyzs, positions = tr.frame_wxyz.astype(np.float32), tr.frame_p_m.astype(np.float32)
            if self.orientations is not None and len(self.orientations.batched_positions) == len(
                positions
            ):
                self.orientations.batched_positions = positions
                self.orientations.batched_wxyzs = wxyzs
            else:
                if self.orientations is not None:
                    self.orientations.remove()
                self.orientations = self._scene.add_batched_axes(
                    "/focus/orientations", wxyzs, positions, axes_length=0.025, axes_radius=0.0015
                )
        elif self.orientations is not None:
            self.orientations.remove()
            self.orientations = None

    def select(self, index: int | None) -> None:
        """Put the gizmo on waypoint ``index`` (None: hide it)."""
        waypoints = self._shown_waypoints
        if index is not None and not 0 <= index < len(waypoints):
            index = None
        self.selected = index
        if self.gizmo is None:
            return
        if index is None:
            self.gizmo.visible = False
            return
        pose = waypoints[index].pose_mm_rad
        self.gizmo.position, self.gizmo.wxyz = pose[:3] / MM_PER_M, _wxyz(pose)
        self.gizmo.visible = True


# --- the server -------------------------------------------------------------------------------


class SceneServer:
    """The viser server, its clients' views, the live updater and the scene worker."""

    def __init__(
        self,
        runtime: CellRuntime,
        engine: Engine,
        data_dir: Path,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        max_hz: float = MAX_HZ,
        poll_s: float = 1.0,
    ) -> None:
        self.runtime = runtime
        self._host = host
        self._port = port
        self.arm = ArmModel(arm_parameters(runtime.cell), runtime.cell.tcp)
        self.worker = SceneWorker(engine, data_dir, self, poll_s=poll_s)
        self.updater = LiveUpdater(
            lambda: runtime.snapshot,
            self.arm,
            self._publish,
            max_hz=max_hz,
            wanted=lambda: bool(self._views),
        )
        self._viser: viser.ViserServer | None = None
        self._lock = threading.Lock()
        self._tickets: dict[str, Viewer] = {}
        self._viewers: dict[int, Viewer] = {}
        self._clients: dict[int, viser.ClientHandle] = {}
        self._views: dict[int, ClientView] = {}

    # -- lifecycle --

    @property
    def running(self) -> bool:
        return self._viser is not None

    @property
    def port(self) -> int:
        if self._viser is None:
            raise RuntimeError("the scene server is not running")
        return self._viser.get_port()

    def start(self) -> None:
        if self._viser is not None:
            return
        silence_viser_banner()
        server = viser.ViserServer(host=self._host, port=self._port, verbose=False)
        server.gui.configure_theme(show_share_button=False, show_logo=False)
        server.initial_camera.position = (2.0, -2.0, 1.5)
        server.initial_camera.look_at = (0.5, 0.0, 0.2)
        # Low level, at the connection's open and close (viser's public callbacks skip a
        # client that never sent a camera message).
        server._websock_server.on_client_connect(self._claim)
        server._websock_server.on_client_disconnect(self._release)
        server.on_client_connect(self._on_connect)
        self._viser = server
        self.worker.start()
        self.updater.start()
        log.info("scene: viser on %s:%d (loopback, reached through /scene)", self._host, self.port)

    def stop(self) -> None:
        self.updater.stop()
        self.worker.stop()
        server, self._viser = self._viser, None
        if server is not None:
            server.stop()
        with self._lock:
            self._tickets.clear()
            self._viewers.clear()
            self._clients.clear()
            self._views.clear()

    # -- the proxy's side --

    def admit(self, viewer: Viewer) -> str:
        """A one-time ticket binding the next upstream connection that presents it to
        ``viewer``."""
        ticket = secrets.token_urlsafe(24)
        with self._lock:
            self._tickets[ticket] = viewer
        return ticket

    def forget(self, ticket: str) -> None:
        with self._lock:
            self._tickets.pop(ticket, None)

    def upstream_url(self, ticket: str) -> str:
        return f"ws://{self._host}:{self.port}{TICKET_PREFIX}{ticket}"

    async def _claim(self, conn: infra.WebsockClientConnection) -> None:
        raw = live_connection(self._viser, conn.client_id)
        if raw is None:
            return
        path = raw.request.path if raw.request is not None else ""
        ticket = path[len(TICKET_PREFIX) :] if path.startswith(TICKET_PREFIX) else ""
        with self._lock:
            viewer = self._tickets.pop(ticket, None) if ticket else None
            if viewer is not None:
                self._viewers[conn.client_id] = viewer
        if viewer is None:
            log.warning("scene: refused a connection without a ticket (client %d)", conn.client_id)
            await raw.close(1008, "connect through the application's /scene")

    def _on_connect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            if client.client_id not in self._viewers:
                return
            self._clients[client.client_id] = client
        self.worker.submit(Open(client.client_id))

    def _release(self, conn: infra.WebsockClientConnection) -> None:
        with self._lock:
            self._viewers.pop(conn.client_id, None)
            self._clients.pop(conn.client_id, None)
            self._views.pop(conn.client_id, None)

    # -- the live part --

    def _publish(self, frame: LiveFrame) -> None:
        with self._lock:
            views = list(self._views.values())
        for view in views:
            try:
                view.live.show(frame)
            except Exception:  # a client going away mid-update
                log.debug("scene: live update of client %d failed", view.client.client_id)

    # -- SceneHost (the worker's side) --

    def viewer(self, client_id: int) -> Viewer | None:
        with self._lock:
            return self._viewers.get(client_id)

    def viewers(self) -> dict[int, Viewer]:
        """Every attributed client: its id → who and what."""
        with self._lock:
            return dict(self._viewers)

    def view(self, client_id: int) -> ClientView | None:
        with self._lock:
            return self._views.get(client_id)

    def shown(self, client_id: int) -> FocusData | None:
        view = self.view(client_id)
        return None if view is None else view.data

    def client_ids(self) -> list[int]:
        with self._lock:
            return list(self._views)

    def show(self, client_id: int, data: FocusData) -> None:
        with self._lock:
            view = self._views.get(client_id)
            client = self._clients.get(client_id)
            viewer = self._viewers.get(client_id)
        if view is None:
            if client is None or viewer is None:
                return
            view = ClientView(client, viewer, self.worker.submit)
            frame = self.updater.frame_now()
            if frame is not None:
                view.live.show(frame)
            with self._lock:
                if client_id not in self._clients:
                    return  # disconnected meanwhile
                self._views[client_id] = view
        view.show(data)

    def select(self, client_id: int, index: int | None) -> None:
        view = self.view(client_id)
        if view is not None:
            view.select(index)

    def notify(self, client_id: int, title: str, body: str) -> None:
        with self._lock:
            client = self._clients.get(client_id)
        if client is not None:
            client.add_notification(title, body, color="red", auto_close_seconds=8.0)

    def offer_snap(self, client_id: int, title: str, body: str, snap: Snap | None) -> None:
        """A dialog over the view: the warning, and a choice between the snapped point and
        the point as clicked (which is already stored: closing the dialog keeps it)."""
        with self._lock:
            client = self._clients.get(client_id)
        if client is None:
            return
        with client.gui.add_modal(title) as modal:
            client.gui.add_markdown(body)
            if snap is not None:
                snap_button = client.gui.add_button("Snap it to the main surface", color="blue")

                @snap_button.on_click
                def _(_event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
                    self.worker.submit(snap)
                    modal.close()

            keep = client.gui.add_button("Keep it as clicked" if snap is not None else "OK")

            @keep.on_click
            def _(_event: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
                modal.close()
