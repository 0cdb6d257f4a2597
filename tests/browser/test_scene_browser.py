"""The 3D scene (viser through the app) in a real Chromium against the real service.

A box uploaded as a workpiece under the simulated arm (it rests at x 400, y −100, z 300 mm,
tool down), a path on it, and its teach view ``/scene/path/<id>/``: the canvas draws with
the box filling the view (the camera is framed on the focus, docs/scene.md), a click at the
view's centre adds a ``clicked`` waypoint on the box's top face with the tool into it, an
engineer's click is refused in viser's own notification, the plan view with a recipe draws,
and without a login the page sends the browser to the login. No jobs: the one simulated cell
is shared with the other browser tests.

Issue 19's items run in the teach page itself, where an operator meets the view, at both of
its widths (1280×800 and 800 px): viser's panel out of the way and clicks on the mesh not
swallowed, a click on the side face warned and snapped to the top, and the view resizable.
One page and one scene per width: SwiftShader draws every pixel on the CPU, which the other
browser tests share. The others (plan, engineer, login) open the scene's own page at a
smaller :data:`VIEWPORT`.
"""

from __future__ import annotations

import io
import math
import re
import time
import uuid
from collections.abc import Callable
from typing import Any
from urllib.parse import quote, urlsplit

import httpx2 as httpx
import numpy as np
import pytest

from core.poses import matrix_from_rotvec
from tests.browser import conftest
from tests.browser.conftest import (
    PASSWORD,
    USERS,
    WIDTHS,
    ConsoleLog,
    Server,
    shot,
    sim_recipe_version,
)

API = "/api/v1"
Tokens = dict[str, dict[str, str]]

#: The box (mm) and its pose: centred under the arm's rest pose, its top face at z = 170 mm.
BOX_MM = (200.0, 150.0, 40.0)
BOX_POSE = {"x": 400.0, "y": -100.0, "z": 150.0, "rx": 0.0, "ry": 0.0, "rz": 0.0}
TOP_MM = BOX_POSE["z"] + BOX_MM[2] / 2
#: The scene's own pages' viewport: SwiftShader renders every pixel on the CPU, which the
#: other browser tests share.
VIEWPORT = {"width": 960, "height": 640}
#: A screenshot waits for a new frame; on a loaded machine a software-rendered one is slow.
SHOT_TIMEOUT_MS = 40_000


@pytest.fixture(scope="module")
def tokens(server: Server) -> Tokens:
    """Bearer headers per user name for set-up by API (the conftest's ``tokens`` leaves its
    admin client open, and an open socket fails the run under ``filterwarnings = error``)."""
    out = {}
    with httpx.Client(base_url=server.url, timeout=15) as admin:
        r = admin.post(f"{API}/auth/login", json={"username": "root", "password": PASSWORD})
        assert r.status_code == 200, r.text
        admin.headers["X-CSRF-Token"] = r.json()["csrf_token"]
        for user in admin.get(f"{API}/users").json()["items"]:
            if user["username"] in USERS:
                r = admin.post(f"{API}/users/{user['id']}/tokens", json={"name": "scene-tests"})
                assert r.status_code == 201, r.text
                out[user["username"]] = {"Authorization": f"Bearer {r.json()['token']}"}
    return out


def _client(server: Server, tokens: Tokens, user: str) -> httpx.Client:
    return httpx.Client(base_url=server.url, headers=tokens[user], timeout=15)


def _name(what: str) -> str:
    return f"{what} {uuid.uuid4().hex[:8]}"


@pytest.fixture(scope="module")
def workpiece(server: Server, tokens: Tokens, tmp_path_factory: pytest.TempPathFactory) -> int:
    """The box, uploaded (mm) and posed by ada through the API: its id."""
    import trimesh

    mesh = tmp_path_factory.mktemp("scene") / "box.stl"
    trimesh.creation.box(extents=BOX_MM).export(mesh)
    with _client(server, tokens, "ada") as c:
        r = c.post(
            f"{API}/workpieces",
            files={"file": ("box.stl", mesh.read_bytes(), "model/stl")},
            data={"name": _name("scene box"), "units": "mm"},
        )
        assert r.status_code == 201, r.text
        wp = r.json()
        r = c.put(f"{API}/workpieces/{wp['id']}/pose", json={**BOX_POSE, "version": wp["version"]})
        assert r.status_code == 200, r.text
        return int(wp["id"])


@pytest.fixture(scope="module")
def path_id(server: Server, tokens: Tokens, workpiece: int) -> int:
    """An empty path on the box: the teach view's focus."""
    return _new_path(server, tokens, workpiece, [])


def _new_path(
    server: Server, tokens: Tokens, workpiece_id: int, waypoints: list[dict[str, float]]
) -> int:
    with _client(server, tokens, "ada") as c:
        r = c.post(
            f"{API}/paths",
            json={"name": _name("scene"), "workpiece_id": workpiece_id, "waypoints": waypoints},
        )
        assert r.status_code == 201, r.text
        return int(r.json()["id"])


def _waypoints(server: Server, tokens: Tokens, path_id: int) -> list[dict[str, Any]]:
    with _client(server, tokens, "ada") as c:
        r = c.get(f"{API}/paths/{path_id}")
        assert r.status_code == 200, r.text
        rows: list[dict[str, Any]] = r.json()["waypoints"]
        return rows


def _login(page: Any, username: str, next_path: str) -> None:
    """conftest's login, then wait until the browser is at ``next_path`` itself: conftest's
    own wait (a glob ending in the path) already matches ``/login?next=<path>``."""
    conftest.login(page, username, next_path)
    page.wait_for_url(lambda url: urlsplit(url).path == next_path)


# --- reading the canvas -----------------------------------------------------------------------


def _canvas(page: Any, where: Any = None) -> np.ndarray:
    """The viser canvas as it is on screen: (h, w, 3) uint8. ``where`` is the frame it is in
    (the teach page's view), the page itself by default."""
    from PIL import Image

    # The page's screenshot clipped to the canvas (an element screenshot waits for the
    # element to be "stable", which a canvas drawing frames never is). A box in a frame is
    # given in the page's viewport too.
    box = (where or page).locator("canvas").first.bounding_box()
    assert box is not None
    png = page.screenshot(clip=box, animations="allow", timeout=SHOT_TIMEOUT_MS)
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def _bluish(image: np.ndarray) -> np.ndarray:
    """The pixels tinted like the workpiece's blue-grey (170, 190, 215) as lit: blue above
    red and green; the background is white and the floor grid neutral grey."""
    rgb = image.astype(np.int16)
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return (b - r >= 8) & (b - g >= 3)


def _like(image: np.ndarray, colour: np.ndarray, tolerance: float = 8.0) -> np.ndarray:
    return np.all(np.abs(image.astype(np.float64) - colour) <= tolerance, axis=-1)


def _wait_canvas(
    page: Any,
    ready: Callable[[np.ndarray], bool],
    what: str,
    timeout_s: float = 45.0,
    where: Any = None,
) -> np.ndarray:
    (where or page).wait_for_selector("canvas")
    deadline = time.monotonic() + timeout_s
    while True:
        image = _canvas(page, where)
        if ready(image):
            return image
        if time.monotonic() > deadline:
            shot(page, f"scene-timeout-{what.replace(' ', '-')}")
            pytest.fail(f"the scene's canvas never showed {what}")
        time.sleep(0.3)


def _centre_patch(image: np.ndarray, half: int = 6) -> np.ndarray:
    h, w = image.shape[:2]
    return image[h // 2 - half : h // 2 + half, w // 2 - half : w // 2 + half]


def _not_blank(image: np.ndarray) -> bool:
    return len(np.unique(image.reshape(-1, 3)[::7], axis=0)) > 20


def _mesh_fills_the_middle(image: np.ndarray) -> bool:
    """Drawn, the box covering the view's middle, and its top face (lit evenly: no shadows) a
    good part of the whole view: the camera framed on it. (A waypoint's frame may be in the
    middle too: the teach test clicks one there.)"""
    middle = _centre_patch(image, 30)
    blue = _bluish(middle)
    if not (_not_blank(image) and blue.mean() > 0.6):
        return False
    face = np.median(middle[blue], axis=0)
    return bool(_like(image, face).mean() > 0.12)


def _canvas_centre(where: Any) -> tuple[float, float]:
    box = where.locator("canvas").first.bounding_box()
    assert box is not None
    return box["x"] + box["width"] / 2, box["y"] + box["height"] / 2


PANEL = '[data-testid="floating-panel"]'


def _open_panel(where: Any) -> None:
    """Open viser's panel, which the view starts with collapsed to its title bar."""
    where.locator(f'{PANEL} [data-dock-tab="viser-control-panel"]').first.click()
    where.wait_for_function(
        "sel => document.querySelector(sel).getBoundingClientRect().height > 80", arg=PANEL
    )


# --- the tests --------------------------------------------------------------------------------


def _open_scene(page: Any, username: str, url: str) -> np.ndarray:
    """Log in, open the scene at ``url`` and wait for the box at the view's centre."""
    page.set_viewport_size(VIEWPORT)
    _login(page, username, url)
    return _wait_canvas(page, _mesh_fills_the_middle, "the workpiece at the centre")


@pytest.fixture(params=sorted(WIDTHS), ids=lambda w: f"{w}px")
def width(request: pytest.FixtureRequest) -> dict[str, int]:
    return WIDTHS[str(request.param)]


def _teach_view(page: Any, path_id: int) -> Any:
    """The teach page's 3D view, scrolled to just below the sticky header (at 800 px the
    header and the page's title push it partly off the screen): the scene's frame."""
    page.wait_for_function(
        "p => document.getElementById('scene').contentWindow.location.pathname === p",
        arg=f"/scene/path/{path_id}/",
    )
    page.evaluate(
        """() => { const view = document.getElementById("scene-frame").getBoundingClientRect();
        const header = document.getElementById("header").getBoundingClientRect();
        window.scrollBy(0, view.top - header.bottom - 4); }"""
    )
    frame = page.frame(url=lambda u: urlsplit(u).path == f"/scene/path/{path_id}/")
    assert frame is not None
    view = page.locator("#scene-frame").bounding_box()
    assert view is not None and view["y"] + view["height"] <= page.viewport_size["height"], view
    return frame


def _added(server: Server, tokens: Tokens, path_id: int, count: int, what: str) -> dict[str, Any]:
    """The waypoint a click added to the ``count`` the path had: the last one."""
    deadline = time.monotonic() + 15
    while len(rows := _waypoints(server, tokens, path_id)) == count:
        assert time.monotonic() < deadline, f"{what} added no waypoint"
        time.sleep(0.2)
    assert len(rows) == count + 1
    return rows[-1]


def _top_face_ends(image: np.ndarray, x: int, y: int) -> int:
    """Where the top face, as drawn, ends below ``(x, y)`` on its column (canvas px): the
    first of 3 rows, 5 px wide, that is no longer the top's even shade; the canvas's height
    when none is. The walk onto the side face starts just above it instead of at the view's
    middle: each click costs seconds of software-rendered frames."""
    face = np.median(_centre_patch(image, 30)[_bluish(_centre_patch(image, 30))], axis=0)
    column = image[:, max(x - 2, 0) : x + 3]
    on_top = _like(column, face, tolerance=10.0).all(axis=1)
    for row in range(y, image.shape[0] - 3):
        if not on_top[row : row + 3].any():
            return row
    return int(image.shape[0])


def _axis_pixels(image: np.ndarray, x: int, y: int, half: int = 24) -> int:
    """The pixels near ``(x, y)`` (canvas px) in a frame's red or green axis."""
    patch = image[max(y - half, 0) : y + half, max(x - half, 0) : x + half].astype(np.int16)
    r, g, b = patch[..., 0], patch[..., 1], patch[..., 2]
    red = (r > 170) & (g < 90) & (b < 90)
    green = (g > 150) & (r < 90) & (b < 110)
    return int((red | green).sum())


def _wait_frame_gone(
    page: Any, scene: Any, clean: np.ndarray, at: tuple[int, int], timeout_s: float = 20.0
) -> None:
    """Wait until the view has drawn the path again without the frame of a waypoint taken
    back near ``at``: no more axis pixels there than before any click (``clean``). A click on
    a frame selects it instead of adding a waypoint, and the view redraws a path changed
    elsewhere only on its next poll, later on a loaded machine."""
    allowed = _axis_pixels(clean, *at) + 3
    deadline = time.monotonic() + timeout_s
    while _axis_pixels(_canvas(page, scene), *at) > allowed:
        assert time.monotonic() < deadline, f"the view still shows a frame at {at}"
        page.wait_for_timeout(200)


def _tool_axis_z(waypoint: dict[str, Any]) -> float:
    """The tool's z axis against the base's +z (the top face's normal)."""
    R = matrix_from_rotvec([waypoint["rx"], waypoint["ry"], waypoint["rz"]])
    return float(R[:, 2] @ np.array([0.0, 0.0, 1.0]))


def test_in_the_teach_page_the_view_adds_clicks_warns_at_an_edge_and_resizes(
    page: Any, server: Server, tokens: Tokens, workpiece: int, width: dict[str, int]
) -> None:
    """Issue 19, "Teaching", at both widths, in the teach page: viser's panel covered a
    quarter of the small view and swallowed clicks on the mesh; now it starts collapsed to
    its title bar and a click at the view's centre adds a ``clicked`` waypoint on the box's
    top, the tool into it. A click near an edge landed on the side face, its tool axis 90° off
    the top, with no warning: with a waypoint on the top (the neighbour), clicks walk down
    the view across the top's near-left edge (each one on the top taken back, so that no
    frame is in the way of the next); the first one on the side brings the dialog, whose
    snap puts it on the top. And the view is made taller by its corner."""
    top = {"x": 360.0, "y": -60.0, "z": TOP_MM, "rx": math.pi, "ry": 0.0, "rz": 0.0}
    path = _new_path(server, tokens, workpiece, [{**top, "source": "clicked"}])
    page.set_viewport_size(width)
    _login(page, "ada", f"/paths/{path}")
    scene = _teach_view(page, path)
    clean = _wait_canvas(page, _mesh_fills_the_middle, "the workpiece at the centre", where=scene)
    canvas = scene.locator("canvas").first.bounding_box()
    panel = scene.locator(PANEL).first.bounding_box()
    assert canvas is not None and panel is not None
    assert panel["height"] < 60, panel
    assert panel["width"] * panel["height"] < 0.05 * canvas["width"] * canvas["height"]
    shot(page, f"scene-teach-{width['width']}")

    # A click at the centre: on the top, not swallowed by the panel, not warned.
    dialog = scene.get_by_text("may be on an edge")
    page.mouse.click(*_canvas_centre(scene))
    added = _added(server, tokens, path, 1, "the click at the centre")
    assert added["source"] == "clicked"
    # On the box's top face, near the middle of it (the view looks at the box's centre).
    assert added["z"] == pytest.approx(TOP_MM, abs=1.0)
    assert abs(added["x"] - BOX_POSE["x"]) < BOX_MM[0] / 2
    assert abs(added["y"] - BOX_POSE["y"]) < BOX_MM[1] / 2
    assert _tool_axis_z(added) < -0.9  # the tool's z axis into the surface (normal +z)
    assert dialog.count() == 0, "a click on the top was warned"
    # The teach page's table beside the view lists it too.
    page.wait_for_function("document.querySelectorAll('#waypoints tbody tr').length === 2")

    # Left of the centre, where the top's near-left edge and the side below it are in view
    # (docs/scene.md, The camera: from +x turned 30° towards −y, 45° above); in canvas px,
    # from a little above where the top's shade ends on that column.
    x = round(0.40 * canvas["width"])
    y = max(_top_face_ends(clean, x, round(0.55 * canvas["height"])) - 8, 0)
    with _client(server, tokens, "ada") as c:
        assert c.delete(f"{API}/paths/{path}/waypoints/1").status_code == 200
        while True:
            assert y < canvas["height"] - 10, "no click reached the side face"
            _wait_frame_gone(page, scene, clean, (x, y))
            page.mouse.click(canvas["x"] + x, canvas["y"] + y)
            side = _added(server, tokens, path, 1, f"the click at {y} px")
            if abs(_tool_axis_z(side)) < 0.2:
                break  # on the side (or on the edge itself, as the side's)
            assert _tool_axis_z(side) < -0.9, side  # on the top
            assert dialog.count() == 0, "a click on the top was warned"
            assert c.delete(f"{API}/paths/{path}/waypoints/1").status_code == 200
            y += 4
    dialog.first.wait_for()
    assert "90°" in scene.inner_text("body")
    shot(page, f"scene-edge-warning-{width['width']}")
    scene.get_by_role("button", name="Snap it to the main surface").click()
    deadline = time.monotonic() + 15
    while abs((snapped := _waypoints(server, tokens, path)[-1])["z"] - TOP_MM) > 1e-6:
        assert time.monotonic() < deadline, "the snap did not reach the waypoint"
        time.sleep(0.2)
    assert len(_waypoints(server, tokens, path)) == 2  # moved, not added
    assert _tool_axis_z(snapped) < -0.99  # into the top
    assert math.dist((snapped["x"], snapped["y"]), (side["x"], side["y"])) < 5.0

    # The panel's + opens it: what a click does.
    _open_panel(scene)
    assert "Click the workpiece to add a waypoint" in scene.inner_text("body")

    # Taller by its bottom-right corner (the browser's own resize handle); the scene follows.
    frame = page.locator("#scene-frame").bounding_box()
    assert frame is not None
    corner = (frame["x"] + frame["width"] - 3, frame["y"] + frame["height"] - 3)
    grow_px = min(120.0, page.viewport_size["height"] - corner[1] - 5)
    assert grow_px > 60, frame
    page.mouse.move(*corner)
    page.mouse.down()
    page.mouse.move(corner[0], corner[1] + grow_px, steps=6)
    page.mouse.up()
    taller = page.locator("#scene-frame").bounding_box()
    assert taller is not None
    assert taller["height"] == pytest.approx(frame["height"] + grow_px, abs=8), (frame, taller)
    scene.wait_for_function(
        "h => document.querySelector('canvas').getBoundingClientRect().height >= h",
        arg=canvas["height"] + grow_px - 10,
    )


def _recipe_version(server: Server, tokens: Tokens) -> int:
    """A recipe for the simulated cell, made by the engineer: its version's id."""
    version = sim_recipe_version()
    with _client(server, tokens, "eng") as c:
        r = c.post(f"{API}/recipes", json={"name": _name("scene finish"), "version": version})
        assert r.status_code == 201, r.text
        return int(r.json()["version"]["id"])


def test_the_plan_view_with_a_recipe_version_draws_its_plan(
    page: Any, server: Server, tokens: Tokens, workpiece: int
) -> None:
    # A stroke of 160 mm along the box's top face, the tool down (rx = π: z into the face).
    stroke = [
        {"x": x, "y": BOX_POSE["y"], "z": TOP_MM, "rx": math.pi, "ry": 0.0, "rz": 0.0}
        for x in (320.0, 400.0, 480.0)
    ]
    plan_path = _new_path(server, tokens, workpiece, stroke)
    version_id = _recipe_version(server, tokens)
    with _client(server, tokens, "ada") as c:
        r = c.post(f"{API}/paths/{plan_path}/plan", json={"recipe_version_id": version_id})
        assert r.status_code == 200, r.text
        with_recipe = r.json()
        r = c.post(f"{API}/paths/{plan_path}/plan", json={})
        assert r.status_code == 200, r.text
        default = r.json()
    # The recipe's 30 mm/s, not the default 50 mm/s: the two can be told apart in the panel.
    assert f"{with_recipe['duration_s']:.1f}" != f"{default['duration_s']:.1f}"

    page.set_viewport_size(VIEWPORT)
    _login(page, "ada", f"/scene/plan/{plan_path}/recipe-version/{version_id}/")

    def path_drawn(image: np.ndarray) -> bool:
        # The planned path's blue (30, 110, 230), unlike the frames' pure blue axes.
        rgb = image.astype(np.int16)
        r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
        spline = (r < 90) & (g > 70) & (g < 160) & (b > 180)
        return _not_blank(image) and int(spline.sum()) > 150

    _wait_canvas(page, path_drawn, "the planned path")
    _open_panel(page)
    panel = page.get_by_text("planned:").first
    text = panel.inner_text()
    assert f"{with_recipe['length_mm']:.0f} mm, {with_recipe['duration_s']:.1f} s" in text
    assert "Click the workpiece" not in page.inner_text("body")  # a preview: nothing to edit
    shot(page, "scene-plan")


def test_an_engineers_click_is_refused_and_a_logout_ends_the_scene_quietly(
    page: Any, console: ConsoleLog, server: Server, tokens: Tokens, path_id: int
) -> None:
    sockets: list[Any] = []
    page.on("websocket", sockets.append)
    before = _waypoints(server, tokens, path_id)
    _open_scene(page, "eng", f"/scene/path/{path_id}/")
    page.mouse.click(*_canvas_centre(page))
    # viser's own notification (Mantine's), from the service's refusal: it names the role.
    note = page.locator(".mantine-Notification-root", has_text="Waypoint not added").first
    note.wait_for()
    assert "engineer" in note.inner_text()
    page.wait_for_timeout(400)  # Mantine slides it in
    shot(page, "scene-refused")
    assert _waypoints(server, tokens, path_id) == before
    _open_panel(page)
    assert "View only" in page.inner_text("body")

    # Logged out elsewhere (another tab): the relay closes within its re-check (10 s) with
    # "session ended"; viser's client would then retry every second while it has the focus,
    # each attempt refused at the handshake (a console error). The page's guard stops it and
    # tells the embedding page.
    page.evaluate(
        """() => { window.sceneMessages = [];
        window.addEventListener("message", (e) => window.sceneMessages.push(e.data)); }"""
    )
    assert page.evaluate("document.hasFocus()")  # viser retries only with the focus
    home = page.request.get("/")
    token = re.search(r'name="csrf-token" content="([^"]+)"', home.text())
    assert token is not None
    r = page.request.post(f"{API}/auth/logout", headers={"X-CSRF-Token": token.group(1)})
    assert r.status == 204
    (scene_socket,) = [ws for ws in sockets if not ws.is_closed()]
    opened = len(sockets)
    deadline = time.monotonic() + 15
    while not scene_socket.is_closed():
        assert time.monotonic() < deadline, "the scene's connection outlived the session"
        page.wait_for_timeout(200)
    page.wait_for_function("window.polishcellSessionEnded === true", timeout=5_000)
    page.wait_for_timeout(2_500)  # viser retries at once, then every second
    assert [ws.url for ws in sockets[opened:]] == []  # no attempt since
    messages = page.evaluate("window.sceneMessages")
    assert {"source": "polishcell-scene", "type": "session-ended"} in messages
    assert console.unexpected() == []


def test_without_a_login_the_scene_sends_the_browser_to_the_login(
    page: Any, server: Server, path_id: int
) -> None:
    url = f"/scene/path/{path_id}/"
    page.goto(url)
    page.wait_for_url(f"**/login?next={quote(url, safe='')}")
    page.fill("#username", "ada")
    page.fill("#password", PASSWORD)
    page.click("#login-submit")
    page.wait_for_url(lambda u: urlsplit(u).path == url)  # back to the scene, logged in
