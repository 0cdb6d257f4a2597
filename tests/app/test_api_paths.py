"""``/api/v1/paths``: CRUD, waypoints, CSV import/export, validation, roles and the audit log."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from scipy.spatial.transform import Rotation
from sqlalchemy import Engine, func, select

from app.api.deps import route_permissions
from app.db import session_scope
from app.formats.pose_csv import parse_ur_poses_csv
from app.main import API_PREFIX
from app.models import AuditLog, TaughtPath, Waypoint
from app.security import user_by_name
from core.poses import matrix_from_rotvec
from tests.app.api_helpers import locs as _locs
from tests.app.api_helpers import problem as _problem
from tests.app.conftest import PASSWORD

PATHS = f"{API_PREFIX}/paths"
TABLE1 = Path(__file__).resolve().parents[1] / "fixtures" / "paper-table1.csv"
CSV = {"content-type": "text/csv"}
READERS = ("operator", "engineer", "admin", "mes")
WRITERS = ("operator", "admin")


def _wp(x: float = 0.0, **kw: Any) -> dict[str, Any]:
    return {"x": x, "y": 1.0, "z": 2.0, "rx": 0.0, "ry": 0.0, "rz": 0.1, **kw}


def _at(version: int) -> dict[str, str]:
    """The If-Match header of a change based on ``version``."""
    return {"If-Match": f'"{version}"'}


def _create(client: TestClient, headers: dict[str, str], **body: Any) -> dict[str, Any]:
    r = client.post(PATHS, json={"name": "stroke", **body}, headers=headers)
    assert r.status_code == 201, r.text
    out: dict[str, Any] = r.json()
    return out


def _audit(db: Engine) -> list[AuditLog]:
    with session_scope(db) as s:
        return list(
            s.scalars(select(AuditLog).where(AuditLog.object_type == "path").order_by(AuditLog.id))
        )


def _snapshot(db: Engine) -> tuple[list[tuple[Any, ...]], list[tuple[Any, ...]], int]:
    """Every path and waypoint row and the audit row count: a refused request changes none."""
    with session_scope(db) as s:
        paths = [
            (p.id, p.name, p.version, p.workpiece_id)
            for p in s.scalars(select(TaughtPath).order_by(TaughtPath.id))
        ]
        wps = [
            (w.path_id, w.index, w.x, w.y, w.z, w.rx, w.ry, w.rz, w.source)
            for w in s.scalars(select(Waypoint).order_by(Waypoint.path_id, Waypoint.index))
        ]
        n = int(s.scalar(select(func.count()).select_from(AuditLog)) or 0)
    return paths, wps, n


# --- paths ------------------------------------------------------------------------------------


def test_crud(client: TestClient, h: dict[str, dict[str, str]]) -> None:
    r = client.post(
        PATHS, json={"name": "edge", "waypoints": [_wp(0), _wp(5)]}, headers=h["operator"]
    )
    assert r.status_code == 201, r.text
    created = r.json()
    pid = created["id"]
    assert r.headers["location"] == f"{PATHS}/{pid}"
    assert r.headers["etag"] == '"1"'
    assert created["version"] == 1
    assert [w["index"] for w in created["waypoints"]] == [0, 1]
    assert created["waypoints"][1]["x"] == 5.0
    assert created["waypoints"][0]["source"] == "typed"

    got = client.get(f"{PATHS}/{pid}", headers=h["mes"])
    assert got.status_code == 200
    assert got.json() == created

    r = client.patch(
        f"{PATHS}/{pid}", json={"name": "edge 2"}, headers={**h["admin"], "If-Match": '"1"'}
    )
    assert r.status_code == 200, r.text
    assert r.json()["name"] == "edge 2"
    assert r.json()["version"] == 2
    assert r.headers["etag"] == '"2"'
    r = client.patch(f"{PATHS}/{pid}", json={"name": "edge 3", "version": 2}, headers=h["operator"])
    assert r.status_code == 200
    assert r.json()["version"] == 3

    listed = client.get(PATHS, headers=h["engineer"]).json()
    assert listed["total"] == 1
    assert [p["name"] for p in listed["items"]] == ["edge 3"]
    assert "waypoints" not in listed["items"][0]

    assert client.delete(f"{PATHS}/{pid}", headers=h["operator"]).status_code == 204
    _problem(client.get(f"{PATHS}/{pid}", headers=h["operator"]), 404)
    assert client.get(PATHS, headers=h["operator"]).json()["total"] == 0


def test_pagination(client: TestClient, h: dict[str, dict[str, str]]) -> None:
    for i in range(5):
        _create(client, h["operator"], name=f"p{i}")
    page = client.get(PATHS, params={"limit": 2, "offset": 1}, headers=h["operator"]).json()
    assert page["total"] == 5
    assert (page["limit"], page["offset"]) == (2, 1)
    assert [p["name"] for p in page["items"]] == ["p1", "p2"]
    assert client.get(PATHS, params={"limit": 200}, headers=h["operator"]).status_code == 200
    tail = client.get(PATHS, params={"offset": 4}, headers=h["operator"]).json()
    assert [p["name"] for p in tail["items"]] == ["p4"]
    for params, field in (
        ({"limit": 0}, "limit"),
        ({"limit": 201}, "limit"),
        ({"limit": "ten"}, "limit"),
        ({"offset": -1}, "offset"),
    ):
        body = _problem(client.get(PATHS, params=params, headers=h["operator"]), 422)
        assert _locs(body) == {("query", field)}


def test_stale_version_is_a_409_and_changes_nothing(
    client: TestClient, db: Engine, h: dict[str, dict[str, str]]
) -> None:
    pid = _create(client, h["operator"])["id"]
    ok = client.patch(f"{PATHS}/{pid}", json={"name": "a", "version": 1}, headers=h["operator"])
    assert ok.status_code == 200
    before = _snapshot(db)
    body = _problem(
        client.patch(f"{PATHS}/{pid}", json={"name": "b", "version": 1}, headers=h["operator"]),
        409,
    )
    assert "version 2" in body["detail"]
    _problem(
        client.patch(
            f"{PATHS}/{pid}", json={"name": "b"}, headers={**h["operator"], "If-Match": "1"}
        ),
        409,
    )
    # Waypoint changes check If-Match when it is sent.
    _problem(
        client.post(
            f"{PATHS}/{pid}/waypoints", json=_wp(), headers={**h["operator"], "If-Match": "1"}
        ),
        409,
    )
    _problem(client.delete(f"{PATHS}/{pid}", headers={**h["operator"], "If-Match": "1"}), 409)
    # PATCH without a version at all is refused too.
    _problem(client.patch(f"{PATHS}/{pid}", json={"name": "b"}, headers=h["operator"]), 428)
    body = _problem(
        client.patch(
            f"{PATHS}/{pid}", json={"name": "b"}, headers={**h["operator"], "If-Match": "abc"}
        ),
        422,
    )
    assert "If-Match" in body["detail"]
    assert _snapshot(db) == before


def test_create_validates_every_field(
    client: TestClient, db: Engine, h: dict[str, dict[str, str]]
) -> None:
    before = _snapshot(db)
    cases: list[tuple[dict[str, Any], set[tuple[Any, ...]]]] = [
        ({}, {("body", "name")}),
        ({"name": ""}, {("body", "name")}),
        ({"name": "x" * 256}, {("body", "name")}),
        ({"name": "p", "workpiece_id": "3"}, {("body", "workpiece_id")}),
        ({"name": "p", "extra": 1}, {("body", "extra")}),
        (
            {"name": "p", "waypoints": [_wp(), _wp(y="2.0")]},
            {("body", "waypoints", 1, "y")},
        ),
        (
            {"name": "p", "waypoints": [{k: v for k, v in _wp().items() if k != "rz"}]},
            {("body", "waypoints", 0, "rz")},
        ),
        ({"name": "p", "waypoints": [_wp(source="laser")]}, {("body", "waypoints", 0, "source")}),
        ({"name": "p", "waypoints": [_wp(x=True)]}, {("body", "waypoints", 0, "x")}),
    ]
    for body, locs in cases:
        problem = _problem(client.post(PATHS, json=body, headers=h["operator"]), 422)
        assert _locs(problem) == locs, body
    body = _problem(
        client.post(PATHS, json={"name": "p", "workpiece_id": 99}, headers=h["operator"]), 422
    )
    assert _locs(body) == {("body", "workpiece_id")}
    assert _snapshot(db) == before


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_numbers_are_422_with_the_field_path(
    client: TestClient, db: Engine, h: dict[str, dict[str, str]], token: str
) -> None:
    pid = _create(client, h["operator"])["id"]
    before = _snapshot(db)
    raw = f'{{"x": 1, "y": {token}, "z": 0, "rx": 0, "ry": 0, "rz": 0}}'.encode()
    headers = {**h["operator"], "content-type": "application/json"}
    body = _problem(client.post(f"{PATHS}/{pid}/waypoints", content=raw, headers=headers), 422)
    assert _locs(body) == {("body", "y")}
    assert "body.y" in body["detail"]
    raw_path = f'{{"name": "p", "waypoints": [{raw.decode()}]}}'.encode()
    body = _problem(client.post(PATHS, content=raw_path, headers=headers), 422)
    assert _locs(body) == {("body", "waypoints", 0, "y")}
    assert _snapshot(db) == before


def test_unknown_ids_are_404_problems(client: TestClient, h: dict[str, dict[str, str]]) -> None:
    op = h["operator"]
    for method, url, kw in [
        ("GET", f"{PATHS}/999", {}),
        ("PATCH", f"{PATHS}/999", {"json": {"name": "x", "version": 1}}),
        ("DELETE", f"{PATHS}/999", {}),
        ("GET", f"{PATHS}/999/waypoints", {}),
        ("PUT", f"{PATHS}/999/waypoints", {"json": []}),
        ("POST", f"{PATHS}/999/waypoints", {"json": _wp()}),
        ("PUT", f"{PATHS}/999/waypoints/0", {"json": _wp()}),
        ("DELETE", f"{PATHS}/999/waypoints/0", {}),
        ("POST", f"{PATHS}/999/waypoints/reorder", {"json": {"order": []}}),
        ("GET", f"{PATHS}/999/waypoints.csv", {}),
        ("PUT", f"{PATHS}/999/waypoints.csv", {"content": b"x,y,z,rx,ry,rz\n", "headers": CSV}),
    ]:
        headers = {**op, **kw.pop("headers", {})}
        body = _problem(client.request(method, url, headers=headers, **kw), 404)
        assert "999" in body["detail"], (method, url)
    pid = _create(client, op, waypoints=[_wp()])["id"]
    for method in ("PUT", "DELETE"):
        kw = {"json": _wp()} if method == "PUT" else {}
        body = _problem(client.request(method, f"{PATHS}/{pid}/waypoints/1", headers=op, **kw), 404)
        assert "waypoint 1" in body["detail"]


# --- waypoints --------------------------------------------------------------------------------


def test_append_edit_delete_waypoints(client: TestClient, h: dict[str, dict[str, str]]) -> None:
    op = h["operator"]
    pid = _create(client, op)["id"]
    for x in (0.0, 10.0, 20.0):
        r = client.post(f"{PATHS}/{pid}/waypoints", json=_wp(x, source="clicked"), headers=op)
        assert r.status_code == 201, r.text
    assert r.json()["index"] == 2
    assert r.headers["etag"] == '"4"'
    r = client.put(f"{PATHS}/{pid}/waypoints/1", json=_wp(11.5, source="hand_guided"), headers=op)
    assert r.status_code == 200
    assert r.json() == {**_wp(11.5, source="hand_guided"), "index": 1, "rpy_rad": [0, 0, 0.1]}
    r = client.delete(f"{PATHS}/{pid}/waypoints/0", headers=op)
    assert r.status_code == 200
    assert [(w["index"], w["x"]) for w in r.json()] == [(0, 11.5), (1, 20.0)]
    path = client.get(f"{PATHS}/{pid}", headers=op).json()
    assert path["version"] == 6
    assert [(w["index"], w["x"], w["source"]) for w in path["waypoints"]] == [
        (0, 11.5, "hand_guided"),
        (1, 20.0, "clicked"),
    ]
    got = client.get(f"{PATHS}/{pid}/waypoints", headers=h["mes"])
    assert got.json() == path["waypoints"]


def test_replace_waypoints_as_json(
    client: TestClient, db: Engine, h: dict[str, dict[str, str]]
) -> None:
    op = h["operator"]
    pid = _create(client, op, waypoints=[_wp(1)])["id"]
    r = client.put(
        f"{PATHS}/{pid}/waypoints", json=[_wp(7), _wp(8), _wp(9)], headers={**op, **_at(1)}
    )
    assert r.status_code == 200, r.text
    assert r.headers["ETag"] == '"2"'
    assert [(w["index"], w["x"]) for w in r.json()] == [(0, 7), (1, 8), (2, 9)]
    op = {**op, **_at(2)}
    before = _snapshot(db)
    body = _problem(
        client.put(f"{PATHS}/{pid}/waypoints", json=[_wp(), _wp(z="deep")], headers=op), 422
    )
    assert _locs(body) == {("body", 1, "z")}
    body = _problem(
        client.put(
            f"{PATHS}/{pid}/waypoints", json=[_wp(float(i)) for i in range(10_001)], headers=op
        ),
        422,
    )
    assert ("body",) in _locs(body)
    assert _snapshot(db) == before


def test_reorder(client: TestClient, db: Engine, h: dict[str, dict[str, str]]) -> None:
    op = h["operator"]
    pid = _create(client, op, waypoints=[_wp(0), _wp(1), _wp(2), _wp(3)])["id"]
    r = client.post(f"{PATHS}/{pid}/waypoints/reorder", json={"order": [2, 0, 3, 1]}, headers=op)
    assert r.status_code == 200, r.text
    assert [(w["index"], w["x"]) for w in r.json()] == [(0, 2), (1, 0), (2, 3), (3, 1)]
    assert client.get(f"{PATHS}/{pid}", headers=op).json()["version"] == 2
    before = _snapshot(db)
    for order in ([0, 1, 2], [0, 0, 1, 2], [0, 1, 2, 4], [-1, 0, 1, 2], [0, 1, 2, 3, 4]):
        body = _problem(
            client.post(f"{PATHS}/{pid}/waypoints/reorder", json={"order": order}, headers=op),
            422,
        )
        assert _locs(body) == {("body", "order")}, order
        assert body["detail"].startswith("order:")
    for bad in ({"order": ["0", 1, 2, 3]}, {"order": "0123"}, {}):
        body = _problem(client.post(f"{PATHS}/{pid}/waypoints/reorder", json=bad, headers=op), 422)
        assert all(loc[:2] == ("body", "order") for loc in _locs(body)), bad
    assert _snapshot(db) == before


def _R(w: dict[str, Any]) -> np.ndarray:
    return np.asarray(matrix_from_rotvec([w["rx"], w["ry"], w["rz"]]))


def _tool_x(w: dict[str, Any]) -> np.ndarray:
    return _R(w)[:, 0]


def test_a_reorder_gives_clicked_points_the_spin_of_the_new_travel(
    client: TestClient, h: dict[str, dict[str, str]]
) -> None:
    """Issue 19: the spin of a clicked point followed the click order, so a reorder left
    jumps of over 150°. Now tool x is the travel in the new order; other sources keep theirs."""
    op = h["operator"]
    down = {"rx": math.pi, "ry": 0.0, "rz": 0.0}  # tool x = base x, tool z down
    pts = [
        {"x": 0.0, "y": 0.0, "z": 0.0, **down, "source": "clicked"},
        {"x": 100.0, "y": 0.0, "z": 0.0, **down, "source": "clicked"},
        {"x": 100.0, "y": 100.0, "z": 0.0, **down, "source": "typed"},
        {"x": 0.0, "y": 100.0, "z": 0.0, **down, "source": "clicked"},
    ]
    pid = _create(client, op, waypoints=pts)["id"]
    r = client.post(f"{PATHS}/{pid}/waypoints/reorder", json={"order": [3, 0, 1, 2]}, headers=op)
    assert r.status_code == 200, r.text
    out = r.json()
    # (0,100) first, leaving towards (0,0): −y; (0,0) arrives from (0,100): −y; (100,0)
    # arrives from (0,0): +x; the typed point keeps its base-x spin.
    for w, x_axis in zip(out, ([0, -1, 0], [0, -1, 0], [1, 0, 0], [1, 0, 0]), strict=True):
        np.testing.assert_allclose(_tool_x(w), x_axis, atol=1e-9)
        np.testing.assert_allclose(_R(w)[:, 2], [0, 0, -1], atol=1e-9)  # the axis is kept
    # Deleting the first: the new first (0,0) leaves towards (100,0): +x.
    r = client.delete(f"{PATHS}/{pid}/waypoints/0", headers=op)
    assert r.status_code == 200, r.text
    np.testing.assert_allclose(_tool_x(r.json()[0]), [1, 0, 0], atol=1e-9)


def test_a_clicked_first_point_takes_its_spin_when_the_second_comes(
    client: TestClient, h: dict[str, dict[str, str]]
) -> None:
    op = h["operator"]
    down = {"z": 0.0, "rx": math.pi, "ry": 0.0, "rz": 0.0, "source": "clicked"}
    pid = _create(client, op, waypoints=[{"x": 0.0, "y": 0.0, **down}])["id"]
    r = client.post(f"{PATHS}/{pid}/waypoints", json={"x": 0.0, "y": 50.0, **down}, headers=op)
    assert r.status_code == 201, r.text
    first = client.get(f"{PATHS}/{pid}", headers=op).json()["waypoints"][0]
    np.testing.assert_allclose(_tool_x(first), [0, 1, 0], atol=1e-9)


def test_waypoints_carry_roll_pitch_yaw(client: TestClient, h: dict[str, dict[str, str]]) -> None:
    """Beside the rotation vector, roll-pitch-yaw about the fixed base axes (as the pendant)."""
    op = h["operator"]
    # Tool down, turned 90° about base z: R = Rz(90°)·Ry(0)·Rx(180°).
    rv = Rotation.from_euler("xyz", [math.pi, 0.0, math.pi / 2]).as_rotvec()
    wp = {"x": 0.0, "y": 0.0, "z": 0.0, "rx": rv[0], "ry": rv[1], "rz": rv[2]}
    pid = _create(client, op, waypoints=[wp, _wp(1)])["id"]
    body = client.get(f"{PATHS}/{pid}", headers=op).json()
    roll, pitch, yaw = body["waypoints"][0]["rpy_rad"]
    assert abs(abs(roll) - math.pi) < 1e-9 and abs(pitch) < 1e-9
    assert abs(yaw - math.pi / 2) < 1e-9
    assert body["waypoints"][1]["rpy_rad"] == pytest.approx([0.0, 0.0, 0.1])
    listed = client.get(f"{PATHS}/{pid}/waypoints", headers=op).json()
    assert [w["rpy_rad"] for w in listed] == [w["rpy_rad"] for w in body["waypoints"]]


# --- CSV --------------------------------------------------------------------------------------


def test_table1_csv_round_trip(client: TestClient, h: dict[str, dict[str, str]]) -> None:
    op = h["operator"]
    pid = _create(client, op, waypoints=[_wp()])["id"]
    text = TABLE1.read_text()
    r = client.put(
        f"{PATHS}/{pid}/waypoints.csv", content=text.encode(), headers={**op, **CSV, **_at(1)}
    )
    assert r.status_code == 200, r.text
    assert len(r.json()) == 9
    assert {w["source"] for w in r.json()} == {"imported"}
    out = client.get(f"{PATHS}/{pid}/waypoints.csv", headers=h["mes"])
    assert out.status_code == 200
    assert out.headers["content-type"].startswith("text/csv")
    assert out.text.splitlines()[0] == "x,y,z,rx,ry,rz"
    np.testing.assert_array_equal(parse_ur_poses_csv(out.text), parse_ur_poses_csv(text))
    # The JSON view agrees with the file, and exporting what was imported is a fixed point.
    table = parse_ur_poses_csv(text)
    rows = client.get(f"{PATHS}/{pid}/waypoints", headers=op).json()
    assert [[w[c] for c in ("x", "y", "z", "rx", "ry", "rz")] for w in rows] == table.tolist()
    again = client.put(
        f"{PATHS}/{pid}/waypoints.csv", content=out.content, headers={**op, **CSV, **_at(2)}
    )
    assert again.json() == r.json()
    assert client.get(f"{PATHS}/{pid}/waypoints.csv", headers=op).text == out.text


@pytest.mark.parametrize(
    ("text", "detail"),
    [
        ("x,y,z,rx,ry,rz\n1,2,3,0,0,0\n4,abc,6,0,0,0\n", "row 3, column y: 'abc' is not a number"),
        ("x,y,z,rx,ry,rz\n1,2,3,0,0,nan\n", "row 2, column rz: 'nan' is not finite"),
        ("x,y,z,rx,ry,rz\n1,2,,0,0,0\n", "row 2, column z: missing value"),
        ("x,y,z,rx,ry\n1,2,3,0,0\n", "header: missing column rz"),
        ("", "header: the file is empty"),
        ("x,y,z,rx,ry,rz\n1,2,3,0,0,0\n1,2,3,1,1,1\n", "row 3: same position as row 2"),
    ],
)
def test_bad_csv_is_a_422_naming_the_row_and_column(
    client: TestClient, db: Engine, h: dict[str, dict[str, str]], text: str, detail: str
) -> None:
    op = h["operator"]
    pid = _create(client, op, waypoints=[_wp()])["id"]
    before = _snapshot(db)
    r = client.put(
        f"{PATHS}/{pid}/waypoints.csv", content=text.encode(), headers={**op, **CSV, **_at(1)}
    )
    body = _problem(r, 422)
    assert body["detail"].startswith(detail)
    assert _snapshot(db) == before


def test_csv_that_is_not_utf8_or_too_long_is_422(
    client: TestClient, db: Engine, h: dict[str, dict[str, str]]
) -> None:
    op = h["operator"]
    pid = _create(client, op)["id"]
    op = {**op, **_at(1)}
    before = _snapshot(db)
    url = f"{PATHS}/{pid}/waypoints.csv"
    body = _problem(
        client.put(url, content=b"x,y,z,rx,ry,rz\n\xff\xfe", headers={**op, **CSV}), 422
    )
    assert "UTF-8" in body["detail"]
    rows = "".join(f"{i},0,0,0,0,0\n" for i in range(10_001))
    body = _problem(
        client.put(url, content=f"x,y,z,rx,ry,rz\n{rows}".encode(), headers={**op, **CSV}), 422
    )
    assert "10001 rows" in body["detail"]
    assert "10000" in body["detail"]
    assert _snapshot(db) == before


# --- roles, authentication and the audit log ----------------------------------------------------


def test_roles(client: TestClient, db: Engine, h: dict[str, dict[str, str]]) -> None:
    pid = _create(client, h["admin"], waypoints=[_wp(0), _wp(1)])["id"]
    for role in READERS:
        assert client.get(f"{PATHS}/{pid}", headers=h[role]).status_code == 200, role
        assert client.get(PATHS, headers=h[role]).status_code == 200, role
        assert client.get(f"{PATHS}/{pid}/waypoints.csv", headers=h[role]).status_code == 200
    before = _snapshot(db)
    writes: list[tuple[str, str, dict[str, Any]]] = [
        ("POST", PATHS, {"json": {"name": "x"}}),
        ("PATCH", f"{PATHS}/{pid}", {"json": {"name": "x", "version": 1}}),
        ("DELETE", f"{PATHS}/{pid}", {}),
        ("POST", f"{PATHS}/{pid}/waypoints", {"json": _wp()}),
        ("PUT", f"{PATHS}/{pid}/waypoints", {"json": [_wp()]}),
        ("PUT", f"{PATHS}/{pid}/waypoints/0", {"json": _wp()}),
        ("DELETE", f"{PATHS}/{pid}/waypoints/0", {}),
        ("POST", f"{PATHS}/{pid}/waypoints/reorder", {"json": {"order": [1, 0]}}),
        ("PUT", f"{PATHS}/{pid}/waypoints.csv", {"content": TABLE1.read_bytes()}),
    ]
    for role in ("mes", "engineer"):
        for method, url, kw in writes:
            r = client.request(method, url, headers={**h[role], **CSV}, **kw)
            body = _problem(r, 403)
            assert role in body["detail"]
    for method, url, kw in writes:
        r = client.request(method, url, headers=CSV, **kw)
        _problem(r, 401)
        assert r.headers["www-authenticate"] == "Bearer"
    _problem(client.get(f"{PATHS}/{pid}"), 401)
    _problem(client.get(PATHS), 401)
    assert _snapshot(db) == before


def test_every_path_route_is_marked(client: TestClient) -> None:
    app = client.app
    assert isinstance(app, FastAPI)
    perms = {k: v for k, v in route_permissions(app).items() if f"{PATHS}" in k}
    assert len(perms) == 15  # 13 path and waypoint routes, 2 planning routes
    for route, marks in perms.items():
        method = route.split(" ")[0]
        expected = READERS if method == "GET" or route.endswith("/plan") else WRITERS
        assert marks == [expected], route


def test_every_change_is_audited(
    client: TestClient, db: Engine, h: dict[str, dict[str, str]]
) -> None:
    op = h["operator"]
    pid = _create(client, op, waypoints=[_wp(0)])["id"]
    client.patch(f"{PATHS}/{pid}", json={"name": "renamed", "version": 1}, headers=op)
    client.post(f"{PATHS}/{pid}/waypoints", json=_wp(1), headers=op)
    client.put(f"{PATHS}/{pid}/waypoints/1", json=_wp(2), headers=op)
    client.post(f"{PATHS}/{pid}/waypoints/reorder", json={"order": [1, 0]}, headers=op)
    client.delete(f"{PATHS}/{pid}/waypoints/0", headers=op)
    client.put(f"{PATHS}/{pid}/waypoints", json=[_wp(3), _wp(4)], headers={**op, **_at(6)})
    client.put(
        f"{PATHS}/{pid}/waypoints.csv",
        content=TABLE1.read_bytes(),
        headers={**op, **CSV, **_at(7)},
    )
    client.delete(f"{PATHS}/{pid}", headers=h["admin"])
    rows = _audit(db)
    assert [r.action for r in rows] == [
        "path.create",
        "path.update",
        "path.waypoint.append",
        "path.waypoint.update",
        "path.waypoints.reorder",
        "path.waypoint.delete",
        "path.waypoints.replace",
        "path.waypoints.import",
        "path.delete",
    ]
    assert {r.object_id for r in rows} == {str(pid)}
    with session_scope(db) as s:
        ada = user_by_name(s, "ada")
        root = user_by_name(s, "root")
        assert ada is not None and root is not None
        assert [r.actor_id for r in rows] == [ada.id] * 8 + [root.id]
    create, update, append, edit = rows[:4]
    assert create.before is None
    assert create.after == {"name": "stroke", "workpiece_id": None, "version": 1, "waypoints": 1}
    assert update.before is not None and update.after is not None
    assert (update.before["name"], update.after["name"]) == ("stroke", "renamed")
    assert (update.before["version"], update.after["version"]) == (1, 2)
    assert append.after is not None and append.after["index"] == 1
    assert edit.before is not None and edit.after is not None
    assert (edit.before["x"], edit.after["x"]) == (1.0, 2.0)
    imported = rows[7]
    assert imported.after is not None and imported.after["waypoints"] == 9
    assert rows[-1].after is None
    assert rows[-1].before is not None and rows[-1].before["name"] == "renamed"
    assert all(math.isfinite(r.at.timestamp()) for r in rows)


def test_a_cookie_session_needs_the_csrf_header_to_write(client: TestClient, db: Engine) -> None:
    r = client.post(f"{API_PREFIX}/auth/login", json={"username": "ada", "password": PASSWORD})
    csrf = r.json()["csrf_token"]
    before = _snapshot(db)
    _problem(client.post(PATHS, json={"name": "x"}), 403)
    assert _snapshot(db) == before
    assert client.post(PATHS, json={"name": "x"}, headers={"X-CSRF-Token": csrf}).status_code == 201
    assert client.get(PATHS).json()["total"] == 1


def test_get_path_body_is_exactly_path_public(
    client: TestClient, db: Engine, h: dict[str, dict[str, str]]
) -> None:
    """GET /paths/{id} is built from rows for speed; it must equal the schema's own dump."""
    from app.api.path_schemas import PathPublic

    created = _create(
        client,
        h["operator"],
        waypoints=[
            _wp(0.1 * i, rz=1 / 3, source="clicked" if i % 2 else "typed") for i in range(7)
        ],
    )
    r = client.get(f"{PATHS}/{created['id']}", headers=h["operator"])
    assert r.status_code == 200
    assert r.headers["etag"] == '"1"'
    with session_scope(db) as s:
        path = s.get(TaughtPath, created["id"])
        assert path is not None
        expected = PathPublic.model_validate(path).model_dump(mode="json")
    assert r.json() == expected
    assert [w["x"] for w in r.json()["waypoints"]] == [0.1 * i for i in range(7)]


@pytest.mark.parametrize("name", ["a\u0000b", "line\nbreak"])
def test_a_name_with_control_characters_is_a_422(
    client: TestClient, db: Engine, h: dict[str, dict[str, str]], name: str
) -> None:
    before = len(_audit(db))
    body = _problem(client.post(PATHS, json={"name": name}, headers=h["operator"]), 422)
    assert ("body", "name") in _locs(body)
    assert len(_audit(db)) == before
