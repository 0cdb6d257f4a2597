"""The 3D scene: its page and websocket behind the login, the click → pose rule, edits through
the services, the live updater and the drawn arm (web/scene, docs/scene.md)."""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
import trimesh
import viser
import websockets
import websockets.sync.client
import zstandard
from fastapi.testclient import TestClient
from sqlalchemy import Engine, select
from starlette.websockets import WebSocketDisconnect
from viser import _messages
from websockets.typing import Subprotocol

from app.config.settings import Settings
from app.db import session_scope
from app.main import create_app
from app.models import AuditLog, TaughtPath, Waypoint
from app.security import create_user, user_by_name
from app.services import jobs as job_svc
from app.services import paths as path_svc
from app.services import workpieces as wp_svc
from app.services.common import NotFoundError
from app.worker.commands import Snapshot
from app.worker.loop import LoopStats
from core.gravity import transform_from_ur_pose
from core.poses import matrix_from_rotvec, rotvec_from_matrix
from core.ur_kinematics import UR10
from tests.app.conftest import PASSWORD
from tests.fakes.worker import POSE, FakeSupervisor
from web.scene import Focus, SceneServer, Viewer, install_scene
from web.scene.edits import (
    Click,
    FocusData,
    MeshCache,
    Move,
    SceneWorker,
    Select,
    Snap,
    cast_ray,
    edge_click,
    load_focus,
    pose_from_hit,
    stamp_of,
    tool_frame,
)
from web.scene.proxy import SESSION_ENDED, SESSION_GUARD, _relayed, viser_index_html
from web.scene.server import (
    FORCE_ARROW_M_PER_N,
    FRAME_MARGIN,
    MAX_HZ,
    MIN_FRAMED_RADIUS_M,
    VIEW_DIRECTION,
    ArmModel,
    LiveUpdater,
    LiveView,
    bounding_sphere,
    force_colour,
    frame_sphere,
    framed_points,
    live_frame,
    shows_force,
)

LOGIN = "/api/v1/auth/login"
PROTOCOL = f"viser-v{viser.__version__}"
TCP = (0.0, 0.0, 0.18, 0.0, 0.0, 0.0)


def _wait(check: Callable[[], Any], what: str, timeout_s: float = 5.0) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def _login(client: TestClient, username: str = "ada") -> str:
    """Log in (the session cookie stays with ``client``); the CSRF token."""
    r = client.post(LOGIN, json={"username": username, "password": PASSWORD})
    assert r.status_code == 200, r.text
    csrf: str = r.json()["csrf_token"]
    return csrf


def _decode_batch(frame: bytes) -> list[dict[str, Any]]:
    """A server → client frame (viser's wire format): the messages in it."""
    size = int.from_bytes(frame[:8], "little")
    compressed = int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16 : 16 + compressed], size)
    messages: list[dict[str, Any]] = msgspec.msgpack.decode(inner)["messages"]
    return messages


def _camera_message() -> bytes:
    message = _messages.ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0),
        position=(2.0, -2.0, 1.5),
        fov=1.0,
        near=0.01,
        far=100.0,
        image_height=480,
        image_width=640,
        look_at=(0.5, 0.0, 0.2),
        up_direction=(0.0, 0.0, 1.0),
    )
    return msgspec.msgpack.encode(message.as_serializable_dict())


# --- a workpiece (a 400 × 400 × 100 mm box, top face at z = 100 mm) and a path on it ------------

BOX_MM = (400.0, 400.0, 100.0)
BOX_POSE = wp_svc.Pose(x=500.0, y=0.0, z=50.0)
TOP_M = 0.1


def _workpiece_and_path(db: Engine, settings: Settings, n_waypoints: int = 0) -> tuple[int, int]:
    stl = trimesh.creation.box(extents=BOX_MM).export(file_type="stl")
    with session_scope(db) as s:
        ada = user_by_name(s, "ada")
        assert ada is not None
        wp = wp_svc.create_workpiece(
            s, ada, stl, "box.stl", data_dir=settings.data_dir, max_bytes=10**7
        )
        s.flush()
        wp = wp_svc.set_pose(s, ada, wp.id, BOX_POSE, expected_version=wp.version)
        waypoints = [
            path_svc.WaypointData(400.0 + 60.0 * i, 20.0 * i, 100.0, math.pi, 0.0, 0.0)
            for i in range(n_waypoints)
        ]
        path = path_svc.create_path(s, ada, "on the box", workpiece_id=wp.id, waypoints=waypoints)
        s.flush()
        return wp.id, path.id


@pytest.fixture
def scene_client(settings: Settings, db: Engine) -> Iterator[TestClient]:
    """The app with its scene (installed here unless app/main.py already does)."""
    settings = settings.model_copy(update={"scene": True})
    app = create_app(settings, supervisor_factory=FakeSupervisor)
    if not hasattr(app.state, "scene"):
        install_scene(app, settings, poll_s=0.2)
    with TestClient(app) as c:
        yield c


# --- the page and the websocket need a login --------------------------------------------------


def test_the_page_needs_a_login_and_is_visers_client(scene_client: TestClient) -> None:
    r = scene_client.get("/scene/?path=3", follow_redirects=False)
    assert r.status_code == 303
    assert r.headers["location"] == "/login?next=%2Fscene%2F%3Fpath%3D3"
    r = scene_client.get("/scene/path/3/", follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"].startswith("/login?next=")

    _login(scene_client)
    r = scene_client.get("/scene/")
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("text/html")
    assert r.content == viser_index_html()
    assert b"Viser client" in r.content
    assert "frame-ancestors 'self'" in r.headers["content-security-policy"]
    assert "connect-src 'self'" in r.headers["content-security-policy"]
    # The query form redirects to the path form: the client's websocket URL is the page's path.
    r = scene_client.get("/scene/?path=3", follow_redirects=False)
    assert r.status_code == 307 and r.headers["location"] == "/scene/path/3/"
    assert scene_client.get("/scene/path/3/").content == viser_index_html()
    # A path with a recipe version is its plan (the preview, read-only).
    preview = "/scene/plan/3/recipe-version/5/"
    for url in ("/scene/?path=3&recipe_version=5", "/scene/path/3/recipe-version/5/"):
        r = scene_client.get(url, follow_redirects=False)
        assert r.status_code == 307 and r.headers["location"] == preview
    assert scene_client.get(preview).content == viser_index_html()
    assert scene_client.get("/scene/job/3/recipe-version/5/").status_code == 404
    # The preview's fit (issue 19: the preview offers the fit; its 3D view shows that plan).
    for url, where in (
        ("/scene/?path=3&recipe_version=5&fit=composite", f"{preview}fit/composite/"),
        ("/scene/?plan=3&fit=approximate-4", "/scene/plan/3/fit/approximate-4/"),
        ("/scene/path/3/fit/composite/", "/scene/plan/3/fit/composite/"),
        ("/scene/plan/3/fit/interpolate/", "/scene/plan/3/"),  # the default: one address
    ):
        r = scene_client.get(url, follow_redirects=False)
        assert r.status_code == 307 and r.headers["location"] == where, url
    assert scene_client.get("/scene/plan/3/fit/composite/").content == viser_index_html()
    for bad in (
        "/scene/plan/3/fit/spline/",
        "/scene/plan/3/fit/composite-4/",
        "/scene/job/3/fit/composite/",
    ):
        assert scene_client.get(bad).status_code == 404, bad
    r = scene_client.get("/scene/job/7/")
    assert r.status_code == 200
    etag = r.headers["etag"]
    assert scene_client.get("/scene/job/7/", headers={"if-none-match": etag}).status_code == 304
    assert scene_client.get("/scene/bogus/1/").status_code == 404
    assert scene_client.get("/scene/path/0/").status_code == 404
    assert scene_client.get("/scene/?path=x").status_code == 404


def test_the_websocket_is_closed_without_a_session_or_from_another_origin(
    scene_client: TestClient,
) -> None:
    def refused(path: str, **headers: str) -> int:
        with (
            pytest.raises(WebSocketDisconnect) as closed,
            scene_client.websocket_connect(path, subprotocols=[PROTOCOL], headers=headers),
        ):
            pass
        return closed.value.code

    assert refused("/scene") == 1008
    assert refused("/scene/path/1") == 1008
    _login(scene_client)
    assert refused("/scene/path/1", origin="https://evil.example") == 1008
    assert refused("/scene/bogus/1") == 1008
    # Nothing on this machine reaches viser past the app: no ticket, closed at once.
    scene: SceneServer = scene_client.app.state.scene  # type: ignore[attr-defined]
    url = f"ws://127.0.0.1:{scene.port}/"
    with (
        websockets.sync.client.connect(url, subprotocols=[Subprotocol(PROTOCOL)]) as direct,
        pytest.raises(websockets.exceptions.ConnectionClosed) as closed,
    ):
        while True:
            direct.recv(timeout=5)
    assert closed.value.rcvd is not None and closed.value.rcvd.code == 1008
    assert scene.viewers() == {}


def test_through_the_proxy_a_client_gets_viser_and_its_focus_as_its_user(
    scene_client: TestClient, db: Engine, settings: Settings
) -> None:
    _wp_id, path_id = _workpiece_and_path(db, settings, n_waypoints=3)
    scene: SceneServer = scene_client.app.state.scene  # type: ignore[attr-defined]
    csrf = _login(scene_client)
    with scene_client.websocket_connect(f"/scene/path/{path_id}", subprotocols=[PROTOCOL]) as ws:
        assert str(ws.accepted_subprotocol) == PROTOCOL
        messages = _decode_batch(ws.receive_bytes())
        assert messages and all("type" in m for m in messages)
        ((client_id, viewer),) = scene.viewers().items()
        assert (viewer.username, viewer.role) == ("ada", "operator")
        assert viewer.focus == Focus("path", path_id)
        # viser counts a client as connected at its first camera message: then the view is
        # drawn for that user's focus.
        ws.send_bytes(_camera_message())
        view = _wait(lambda: scene.view(client_id), "the view")
        data = _wait(lambda: view.data, "the focus drawn")
        assert data.path_id == path_id and len(data.waypoints) == 3
        assert data.trajectory is not None and len(data.trajectory.p_m) >= 2
        assert len(view.waypoints) == 3 and view.path is not None
        assert view.gizmo is not None  # an operator may edit: a gizmo for the selection
        scene.worker.submit(Select(client_id, 1))
        _wait(lambda: view.selected == 1, "the selection")
        assert np.allclose(view.gizmo.position, data.waypoints[1].pose_mm_rad[:3] / 1000)
        # A change through the API reaches the view (the worker polls the path's version).
        r = scene_client.post(
            f"/api/v1/paths/{path_id}/waypoints",
            json={"x": 600.0, "y": 50.0, "z": 100.0, "rx": math.pi, "ry": 0.0, "rz": 0.0},
            headers={"X-CSRF-Token": csrf},
        )
        assert r.status_code == 201, r.text
        _wait(lambda: len(view.waypoints) == 4, "the API's waypoint in the view")
    _wait(lambda: not scene.viewers(), "the client's departure")


def test_an_engineer_sees_the_path_but_a_click_is_refused_in_a_notification(
    scene_client: TestClient, db: Engine, settings: Settings, monkeypatch: pytest.MonkeyPatch
) -> None:
    _wp_id, path_id = _workpiece_and_path(db, settings, n_waypoints=2)
    with session_scope(db) as s:
        create_user(s, "eng", "engineer", PASSWORD)
    scene: SceneServer = scene_client.app.state.scene  # type: ignore[attr-defined]
    told: list[str] = []
    notify = scene.notify

    def recorded(client_id: int, title: str, body: str) -> None:
        notify(client_id, title, body)  # the real client's notification
        told.append(body)

    monkeypatch.setattr(scene, "notify", recorded)
    _login(scene_client, "eng")
    with scene_client.websocket_connect(f"/scene/path/{path_id}", subprotocols=[PROTOCOL]) as ws:
        ws.receive_bytes()
        ((client_id, viewer),) = scene.viewers().items()
        ws.send_bytes(_camera_message())
        view = _wait(lambda: scene.view(client_id), "the view")
        _wait(lambda: view.data, "the focus drawn")
        assert viewer.role == "engineer" and view.gizmo is None  # nothing to edit with
        # What the mesh's click callback enqueues, as it would for this client:
        scene.worker.submit(Click(client_id, (0.45, 0.05, 1.0), (0.0, 0.0, -1.0)))
        _wait(lambda: told, "the refusal")
        assert "engineer" in told[0]
        shown = []
        for _ in range(100):
            shown = [m for m in _decode_batch(ws.receive_bytes()) if "Notification" in m["type"]]
            if shown:
                break
        assert shown and "engineer" in str(shown[0])
    assert len(_waypoints(db, path_id)) == 2
    assert _audits(db, "path.waypoint.append") == []


def test_share_requests_are_not_relayed() -> None:
    assert _relayed(msgspec.msgpack.encode({"type": "ViewerCameraMessage"}))
    assert not _relayed(msgspec.msgpack.encode({"type": "ShareUrlRequest"}))
    assert not _relayed(b"\xc1 not msgpack")


# --- click → pose -----------------------------------------------------------------------------


def _rot_y(angle: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = matrix_from_rotvec([0.0, angle, 0.0])
    return T


def _check_frame(R: np.ndarray) -> None:
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-9)
    assert np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(np.cross(R[:, 0], R[:, 1]), R[:, 2], atol=1e-9)


def test_a_click_on_a_box_gives_the_hit_point_the_tool_into_the_surface_and_x_along_travel() -> (
    None
):
    box = trimesh.creation.box(extents=(0.4, 0.4, 0.1))
    T = np.eye(4)
    T[:3, 3] = (0.5, 0.0, 0.05)
    hit = cast_ray(box, T, (0.55, 0.02, 1.0), (0.0, 0.0, -2.0))
    assert hit is not None
    assert np.allclose(hit.point, (0.55, 0.02, 0.1))
    assert np.allclose(hit.normal, (0.0, 0.0, 1.0))
    pose = pose_from_hit(hit, previous_mm_rad=[450.0, 20.0, 100.0, 0.0, 0.0, 0.0])
    assert np.allclose(pose[:3], (550.0, 20.0, 100.0))
    R = matrix_from_rotvec(pose[3:])
    _check_frame(R)
    assert np.allclose(R[:, 2], (0.0, 0.0, -1.0))  # into the surface
    assert np.allclose(R[:, 0], (1.0, 0.0, 0.0))  # along the travel
    assert np.allclose(pose[3:], (math.pi, 0.0, 0.0)) or np.allclose(pose[3:], (-math.pi, 0, 0))
    assert np.allclose(rotvec_from_matrix(R), pose[3:])
    # An oblique ray hits the same face with the same normal; travel partly along the normal
    # is projected onto the surface.
    oblique = cast_ray(box, T, (0.35, 0.0, 0.3), (1.0, 0.0, -1.0))
    assert oblique is not None and np.allclose(oblique.normal, (0.0, 0.0, 1.0))
    assert np.allclose(oblique.point, (0.55, 0.0, 0.1))
    R = matrix_from_rotvec(pose_from_hit(oblique, [550.0, -100.0, 300.0, 0, 0, 0])[3:])
    assert np.allclose(R[:, 0], (0.0, 1.0, 0.0))
    # From inside, the outward normal faces along the ray: it is turned against it.
    inside = cast_ray(box, T, (0.5, 0.0, 0.05), (0.0, 0.0, 1.0))
    assert inside is not None and np.allclose(inside.normal, (0.0, 0.0, -1.0))
    assert cast_ray(box, T, (0.55, 0.02, 1.0), (0.0, 0.0, 1.0)) is None  # pointing away
    assert cast_ray(box, T, (2.0, 2.0, 1.0), (0.0, 0.0, -1.0)) is None  # beside it


def test_the_first_click_takes_base_x_projected_on_a_tilted_surface() -> None:
    tilt = math.radians(20.0)
    box = trimesh.creation.box(extents=(0.4, 0.4, 0.1))
    T = _rot_y(tilt)
    T[:3, 3] = (0.5, 0.0, 0.0)
    hit = cast_ray(box, T, (0.5, 0.0, 1.0), (0.0, 0.0, -1.0))
    assert hit is not None
    assert np.allclose(hit.normal, (math.sin(tilt), 0.0, math.cos(tilt)))
    R = matrix_from_rotvec(pose_from_hit(hit, None)[3:])
    _check_frame(R)
    assert np.allclose(R[:, 2], -hit.normal)
    assert np.allclose(R[:, 0], (math.cos(tilt), 0.0, -math.sin(tilt)))
    # Base x along the normal itself: base y projected instead.
    R = tool_frame((1.0, 0.0, 0.0), None)
    _check_frame(R)
    assert np.allclose(R[:, 0], (0.0, 1.0, 0.0))


def test_a_click_on_a_sphere_points_the_tool_at_its_centre() -> None:
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.1)
    centre = np.array([0.5, 0.0, 0.2])
    T = np.eye(4)
    T[:3, 3] = centre
    direction = np.array([-1.0, 0.0, -1.0]) / math.sqrt(2)
    hit = cast_ray(sphere, T, centre - 0.5 * direction, direction)
    assert hit is not None
    radial = (hit.point - centre) / np.linalg.norm(hit.point - centre)
    assert abs(np.linalg.norm(hit.point - centre) - 0.1) < 1e-3
    assert np.allclose(radial, -direction, atol=0.01)
    assert float(hit.normal @ radial) > math.cos(math.radians(3.0))  # a facet's normal
    previous = (hit.point + np.array([0.0, -0.05, 0.0])) * 1000
    R = matrix_from_rotvec(pose_from_hit(hit, [*previous, 0, 0, 0])[3:])
    _check_frame(R)
    assert np.allclose(R[:, 2], -hit.normal)
    assert float(R[:, 0] @ np.array([0.0, 1.0, 0.0])) > 0.99  # the travel: +y


# --- edits through the services ---------------------------------------------------------------


@dataclass
class FakeHost:
    """The scene server as the worker sees it, recording what it is told."""

    viewers: dict[int, Viewer]
    shown_data: dict[int, FocusData] = field(default_factory=dict)
    notes: list[tuple[int, str, str]] = field(default_factory=list)
    offers: list[tuple[int, str, str, Snap | None]] = field(default_factory=list)

    def viewer(self, client_id: int) -> Viewer | None:
        return self.viewers.get(client_id)

    def shown(self, client_id: int) -> FocusData | None:
        return self.shown_data.get(client_id)

    def show(self, client_id: int, data: FocusData) -> None:
        self.shown_data[client_id] = data

    def select(self, client_id: int, index: int | None) -> None:
        pass

    def notify(self, client_id: int, title: str, body: str) -> None:
        self.notes.append((client_id, title, body))

    def offer_snap(self, client_id: int, title: str, body: str, snap: Snap | None) -> None:
        self.offers.append((client_id, title, body, snap))

    def client_ids(self) -> list[int]:
        return list(self.viewers)


def _waypoints(db: Engine, path_id: int) -> list[Waypoint]:
    with session_scope(db) as s:
        rows = list(
            s.scalars(select(Waypoint).where(Waypoint.path_id == path_id).order_by(Waypoint.index))
        )
        s.expunge_all()
        return rows


def _audits(db: Engine, action: str) -> list[AuditLog]:
    with session_scope(db) as s:
        rows = list(s.scalars(select(AuditLog).where(AuditLog.action == action)))
        s.expunge_all()
        return rows


def _viewer(db: Engine, username: str, path_id: int) -> Viewer:
    with session_scope(db) as s:
        user = user_by_name(s, username)
        assert user is not None
        return Viewer(user.id, user.username, user.role, Focus("path", path_id))


def test_clicks_append_clicked_waypoints_as_the_operator_with_audit_rows(
    db: Engine, settings: Settings
) -> None:
    _wp_id, path_id = _workpiece_and_path(db, settings)
    host = FakeHost({1: _viewer(db, "ada", path_id)})
    worker = SceneWorker(db, settings.data_dir, host)
    down = (0.0, 0.0, -1.0)
    worker.perform(Click(1, (0.45, 0.05, 1.0), down))
    worker.perform(Click(1, (0.55, 0.05, 1.0), down))
    assert host.notes == []
    rows = _waypoints(db, path_id)
    assert [w.source for w in rows] == ["clicked", "clicked"]
    assert np.allclose([rows[1].x, rows[1].y, rows[1].z], (550.0, 50.0, TOP_M * 1000))
    R = matrix_from_rotvec([rows[1].rx, rows[1].ry, rows[1].rz])
    assert np.allclose(R[:, 2], (0, 0, -1)) and np.allclose(R[:, 0], (1, 0, 0))  # travel +x
    audits = _audits(db, "path.waypoint.append")
    assert len(audits) == 2 and all(a.object_id == str(path_id) for a in audits)
    assert audits[1].after is not None and audits[1].after["source"] == "clicked"
    # The view of the path was read again after each change.
    assert host.shown_data[1].path_version == 3 and len(host.shown_data[1].waypoints) == 2
    # A click beside the workpiece adds nothing and says so.
    worker.perform(Click(1, (3.0, 3.0, 1.0), down))
    assert len(_waypoints(db, path_id)) == 2
    assert host.notes and "missed" in host.notes[-1][2]


def test_a_click_on_a_side_face_is_warned_and_snaps_to_the_main_surface(
    db: Engine, settings: Settings
) -> None:
    """Issue 19: a click near an edge landed on the side face, its tool axis 90° off the top,
    without a word. Now it is stored as clicked, the operator is warned and offered a snap."""
    _wp_id, path_id = _workpiece_and_path(db, settings)
    host = FakeHost({1: _viewer(db, "ada", path_id)})
    worker = SceneWorker(db, settings.data_dir, host)
    worker.perform(Click(1, (0.45, 0.05, 1.0), (0.0, 0.0, -1.0)))  # on the top: no warning
    assert host.offers == [] and host.notes == []
    # Towards the box's +x side (x = 0.7 m, z 0 … 0.1 m), slightly from above.
    worker.perform(Click(1, (1.2, 0.05, 0.09), (-1.0, 0.0, -0.05)))
    rows = _waypoints(db, path_id)
    assert len(rows) == 2 and rows[1].x == pytest.approx(700.0)
    (offer,) = host.offers
    _client, title, body, snap = offer
    assert "Waypoint 2" in title and "90°" in body
    assert snap is not None and snap.index == 1
    # The snapped pose: on the top, 2 mm in from the edge, tool into the top.
    x, y, z, *rv = snap.pose_mm_rad
    assert (x, y, z) == pytest.approx((698.0, 50.0, TOP_M * 1000), abs=1e-6)
    assert np.allclose(matrix_from_rotvec(rv)[:, 2], (0, 0, -1))
    worker.perform(snap)
    rows = _waypoints(db, path_id)
    assert (rows[1].x, rows[1].z) == pytest.approx((698.0, 100.0))
    assert rows[1].source == "clicked"
    # Offered on an older version (the path changed since): refused, nothing changes.
    worker.perform(snap)
    assert host.notes and "not snapped" in host.notes[-1][1]
    assert _waypoints(db, path_id)[1].x == pytest.approx(698.0)


def test_edge_click_is_quiet_on_the_surface_and_probes_around_a_first_click() -> None:
    plate = trimesh.creation.box(extents=(0.2, 0.15, 0.01))  # the 10 mm plate
    T = np.eye(4)
    down = np.array([0.0, 0.0, -1.0])
    top = cast_ray(plate, T, (0.05, 0.05, 1.0), down)
    assert top is not None
    assert edge_click(plate, T, top, down, None) is None  # every probe on the top
    # A first click on its 10 mm side, seen from above at 45°: around it the probes meet
    # the top more than the side, so the side is the odd one out.
    d = np.array([-1.0, 0.0, -1.0]) / math.sqrt(2)
    side = cast_ray(plate, T, np.array([0.1, 0.0, 0.0]) - 0.5 * d, d)
    assert side is not None and np.allclose(side.normal, (1, 0, 0))
    edge = edge_click(plate, T, side, d, None)
    assert edge is not None and edge.angle_deg == pytest.approx(90.0)
    assert edge.snapped is not None and np.allclose(edge.snapped.normal, (0, 0, 1))
    assert edge.snapped.point == pytest.approx((0.098, 0.0, 0.005))
    # A thick block's side is a surface of its own: a click in its middle is not an edge.
    block = trimesh.creation.box(extents=(0.4, 0.4, 0.1))
    side = cast_ray(block, T, np.array([0.2, 0.0, 0.0]) - 0.5 * d, d)
    assert side is not None and edge_click(block, T, side, d, None) is None


def test_an_engineers_click_is_refused_with_a_notification_and_changes_nothing(
    db: Engine, settings: Settings
) -> None:
    _wp_id, path_id = _workpiece_and_path(db, settings)
    with session_scope(db) as s:
        create_user(s, "eng", "engineer", PASSWORD)
    host = FakeHost({7: _viewer(db, "eng", path_id)})
    assert not host.viewers[7].may_edit
    worker = SceneWorker(db, settings.data_dir, host)
    worker.perform(Click(7, (0.45, 0.05, 1.0), (0.0, 0.0, -1.0)))
    assert _waypoints(db, path_id) == []
    assert _audits(db, "path.waypoint.append") == []
    ((client, title, body),) = host.notes
    assert client == 7 and "not added" in title and "engineer" in body
    with session_scope(db) as s:
        path = s.get(TaughtPath, path_id)
        assert path is not None and path.version == 1


def test_a_released_gizmo_moves_the_waypoint_based_on_the_version_shown(
    db: Engine, settings: Settings
) -> None:
    _wp_id, path_id = _workpiece_and_path(db, settings, n_waypoints=2)
    host = FakeHost({1: _viewer(db, "ada", path_id)})
    worker = SceneWorker(db, settings.data_dir, host)
    worker.reload(1)
    assert host.shown_data[1].path_version == 1
    turn = (math.cos(0.25), 0.0, 0.0, math.sin(0.25))  # 0.5 rad about z
    worker.perform(Move(1, 1, (0.47, 0.03, 0.12), turn))
    assert host.notes == []
    moved = _waypoints(db, path_id)[1]
    assert np.allclose([moved.x, moved.y, moved.z], (470.0, 30.0, 120.0))
    assert np.allclose([moved.rx, moved.ry, moved.rz], (0.0, 0.0, 0.5))
    assert moved.source == "typed"  # it keeps its source (docs/scene.md)
    (audit,) = _audits(db, "path.waypoint.update")
    assert audit.before is not None and audit.before["x"] == 460.0
    assert host.shown_data[1].path_version == 2
    # Based on a version that is no longer current (someone else changed the path): refused.
    stale = host.shown_data[1]
    with session_scope(db) as s:
        ada = user_by_name(s, "ada")
        assert ada is not None
        path_svc.append_waypoint(s, ada, path_id, path_svc.WaypointData(0, 0, 0, 0, 0, 0))
    host.shown_data[1] = stale
    worker.perform(Move(1, 0, (0.1, 0.1, 0.1), (1.0, 0.0, 0.0, 0.0)))
    assert "not moved" in host.notes[-1][1] and "version" in host.notes[-1][2]
    assert _waypoints(db, path_id)[0].x == 400.0
    assert len(_audits(db, "path.waypoint.update")) == 1
    assert host.shown_data[1].path_version == 3  # read again: the gizmo snaps back


def test_each_focus_reads_what_it_draws_through_the_services(
    db: Engine, settings: Settings
) -> None:
    from tests.app.test_api_jobs import _recipe_version

    wp_id, path_id = _workpiece_and_path(db, settings, n_waypoints=3)
    version_id = _recipe_version(db)
    meshes = MeshCache(settings.data_dir)
    with session_scope(db) as s:
        ada = user_by_name(s, "ada")
        assert ada is not None
        job, _ = job_svc.create_job(s, ada, job_svc.JobRequest(path_id, version_id))
        s.flush()
        job_id = job.id
        piece = load_focus(s, ada, Focus("workpiece", wp_id), meshes)
        plan = load_focus(s, ada, Focus("plan", path_id), meshes)
        run = load_focus(s, ada, Focus("job", job_id), meshes)
        slow = load_focus(s, ada, Focus("plan", path_id, version_id), meshes)
        with pytest.raises(NotFoundError):
            load_focus(s, ada, Focus("path", 999), meshes)
        before = stamp_of(s, Focus("path", path_id))
        path_svc.append_waypoint(s, ada, path_id, path_svc.WaypointData(0, 0, 0, 0, 0, 0))
        assert stamp_of(s, Focus("path", path_id)) != before  # the view reads it again
        # A job's caption says its state: ready, then running, is read again (issue 19).
        assert "(draft)" in run.title or "(ready)" in run.title, run.title
        job_before = stamp_of(s, Focus("job", job_id))
        job_svc.transition(s, ada, job, "ready")
        job_svc.transition(s, ada, job, "running")
        assert stamp_of(s, Focus("job", job_id)) != job_before
        assert "(running)" in load_focus(s, ada, Focus("job", job_id), meshes).title
        # Now off the line: another fit draws another curve (the preview's fit, issue 19).
        chain = load_focus(s, ada, Focus("plan", path_id, None, "composite"), meshes)
        smooth = load_focus(s, ada, Focus("plan", path_id, None, "approximate-1"), meshes)
    assert piece.workpiece is not None
    assert np.allclose(piece.workpiece.T_base_mesh[:3, 3], (0.5, 0.0, 0.05))
    assert np.allclose(piece.workpiece.mesh.extents, (0.4, 0.4, 0.1))  # mm → m
    assert plan.path_version == 1 and len(plan.waypoints) == 3
    assert plan.trajectory is not None
    assert np.allclose(plan.trajectory.p_m[0], (0.4, 0.0, 0.1), atol=1e-6)
    assert np.allclose(plan.trajectory.p_m[-1], (0.52, 0.04, 0.1), atol=1e-6)
    assert len(plan.trajectory.frame_p_m) >= 10
    assert run.trajectory is not None and len(run.waypoints) == 3
    # The recipe's 20 mm/s, not the default 50 mm/s: the job's plan and the preview with it.
    assert slow.trajectory is not None
    assert slow.trajectory.duration_s == pytest.approx(run.trajectory.duration_s)
    # A degree-1 fit is the chord from the first point to the last; the composite is not.
    assert chain.trajectory is not None and smooth.trajectory is not None
    assert "fit composite" in chain.title and "fit approximate-1" in smooth.title

    def off_chord(p: np.ndarray) -> float:
        a, b = np.array([0.4, 0.0, 0.1]), np.array([0.0, 0.0, 0.0])
        t = np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
        return float(np.max(np.linalg.norm(p - (a + t[:, None] * (b - a)), axis=1)))

    assert off_chord(smooth.trajectory.p_m) < 1e-6
    assert off_chord(chain.trajectory.p_m) > 0.01
    assert slow.trajectory.duration_s > plan.trajectory.duration_s + 1.0
    assert run.workpiece is not None and run.workpiece.key == piece.workpiece.key
    # The same mesh is parsed once for all of them.
    assert plan.workpiece is not None and plan.workpiece.mesh is piece.workpiece.mesh


# --- the live part ----------------------------------------------------------------------------


def _snapshot(pose: Any, *, mode: str = "idle", force: float = 0.0, desired: float = 0.0) -> Any:
    return Snapshot(
        t=time.monotonic(),
        mode=mode,  # type: ignore[arg-type]
        phase=None,
        job_id=None,
        progress=0.0,
        force_desired_n=desired,
        force_measured_n=force,
        pose_cmd=None,
        pose_act=np.asarray(pose, dtype=np.float64),
        safety="normal",
        fault=None,
        loop=LoopStats(0, 0.002, 0.002, 0.002, 0.002, 0, 0.002),
    )


@pytest.fixture
def bare_viser() -> Iterator[viser.ViserServer]:
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield server
    server.stop()


def test_the_updater_moves_the_same_tcp_handle_at_most_30_times_a_second(
    bare_viser: viser.ViserServer,
) -> None:
    view = LiveView(bare_viser.scene)
    tcp, links = view.tcp, view.links
    lock = threading.Lock()
    latest: list[Any] = []

    def read() -> Any:  # a new snapshot on every read: far more than 30 Hz on offer
        with lock:
            x = 0.4 + 0.001 * len(latest)
            latest.append(_snapshot([x, -0.1, 0.3, 0.0, math.pi, 0.0]))
            return latest[-1]

    updater = LiveUpdater(read, ArmModel(UR10, TCP), view.show, max_hz=1000.0)
    assert updater.period_s == pytest.approx(1.0 / MAX_HZ)  # capped
    started = time.monotonic()
    updater.start()
    time.sleep(0.5)
    updater.stop()
    elapsed = time.monotonic() - started
    assert 5 <= updater.updates <= elapsed * MAX_HZ + 1
    assert view.tcp is tcp and view.links is links  # the same handles, moved
    shown = updater.latest
    assert shown is not None
    assert np.allclose(tcp.position, shown.tcp_position)
    assert tcp.position[0] > 0.4  # it moved from the first snapshot's pose
    assert links.visible and np.allclose(links.points[-1, 1], tcp.position, atol=1e-6)
    # An unchanged snapshot is not drawn again.
    same = _snapshot(POSE)
    quiet = LiveUpdater(lambda: same, ArmModel(UR10, TCP), view.show)
    assert quiet.tick() and not quiet.tick() and quiet.updates == 1
    # Nobody watching: nothing is read or drawn; a scene that opens gets the pose of now.
    watching = [False]
    idle = LiveUpdater(read, ArmModel(UR10, TCP), view.show, wanted=lambda: watching[0])
    reads = len(latest)
    assert not idle.tick() and idle.updates == 0 and len(latest) == reads
    now = idle.frame_now()
    assert now is not None and now.tcp_position[0] == pytest.approx(0.4 + 0.001 * reads)
    watching[0] = True
    assert idle.tick() and idle.updates == 1


def test_the_force_arrow_shows_the_measured_force_coloured_by_its_error() -> None:
    arm = ArmModel(UR10, TCP)
    pose = [0.4, -0.1, 0.3, 0.0, math.pi, 0.0]  # tool z pointing down
    frame = live_frame(_snapshot(pose, mode="job", force=10.0, desired=10.0), arm)
    assert frame is not None and frame.force_points is not None
    start, end = frame.force_points[0]
    assert np.allclose(end, pose[:3])
    assert np.allclose(end - start, (0.0, 0.0, -10.0 * FORCE_ARROW_M_PER_N), atol=1e-9)
    assert frame.force_rgb == force_colour(0.0)
    off = live_frame(_snapshot(pose, mode="job", force=10.0, desired=20.0), arm)
    assert off is not None and off.force_rgb == force_colour(10.0) != frame.force_rgb
    assert force_colour(10.0)[0] > 200 and force_colour(10.0)[1] < 50  # red
    assert force_colour(0.0)[1] > force_colour(0.0)[0]  # green
    idle = live_frame(_snapshot(pose), arm)
    assert idle is not None and idle.force_points is None
    assert live_frame(_snapshot([math.nan, 0, 0, 0, 0, 0]), arm) is None


def test_the_arms_chain_ends_at_the_tcp() -> None:
    arm = ArmModel(UR10, TCP)
    pose = np.array([0.4, -0.1, 0.3, 0.3, math.pi - 0.2, 0.1])
    drawn = arm.solve(pose)
    assert drawn is not None
    segments = drawn.segments()
    assert np.allclose(segments[0, 0], 0.0)  # from the base
    assert np.allclose(segments[1:, 0], segments[:-1, 1])  # a connected chain
    assert np.allclose(segments[-1, 1], pose[:3], atol=1e-9)  # to the TCP
    assert np.allclose(drawn.T_base_tcp, transform_from_ur_pose(pose), atol=1e-9)
    lengths = np.linalg.norm(segments[:, 1] - segments[:, 0], axis=1)
    assert np.allclose(lengths, (UR10.d1, -UR10.a2, -UR10.a3, UR10.d4, UR10.d5, UR10.d6, 0.18))
    # The next pose nearby keeps the branch; one out of reach draws no arm.
    again = arm.solve(pose + np.array([0.01, 0.0, 0.0, 0.0, 0.0, 0.0]))
    assert again is not None and np.max(np.abs(again.q - drawn.q)) < 0.2
    assert arm.solve([3.0, 0.0, 0.3, 0.0, math.pi, 0.0]) is None


def test_a_logout_ends_the_scene_connection(
    scene_client: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    from web.scene import proxy

    monkeypatch.setattr(proxy, "REAUTH_S", 0.1)
    scene: SceneServer = scene_client.app.state.scene  # type: ignore[attr-defined]
    csrf = _login(scene_client)
    with scene_client.websocket_connect("/scene", subprotocols=[PROTOCOL]) as ws:
        ws.receive_bytes()
        assert len(scene.viewers()) == 1
        r = scene_client.post("/api/v1/auth/logout", headers={"X-CSRF-Token": csrf})
        assert r.status_code == 204, r.text
        _wait(lambda: not scene.viewers(), "the relay to close")
        while (message := ws.receive())["type"] != "websocket.close":
            pass
        assert message["code"] == 1008
        # The reason the page's guard recognises: viser's client then stops reconnecting.
        assert message.get("reason") == SESSION_ENDED


# --- the camera, the force arrow's views, a moved waypoint's source, the page's guard ----------


def _focus_data(db: Engine, settings: Settings, focus_of: Callable[[int, int], Focus]) -> Any:
    wp_id, path_id = _workpiece_and_path(db, settings, n_waypoints=3)
    with session_scope(db) as s:
        ada = user_by_name(s, "ada")
        assert ada is not None
        return load_focus(s, ada, focus_of(wp_id, path_id), MeshCache(settings.data_dir))


def test_a_views_camera_looks_at_its_workpiece_from_above_in_front_and_fits_it(
    db: Engine, settings: Settings
) -> None:
    for focus_of in (lambda wp, _p: Focus("workpiece", wp), lambda _wp, p: Focus("path", p)):
        data = _focus_data(db, settings, focus_of)
        points = framed_points(data)
        assert points is not None and len(points) == 8  # the box's corners: the mesh
        sphere = bounding_sphere(points)
        assert sphere is not None
        centre, radius = sphere
        assert np.allclose(centre, (0.5, 0.0, 0.05))  # the box's centre, base frame
        assert radius == pytest.approx(math.hypot(0.2, 0.2, 0.05))
        fov, aspect = 1.0, 640 / 480
        framing = frame_sphere(centre, radius, fov, aspect)
        assert np.allclose(framing.look_at, centre) and np.allclose(framing.up, (0, 0, 1))
        seen_from = (framing.position - centre) / framing.distance
        assert np.allclose(seen_from, VIEW_DIRECTION)
        assert seen_from[2] > 0.5 and seen_from[0] > 0.5  # above, and in front (+x)
        # The sphere just fits the narrower (vertical) field of view, with the margin.
        assert math.asin(FRAME_MARGIN * radius / framing.distance) == pytest.approx(fov / 2)
        # What the view's centre shows: the ray through it hits the box's top face.
        hit = cast_ray(
            data.workpiece.mesh,
            data.workpiece.T_base_mesh,
            framing.position,
            centre - framing.position,
        )
        assert hit is not None and np.allclose(hit.normal, (0.0, 0.0, 1.0))
        assert hit.point[2] == pytest.approx(TOP_M)
    # A portrait view: the horizontal field of view is the narrower one, the camera further.
    tall = frame_sphere(centre, radius, 1.0, 0.5)
    assert tall.distance > framing.distance
    assert math.asin(FRAME_MARGIN * radius / tall.distance) == pytest.approx(
        math.atan(math.tan(0.5) * 0.5)
    )


def test_a_plan_frames_its_path_a_job_adds_the_tcp_and_the_cell_keeps_its_camera(
    db: Engine, settings: Settings
) -> None:
    plan = _focus_data(db, settings, lambda _wp, p: Focus("plan", p))
    points = framed_points(plan)
    assert points is not None and plan.trajectory is not None
    # The path's waypoints and its planned samples, not the box: (400, 0) … (520, 40) mm.
    assert np.allclose(points.min(axis=0), (0.4, 0.0, 0.1), atol=1e-6)
    assert np.allclose(points.max(axis=0), (0.52, 0.04, 0.1), atol=1e-6)
    # A job adds the TCP (here a plan's data relabelled as a job's).
    job = dataclasses.replace(plan, focus=Focus("job", 7))
    tcp = np.array([0.4, -0.1, 0.3])
    with_tcp = framed_points(job, tcp)
    assert with_tcp is not None and np.allclose(with_tcp[-1], tcp)
    assert np.allclose(framed_points(job), points)  # no TCP known yet: the path alone
    # A path without a workpiece: its waypoints; one waypoint: the smallest sphere.
    bare = dataclasses.replace(plan, focus=Focus("path", 1), workpiece=None, trajectory=None)
    alone = framed_points(bare)
    assert alone is not None and len(alone) == 3
    one = dataclasses.replace(bare, waypoints=bare.waypoints[:1])
    sphere = bounding_sphere(framed_points(one))
    assert sphere is not None and sphere[1] == MIN_FRAMED_RADIUS_M
    # The cell, and a path with nothing in it yet: nothing to frame.
    assert framed_points(FocusData(Focus(), "the cell")) is None
    assert framed_points(dataclasses.replace(bare, waypoints=())) is None


def test_the_view_sets_its_clients_camera_once_when_it_opens(
    scene_client: TestClient, db: Engine, settings: Settings
) -> None:
    _wp_id, path_id = _workpiece_and_path(db, settings, n_waypoints=2)
    scene: SceneServer = scene_client.app.state.scene  # type: ignore[attr-defined]
    csrf = _login(scene_client)
    with scene_client.websocket_connect(f"/scene/path/{path_id}", subprotocols=[PROTOCOL]) as ws:
        ws.receive_bytes()
        ((client_id, _viewer),) = scene.viewers().items()
        ws.send_bytes(_camera_message())
        view = _wait(lambda: scene.view(client_id), "the view")
        framing = _wait(lambda: view.framing, "the camera framed")
        assert np.allclose(framing.look_at, (0.5, 0.0, 0.05))  # the box's centre
        assert np.allclose(view.client.camera.look_at, framing.look_at)
        assert np.allclose(view.client.camera.position, framing.position)
        # The client was told: the look-at point last, after the position.
        sent: list[dict[str, Any]] = []
        for _ in range(100):
            sent += _decode_batch(ws.receive_bytes())
            if any(m["type"] == "SetCameraLookAtMessage" for m in sent):
                break
        look = [m for m in sent if m["type"] == "SetCameraLookAtMessage"]
        assert look and np.allclose(look[-1]["look_at"], framing.look_at)
        assert not look[-1].get("initial")  # this client's camera, not the server's default
        # A later change (a waypoint by the API) redraws the view but leaves the camera alone.
        r = scene_client.post(
            f"/api/v1/paths/{path_id}/waypoints",
            json={"x": 600.0, "y": 50.0, "z": 100.0, "rx": math.pi, "ry": 0.0, "rz": 0.0},
            headers={"X-CSRF-Token": csrf},
        )
        assert r.status_code == 201, r.text
        _wait(lambda: len(view.waypoints) == 3, "the API's waypoint in the view")
        assert view.framing is framing


def _job_snapshot(job_id: int | None, **kwargs: Any) -> Any:
    pose = [0.4, -0.1, 0.3, 0.0, math.pi, 0.0]
    return dataclasses.replace(_snapshot(pose, **kwargs), job_id=job_id)


def test_the_force_arrow_shows_in_the_cells_view_and_that_jobs_view_only(
    bare_viser: viser.ViserServer,
) -> None:
    arm = ArmModel(UR10, TCP)
    running = live_frame(_job_snapshot(7, mode="job", force=10.0, desired=10.0), arm)
    assert running is not None and running.job_id == 7 and running.force_points is not None
    assert shows_force(Focus(), running)
    assert shows_force(Focus("job", 7), running)
    assert not shows_force(Focus("job", 8), running)
    for other in (Focus("path", 7), Focus("plan", 7), Focus("plan", 7, 2), Focus("workpiece", 7)):
        assert not shows_force(other, running)
    idle = live_frame(_job_snapshot(None), arm)
    assert idle is not None and idle.job_id is None and not shows_force(Focus(), idle)
    # The handles: the same arrow, visible only where it belongs (one view at a time: they
    # share the scene's names here).
    for focus, visible in ((Focus(), True), (Focus("job", 7), True), (Focus("path", 3), False)):
        view = LiveView(bare_viser.scene, focus)
        arrow = view.force
        view.show(running)
        assert arrow.visible is visible and view.latest is running
        if visible:
            assert np.allclose(arrow.points, running.force_points)
        view.show(idle)
        assert not arrow.visible and view.force is arrow


def test_a_moved_hand_guided_waypoint_stays_hand_guided(db: Engine, settings: Settings) -> None:
    wp_id, _ = _workpiece_and_path(db, settings)
    with session_scope(db) as s:
        ada = user_by_name(s, "ada")
        assert ada is not None
        taught = [
            path_svc.WaypointData(400.0 + 60.0 * i, 0.0, 100.0, math.pi, 0.0, 0.0, source=src)
            for i, src in enumerate(("hand_guided", "imported"))
        ]
        path = path_svc.create_path(s, ada, "taught by hand", workpiece_id=wp_id, waypoints=taught)
        s.flush()
        path_id = path.id
    host = FakeHost({1: _viewer(db, "ada", path_id)})
    worker = SceneWorker(db, settings.data_dir, host)
    worker.reload(1)
    worker.perform(Move(1, 0, (0.41, 0.01, 0.1), (0.0, 1.0, 0.0, 0.0)))
    worker.perform(Move(1, 1, (0.47, 0.02, 0.1), (0.0, 1.0, 0.0, 0.0)))
    assert host.notes == []
    rows = _waypoints(db, path_id)
    assert [w.source for w in rows] == ["hand_guided", "imported"]
    assert np.allclose([rows[0].x, rows[0].y], (410.0, 10.0))
    audits = _audits(db, "path.waypoint.update")
    assert [a.after["source"] for a in audits if a.after] == ["hand_guided", "imported"]


def test_the_page_is_visers_with_the_session_guard_before_its_script() -> None:
    original = (Path(viser.__file__).parent / "client" / "build" / "index.html").read_bytes()
    page = viser_index_html()
    assert page.count(SESSION_GUARD) == 1
    assert page.replace(SESSION_GUARD, b"") == original  # nothing else changed
    assert page.index(SESSION_GUARD) < page.index(b"<script", page.index(SESSION_GUARD) + 1)
    assert (
        SESSION_ENDED.encode() in SESSION_GUARD
        and b"<script" not in original[: page.index(SESSION_GUARD)]
    )


def test_the_plan_view_carries_the_bezier_control_polygon() -> None:
    """The preview shows the curve's control polygon: the control points, ends on the path."""
    from app.services.paths import plan_poses
    from web.scene.edits import _trajectory

    poses = [
        [400.0 + 40.0 * i, -100.0 + 10.0 * (i % 2), 290.0, 0.0, 3.14159, 0.0] for i in range(5)
    ]
    for fit in ("interpolate", "composite"):
        traj = plan_poses(poses, v_max_mm_per_s=30.0, rate_hz=100.0, fit=fit)
        control = _trajectory(traj).control_m
        assert control.shape[1] == 3 and len(control) >= 5
        # A Bézier curve starts and ends at its first and last control points.
        assert control[0] == pytest.approx(traj.p_base_m[0], abs=1e-9)
        assert control[-1] == pytest.approx(traj.p_base_m[-1], abs=1e-6)


def test_what_the_scene_uses_of_visers_internals_is_in_the_installed_viser(
    scene_client: TestClient,
) -> None:
    """Each internal web/scene/viser_internals.py reaches for, against the viser installed: an
    upgrade that moves one fails here by name."""
    import rich

    from web.scene.viser_internals import (
        SUBPROTOCOL_PREFIX,
        client_index_html,
        live_connection,
        silence_viser_banner,
    )

    scene: SceneServer = scene_client.app.state.scene  # type: ignore[attr-defined]
    server = scene._viser
    assert server is not None
    assert isinstance(server._websock_server._live_connections, dict)
    assert live_connection(server, -1) is None and live_connection(None, 0) is None
    page = client_index_html()
    assert page.lstrip().lower().startswith(b"<!doctype html") and b"<script" in page
    assert f"{SUBPROTOCOL_PREFIX}{viser.__version__}" == PROTOCOL
    console = rich.get_console()
    was = console.quiet
    try:
        console.quiet = False
        silence_viser_banner()
        assert console.quiet
    finally:
        console.quiet = was
