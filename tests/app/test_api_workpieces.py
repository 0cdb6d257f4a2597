"""``/api/v1/workpieces``: uploads good and bad, the stored file, pose and rename, roles, audit."""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import trimesh
from fastapi import FastAPI
from fastapi.testclient import TestClient
from httpx2 import Response
from sqlalchemy import Engine, func, select

from app.api.deps import route_permissions
from app.config.settings import Settings
from app.db import session_scope
from app.main import API_PREFIX, create_app
from app.models import AuditLog, Workpiece
from app.security import user_by_name
from app.services import workpieces as svc
from app.services.common import InvalidInputError, NotFoundError, TooLargeError
from tests.app.api_helpers import locs as _locs
from tests.app.api_helpers import problem as _problem

WORKPIECES = f"{API_PREFIX}/workpieces"
READERS = ("operator", "engineer", "admin", "mes")
WRITERS = ("operator", "engineer", "admin")
POSE = {"x": 650.0, "y": -120.5, "z": 15.25, "rx": 0.0, "ry": 0.1, "rz": 1.5708}


def _box(extents: tuple[float, float, float] = (40.0, 20.0, 10.0)) -> trimesh.Trimesh:
    return trimesh.creation.box(extents=extents)


def _ico() -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=1, radius=25.0)


def _bytes(mesh: trimesh.Trimesh, file_type: str, **kw: Any) -> bytes:
    out = mesh.export(file_type=file_type, **kw)
    return out.encode() if isinstance(out, str) else bytes(out)


def _upload(
    client: TestClient, headers: dict[str, str], filename: str, data: bytes, **form: str
) -> Response:
    return client.post(WORKPIECES, files={"file": (filename, data)}, data=form, headers=headers)


def _created(
    client: TestClient, headers: dict[str, str], filename: str = "part.stl", **form: str
) -> dict[str, Any]:
    r = _upload(client, headers, filename, _bytes(_box(), "stl"), **form)
    assert r.status_code == 201, r.text
    out: dict[str, Any] = r.json()
    return out


def _meshes(settings: Settings) -> list[str]:
    folder = settings.data_dir / "meshes"
    return sorted(p.name for p in folder.iterdir()) if folder.exists() else []


def _snapshot(db: Engine, settings: Settings) -> tuple[list[tuple[Any, ...]], int, list[str]]:
    """Every workpiece row, the audit row count and the stored files: a refusal changes none."""
    with session_scope(db) as s:
        rows = [
            (
                w.id,
                w.name,
                w.version,
                w.pose_x_mm,
                w.pose_y_mm,
                w.pose_z_mm,
                w.pose_rx_rad,
                w.pose_ry_rad,
                w.pose_rz_rad,
            )
            for w in s.scalars(select(Workpiece).order_by(Workpiece.id))
        ]
        n = int(s.scalar(select(func.count()).select_from(AuditLog)) or 0)
    return rows, n, _meshes(settings)


def _audit(db: Engine) -> list[AuditLog]:
    with session_scope(db) as s:
        return list(
            s.scalars(
                select(AuditLog).where(AuditLog.object_type == "workpiece").order_by(AuditLog.id)
            )
        )


# --- uploads ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("filename", "make", "media_type", "vertices", "faces"),
    [
        ("panel.stl", lambda: _bytes(_box(), "stl"), "model/stl", 8, 12),
        ("Panel ASCII.STL", lambda: _bytes(_box(), "stl_ascii"), "model/stl", 8, 12),
        ("sphere.obj", lambda: _bytes(_ico(), "obj"), "model/obj", 42, 80),
        ("sphere.ply", lambda: _bytes(_ico(), "ply"), "application/ply", 42, 80),
        ("sphere.Ply", lambda: _bytes(_ico(), "ply", encoding="ascii"), "application/ply", 42, 80),
    ],
)
def test_upload_each_format_and_download_it_byte_identical(
    client: TestClient,
    settings: Settings,
    h: dict[str, dict[str, str]],
    filename: str,
    make: Callable[[], bytes],
    media_type: str,
    vertices: int,
    faces: int,
) -> None:
    data = make()
    r = _upload(client, h["operator"], filename, data)
    assert r.status_code == 201, r.text
    wp = r.json()
    sha = hashlib.sha256(data).hexdigest()
    fmt = filename.rsplit(".", 1)[1].lower()
    assert r.headers["location"] == f"{WORKPIECES}/{wp['id']}"
    assert r.headers["etag"] == '"1"'
    assert wp["name"] == filename.rsplit(".", 1)[0]
    assert wp["original_filename"] == filename
    assert (wp["format"], wp["units"], wp["version"]) == (fmt, "mm", 1)
    assert (wp["n_vertices"], wp["n_faces"], wp["watertight"]) == (vertices, faces, True)
    assert (wp["size_bytes"], wp["mesh_sha256"]) == (len(data), sha)
    assert wp["pose"] == dict.fromkeys(POSE, 0.0)
    source = _box() if faces == 12 else _ico()
    np.testing.assert_allclose(wp["bounds_mm"], source.bounds, atol=1e-6)
    assert (settings.data_dir / "meshes" / f"{sha}.{fmt}").read_bytes() == data

    got = client.get(f"{WORKPIECES}/{wp['id']}", headers=h["mes"])
    assert got.status_code == 200
    assert got.json() == wp
    assert got.headers["etag"] == '"1"'

    mesh = client.get(f"{WORKPIECES}/{wp['id']}/mesh", headers=h["mes"])
    assert mesh.status_code == 200
    assert mesh.content == data
    assert mesh.headers["content-type"] == media_type
    assert mesh.headers["etag"] == f'"{sha}"'
    assert mesh.headers["content-disposition"] == f'attachment; filename="{filename}"'


def test_units_scale_the_bounds_to_mm_and_load_mesh_m_to_metres(
    client: TestClient, db: Engine, settings: Settings, h: dict[str, dict[str, str]]
) -> None:
    data = _bytes(_box((0.4, 0.2, 0.1)), "stl")
    in_m = _upload(client, h["operator"], "small.stl", data, units="m").json()
    in_mm = _upload(client, h["operator"], "small.stl", data, units="mm").json()
    assert (in_m["units"], in_mm["units"]) == ("m", "mm")
    np.testing.assert_allclose(in_m["bounds_mm"], [[-200.0, -100.0, -50.0], [200.0, 100.0, 50.0]])
    np.testing.assert_allclose(in_mm["bounds_mm"], [[-0.2, -0.1, -0.05], [0.2, 0.1, 0.05]])
    with session_scope(db) as s:
        mes = user_by_name(s, "line")
        assert mes is not None
        metres = svc.load_mesh_m(s, mes, in_m["id"], settings.data_dir)
        from_mm = svc.load_mesh_m(s, mes, in_mm["id"], settings.data_dir)
        assert isinstance(metres, trimesh.Trimesh)
        np.testing.assert_allclose(metres.bounds, [[-0.2, -0.1, -0.05], [0.2, 0.1, 0.05]])
        np.testing.assert_allclose(from_mm.bounds, [[-2e-4, -1e-4, -5e-5], [2e-4, 1e-4, 5e-5]])
        assert len(metres.faces) == 12
        assert svc.mesh_path(s, mes, in_m["id"], settings.data_dir).read_bytes() == data


def test_an_open_mesh_is_not_watertight(client: TestClient, h: dict[str, dict[str, str]]) -> None:
    box = _box()
    open_box = trimesh.Trimesh(box.vertices, box.faces[:-1])
    r = _upload(client, h["operator"], "open.stl", _bytes(open_box, "stl"))
    assert r.status_code == 201, r.text
    assert (r.json()["watertight"], r.json()["n_faces"]) == (False, 11)


def test_the_same_bytes_twice_are_two_workpieces_and_one_file(
    client: TestClient, settings: Settings, h: dict[str, dict[str, str]]
) -> None:
    data = _bytes(_box(), "stl")
    first = _upload(client, h["operator"], "a.stl", data).json()
    second = _upload(client, h["engineer"], "b.stl", data, name="second pose").json()
    assert first["id"] != second["id"]
    assert first["mesh_sha256"] == second["mesh_sha256"]
    assert (first["name"], second["name"]) == ("a", "second pose")
    assert _meshes(settings) == [f"{first['mesh_sha256']}.stl"]
    assert client.get(WORKPIECES, headers=h["mes"]).json()["total"] == 2
    for wp in (first, second):
        got = client.get(f"{WORKPIECES}/{wp['id']}/mesh", headers=h["mes"])
        assert got.content == data
        assert got.headers["content-disposition"] == (
            f'attachment; filename="{wp["original_filename"]}"'
        )


def test_a_client_path_in_the_file_name_is_dropped(
    client: TestClient, h: dict[str, dict[str, str]]
) -> None:
    wp = _created(client, h["operator"], filename="C:\\parts\\door panel.stl")
    assert (wp["original_filename"], wp["name"]) == ("door panel.stl", "door panel")


def test_a_non_ascii_file_name_downloads_with_an_ascii_fallback(
    client: TestClient, h: dict[str, dict[str, str]]
) -> None:
    wp = _created(client, h["operator"], filename="träger.stl")
    r = client.get(f"{WORKPIECES}/{wp['id']}/mesh", headers=h["operator"])
    assert r.headers["content-disposition"] == (
        "attachment; filename=\"tr_ger.stl\"; filename*=UTF-8''tr%C3%A4ger.stl"
    )


_RNG = np.random.default_rng(7)
_NOISE = _RNG.bytes(1000)
BAD_FILES = [
    ("noise.stl", _NOISE, "not a readable STL mesh"),
    ("noise.obj", _NOISE, "not a readable OBJ mesh: not UTF-8"),
    ("noise.ply", _NOISE, "not a readable PLY mesh"),
    ("notes.obj", b"these are my notes\nnothing to see here\n", "not a readable OBJ mesh"),
    ("notes.stl", b"solid nothing\nendsolid nothing\n", "no faces"),
    ("empty.stl", b"", "the file is empty"),
    ("part.step", _bytes(_box(), "stl"), "must end in .stl, .obj, .ply"),
    ("part", _bytes(_box(), "stl"), "must end in .stl, .obj, .ply"),
    ("part.stl.zip", _bytes(_box(), "stl"), "must end in .stl, .obj, .ply"),
    ("nan.obj", b"v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n", "vertices are not finite"),
    ("inf.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 inf 0\nf 1 2 4\n", "vertices are not finite"),
    ("cloud.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no faces"),
    ("dangling.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n", "not a readable OBJ mesh"),
    ("x" * 252 + ".stl", _bytes(_box(), "stl"), "at most 255 characters"),
]


@pytest.mark.parametrize(
    ("filename", "data", "detail"), BAD_FILES, ids=[f[0][:20] for f in BAD_FILES]
)
def test_a_bad_file_is_a_422_naming_file_and_stores_nothing(
    client: TestClient,
    db: Engine,
    settings: Settings,
    h: dict[str, dict[str, str]],
    filename: str,
    data: bytes,
    detail: str,
) -> None:
    before = _snapshot(db, settings)
    body = _problem(_upload(client, h["operator"], filename, data), 422)
    assert _locs(body) == {("body", "file")}
    assert body["detail"].startswith("file: ")
    assert detail in body["detail"]
    assert _snapshot(db, settings) == before
    assert _meshes(settings) == []


@pytest.mark.parametrize(
    ("form", "loc"),
    [
        ({"units": "cm"}, ("body", "units")),
        ({"name": "x" * 256}, ("body", "name")),
        ({"name": "   "}, ("body", "name")),
        ({"name": "tab\there"}, ("body", "name")),
        ({"colour": "red"}, ("body", "colour")),
    ],
)
def test_a_bad_form_field_is_a_422_naming_it(
    client: TestClient,
    db: Engine,
    settings: Settings,
    h: dict[str, dict[str, str]],
    form: dict[str, str],
    loc: tuple[str, ...],
) -> None:
    before = _snapshot(db, settings)
    body = _problem(_upload(client, h["operator"], "part.stl", _bytes(_box(), "stl"), **form), 422)
    assert _locs(body) == {loc}
    assert _snapshot(db, settings) == before


def test_an_upload_without_a_file_or_with_a_broken_body_is_a_422(
    client: TestClient, db: Engine, settings: Settings, h: dict[str, dict[str, str]]
) -> None:
    before = _snapshot(db, settings)
    body = _problem(client.post(WORKPIECES, data={"name": "x"}, headers=h["operator"]), 422)
    assert _locs(body) == {("body", "file")}
    # A plain field named file is not a file.
    body = _problem(client.post(WORKPIECES, data={"file": "x.stl"}, headers=h["operator"]), 422)
    assert _locs(body) == {("body", "file")}
    broken = {**h["operator"], "content-type": "multipart/form-data; boundary=abc"}
    body = _problem(client.post(WORKPIECES, content=b"not multipart at all", headers=broken), 422)
    assert _locs(body) == {("body",)}
    assert _snapshot(db, settings) == before


def test_more_faces_than_the_limit_is_a_422(
    client: TestClient,
    db: Engine,
    settings: Settings,
    h: dict[str, dict[str, str]],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    settings.max_mesh_faces = 11
    before = _snapshot(db, settings)
    body = _problem(_upload(client, h["operator"], "box.stl", _bytes(_box(), "stl")), 422)
    assert _locs(body) == {("body", "file")}
    assert "12 faces, more than the limit of 11" in body["detail"]
    assert _snapshot(db, settings) == before


def test_an_upload_over_the_limit_is_a_413_and_stores_nothing(
    settings: Settings, db: Engine, h: dict[str, dict[str, str]]
) -> None:
    small = Settings(
        data_dir=settings.data_dir,
        database_url=settings.database_url,
        max_upload_bytes=2000,
        worker=False,
    )
    big = _bytes(_ico(), "stl")  # 4084 bytes
    before = _snapshot(db, settings)
    with TestClient(create_app(small)) as c:
        body = _problem(_upload(c, h["operator"], "big.stl", big), 413)
        assert "2000 bytes" in body["detail"]

        def chunks() -> Any:
            # No Content-Length: the body is counted as it streams.
            yield b"--abc\r\nContent-Disposition: form-data; name=file; filename=big.stl\r\n\r\n"
            yield big
            yield b"\r\n--abc--\r\n"

        headers = {**h["operator"], "content-type": "multipart/form-data; boundary=abc"}
        _problem(c.post(WORKPIECES, content=chunks(), headers=headers), 413)
        assert _snapshot(db, settings) == before
        # Under the limit the same app accepts a mesh: the 413 was the size, nothing else.
        ok = _upload(c, h["operator"], "box.stl", _bytes(_box(), "stl"))
        assert ok.status_code == 201, ok.text


def test_the_service_refuses_a_file_over_the_limit_itself(db: Engine, settings: Settings) -> None:
    data = _bytes(_box(), "stl")
    before = _snapshot(db, settings)
    with pytest.raises(TooLargeError, match="100 bytes"), session_scope(db) as s:
        ada = user_by_name(s, "ada")
        assert ada is not None
        svc.create_workpiece(s, ada, data, "box.stl", data_dir=settings.data_dir, max_bytes=100)
    assert _snapshot(db, settings) == before
    with session_scope(db) as s:
        ada = user_by_name(s, "ada")
        assert ada is not None
        wp = svc.create_workpiece(
            s, ada, data, "box.stl", data_dir=settings.data_dir, max_bytes=len(data)
        )
        assert wp.size_bytes == len(data)


# --- pose and rename --------------------------------------------------------------------------


def test_set_the_pose_and_get_it_back(client: TestClient, h: dict[str, dict[str, str]]) -> None:
    wp = _created(client, h["operator"])
    url = f"{WORKPIECES}/{wp['id']}"
    r = client.put(f"{url}/pose", json=POSE, headers={**h["engineer"], "If-Match": '"1"'})
    assert r.status_code == 200, r.text
    assert (r.json()["pose"], r.json()["version"]) == (POSE, 2)
    assert r.headers["etag"] == '"2"'
    moved = {**POSE, "x": -1.5}
    r = client.put(f"{url}/pose", json={**moved, "version": 2}, headers=h["operator"])
    assert r.status_code == 200, r.text
    got = client.get(url, headers=h["mes"])
    assert (got.json()["pose"], got.json()["version"]) == (moved, 3)
    assert got.headers["etag"] == '"3"'
    # The mesh summary is untouched by a pose.
    assert {k: v for k, v in got.json().items() if k not in ("pose", "version", "updated_at")} == {
        k: v for k, v in wp.items() if k not in ("pose", "version", "updated_at")
    }


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity", '"1.0"', "true", "null"])
def test_a_pose_that_is_not_a_finite_number_is_a_422_naming_the_field(
    client: TestClient, db: Engine, settings: Settings, h: dict[str, dict[str, str]], token: str
) -> None:
    wp = _created(client, h["operator"])
    before = _snapshot(db, settings)
    raw = f'{{"x": 1, "y": {token}, "z": 0, "rx": 0, "ry": 0, "rz": 0, "version": 1}}'.encode()
    headers = {**h["operator"], "content-type": "application/json"}
    r = client.put(f"{WORKPIECES}/{wp['id']}/pose", content=raw, headers=headers)
    body = _problem(r, 422)
    assert _locs(body) == {("body", "y")}
    assert _snapshot(db, settings) == before


def test_a_pose_with_a_missing_or_extra_field_is_a_422(
    client: TestClient, db: Engine, settings: Settings, h: dict[str, dict[str, str]]
) -> None:
    wp = _created(client, h["operator"])
    url = f"{WORKPIECES}/{wp['id']}/pose"
    before = _snapshot(db, settings)
    missing = {k: v for k, v in POSE.items() if k != "rz"}
    body = _problem(client.put(url, json={**missing, "version": 1}, headers=h["operator"]), 422)
    assert _locs(body) == {("body", "rz")}
    extra = {**POSE, "version": 1, "frame": "tool"}
    body = _problem(client.put(url, json=extra, headers=h["operator"]), 422)
    assert _locs(body) == {("body", "frame")}
    assert _snapshot(db, settings) == before


def test_the_service_checks_a_pose_too(db: Engine, settings: Settings) -> None:
    data = _bytes(_box(), "stl")
    with session_scope(db) as s:
        ada = user_by_name(s, "ada")
        assert ada is not None
        wp = svc.create_workpiece(
            s, ada, data, "b.stl", data_dir=settings.data_dir, max_bytes=10**6
        )
        wid = wp.id
    before = _snapshot(db, settings)
    with pytest.raises(InvalidInputError) as info, session_scope(db) as s:
        ada = user_by_name(s, "ada")
        assert ada is not None
        svc.set_pose(s, ada, wid, svc.Pose(x=float("nan"), rz="1"), expected_version=1)  # type: ignore[arg-type]
    assert [loc for loc, _msg in info.value.errors] == [("x",), ("rz",)]
    assert _snapshot(db, settings) == before


def test_a_stale_or_missing_version_is_refused_and_changes_nothing(
    client: TestClient, db: Engine, settings: Settings, h: dict[str, dict[str, str]]
) -> None:
    op = h["operator"]
    wp = _created(client, op)
    url = f"{WORKPIECES}/{wp['id']}"
    assert client.put(f"{url}/pose", json={**POSE, "version": 1}, headers=op).status_code == 200
    before = _snapshot(db, settings)
    body = _problem(client.put(f"{url}/pose", json={**POSE, "version": 1}, headers=op), 409)
    assert "version 2" in body["detail"]
    _problem(client.put(f"{url}/pose", json=POSE, headers={**op, "If-Match": "1"}), 409)
    _problem(client.patch(url, json={"name": "n", "version": 1}, headers=op), 409)
    _problem(client.patch(url, json={"name": "n"}, headers={**op, "If-Match": 'W/"1"'}), 409)
    for method, target, payload in (("PUT", f"{url}/pose", POSE), ("PATCH", url, {"name": "n"})):
        body = _problem(client.request(method, target, json=payload, headers=op), 428)
        assert "If-Match" in body["detail"]
        body = _problem(
            client.request(method, target, json=payload, headers={**op, "If-Match": "abc"}), 422
        )
        assert _locs(body) == {("header", "If-Match")}
        body = _problem(
            client.request(
                method, target, json={**payload, "version": 2}, headers={**op, "If-Match": "3"}
            ),
            422,
        )
        assert _locs(body) == {("body", "version")}
    assert _snapshot(db, settings) == before


def test_rename(
    client: TestClient, db: Engine, settings: Settings, h: dict[str, dict[str, str]]
) -> None:
    wp = _created(client, h["operator"])
    url = f"{WORKPIECES}/{wp['id']}"
    r = client.patch(url, json={"name": "door, left"}, headers={**h["admin"], "If-Match": '"1"'})
    assert r.status_code == 200, r.text
    assert (r.json()["name"], r.json()["version"]) == ("door, left", 2)
    assert r.headers["etag"] == '"2"'
    assert client.get(url, headers=h["mes"]).json()["name"] == "door, left"
    before = _snapshot(db, settings)
    for name in ("", "x" * 256, "  ", "nul\x00here"):
        body = _problem(
            client.patch(url, json={"name": name, "version": 2}, headers=h["admin"]), 422
        )
        assert _locs(body) == {("body", "name")}, name
    assert _snapshot(db, settings) == before


# --- unknown ids, missing files ---------------------------------------------------------------


@pytest.mark.parametrize("wid", ["999", "0", "-1", "99999999999999999999"])
def test_unknown_ids_are_404_problems(
    client: TestClient, h: dict[str, dict[str, str]], wid: str
) -> None:
    _created(client, h["operator"])
    op = h["operator"]
    for method, url, kw in [
        ("GET", f"{WORKPIECES}/{wid}", {}),
        ("GET", f"{WORKPIECES}/{wid}/mesh", {}),
        ("PUT", f"{WORKPIECES}/{wid}/pose", {"json": {**POSE, "version": 1}}),
        ("PATCH", f"{WORKPIECES}/{wid}", {"json": {"name": "x", "version": 1}}),
    ]:
        body = _problem(client.request(method, url, headers=op, **kw), 404)
        assert f"no workpiece {wid}" in body["detail"], (method, url)


def test_a_mesh_file_missing_from_disk_is_a_404_not_a_500(
    client: TestClient, db: Engine, settings: Settings, h: dict[str, dict[str, str]]
) -> None:
    wp = _created(client, h["operator"])
    (settings.data_dir / "meshes" / f"{wp['mesh_sha256']}.stl").unlink()
    body = _problem(client.get(f"{WORKPIECES}/{wp['id']}/mesh", headers=h["operator"]), 404)
    assert "missing" in body["detail"]
    assert wp["mesh_sha256"] in body["detail"]
    assert client.get(f"{WORKPIECES}/{wp['id']}", headers=h["operator"]).status_code == 200
    with session_scope(db) as s:
        ada = user_by_name(s, "ada")
        assert ada is not None
        with pytest.raises(NotFoundError, match="missing"):
            svc.load_mesh_m(s, ada, wp["id"], settings.data_dir)


def test_a_damaged_stored_file_is_not_loaded(
    client: TestClient, db: Engine, settings: Settings, h: dict[str, dict[str, str]]
) -> None:
    wp = _created(client, h["operator"])
    stored = settings.data_dir / "meshes" / f"{wp['mesh_sha256']}.stl"
    stored.write_bytes(_bytes(_ico(), "stl"))
    with session_scope(db) as s:
        ada = user_by_name(s, "ada")
        assert ada is not None
        with pytest.raises(svc.StoredMeshError, match="does not match its hash"):
            svc.load_mesh_m(s, ada, wp["id"], settings.data_dir)


def test_an_upload_rewrites_a_truncated_stored_file(
    client: TestClient, settings: Settings, h: dict[str, dict[str, str]]
) -> None:
    data = _bytes(_box(), "stl")
    sha = hashlib.sha256(data).hexdigest()
    folder = settings.data_dir / "meshes"
    folder.mkdir(parents=True)
    (folder / f"{sha}.stl").write_bytes(data[:100])
    assert _upload(client, h["operator"], "box.stl", data).status_code == 201
    assert (folder / f"{sha}.stl").read_bytes() == data
    assert _meshes(settings) == [f"{sha}.stl"]


# --- lists ------------------------------------------------------------------------------------


def test_pagination(client: TestClient, h: dict[str, dict[str, str]]) -> None:
    for i in range(5):
        _created(client, h["operator"], filename=f"p{i}.stl")
    page = client.get(WORKPIECES, params={"limit": 2, "offset": 1}, headers=h["mes"]).json()
    assert (page["total"], page["limit"], page["offset"]) == (5, 2, 1)
    assert [w["name"] for w in page["items"]] == ["p1", "p2"]
    assert [w["name"] for w in client.get(WORKPIECES, headers=h["mes"]).json()["items"]] == [
        f"p{i}" for i in range(5)
    ]
    tail = client.get(WORKPIECES, params={"offset": 4}, headers=h["mes"]).json()
    assert [w["name"] for w in tail["items"]] == ["p4"]
    assert client.get(WORKPIECES, params={"limit": 200}, headers=h["mes"]).status_code == 200
    for params, field in (
        ({"limit": 0}, "limit"),
        ({"limit": 201}, "limit"),
        ({"limit": "ten"}, "limit"),
        ({"offset": -1}, "offset"),
    ):
        body = _problem(client.get(WORKPIECES, params=params, headers=h["mes"]), 422)
        assert _locs(body) == {("query", field)}


# --- roles, authentication and the audit log ----------------------------------------------------


def test_roles(
    client: TestClient, db: Engine, settings: Settings, h: dict[str, dict[str, str]]
) -> None:
    wp = _created(client, h["engineer"])
    url = f"{WORKPIECES}/{wp['id']}"
    for role in READERS:
        for target in (WORKPIECES, url, f"{url}/mesh"):
            assert client.get(target, headers=h[role]).status_code == 200, (role, target)
    before = _snapshot(db, settings)
    writes: list[tuple[str, str, dict[str, Any]]] = [
        ("POST", WORKPIECES, {"files": {"file": ("p.stl", _bytes(_box(), "stl"))}}),
        ("PUT", f"{url}/pose", {"json": {**POSE, "version": 1}}),
        ("PATCH", url, {"json": {"name": "x", "version": 1}}),
    ]
    for method, target, kw in writes:
        body = _problem(client.request(method, target, headers=h["mes"], **kw), 403)
        assert "mes" in body["detail"]
        r = client.request(method, target, **kw)
        _problem(r, 401)
        assert r.headers["www-authenticate"] == "Bearer"
    for target in (WORKPIECES, url, f"{url}/mesh"):
        _problem(client.get(target), 401)
    assert _snapshot(db, settings) == before
    for role in WRITERS:
        assert _upload(client, h[role], "p.stl", _bytes(_box(), "stl")).status_code == 201, role


def test_every_workpiece_route_is_marked(client: TestClient) -> None:
    app = client.app
    assert isinstance(app, FastAPI)
    perms = {k: v for k, v in route_permissions(app).items() if WORKPIECES in k}
    assert set(perms) == {
        f"POST {WORKPIECES}",
        f"GET {WORKPIECES}",
        f"GET {WORKPIECES}/{{workpiece_id}}",
        f"PATCH {WORKPIECES}/{{workpiece_id}}",
        f"PUT {WORKPIECES}/{{workpiece_id}}/pose",
        f"GET {WORKPIECES}/{{workpiece_id}}/mesh",
    }
    for route, marks in perms.items():
        assert marks == [READERS if route.startswith("GET ") else WRITERS], route


def test_every_change_is_audited_and_no_refusal_is(
    client: TestClient, db: Engine, h: dict[str, dict[str, str]]
) -> None:
    wp = _created(client, h["operator"], filename="panel.stl")
    url = f"{WORKPIECES}/{wp['id']}"
    assert client.put(f"{url}/pose", json={**POSE, "version": 1}, headers=h["engineer"]).is_success
    assert client.patch(url, json={"name": "renamed", "version": 2}, headers=h["admin"]).is_success
    # Refusals of every kind: none of them may leave an audit row.
    _upload(client, h["operator"], "bad.stl", b"\x00\x01")
    _upload(client, h["mes"], "p.stl", _bytes(_box(), "stl"))
    client.put(f"{url}/pose", json={**POSE, "version": 1}, headers=h["operator"])
    client.put(f"{url}/pose", json={**POSE, "x": "far", "version": 3}, headers=h["operator"])
    client.patch(url, json={"name": "", "version": 3}, headers=h["operator"])
    rows = _audit(db)
    assert [r.action for r in rows] == ["workpiece.create", "workpiece.pose", "workpiece.update"]
    assert {r.object_id for r in rows} == {str(wp["id"])}
    with session_scope(db) as s:
        ids = [user_by_name(s, name) for name in ("ada", "eng", "root")]
        assert [r.actor_id for r in rows] == [u.id for u in ids if u is not None]
    create, pose, rename = rows
    assert create.before is None
    assert create.after is not None
    assert create.after["name"] == "panel"
    assert create.after["mesh_sha256"] == wp["mesh_sha256"]
    assert (create.after["n_faces"], create.after["version"]) == (12, 1)
    assert pose.before == {"pose": dict.fromkeys(POSE, 0.0), "version": 1}
    assert pose.after == {"pose": POSE, "version": 2}
    assert rename.before == {"name": "panel", "version": 2}
    assert rename.after == {"name": "renamed", "version": 3}


# --- OpenAPI ------------------------------------------------------------------------------------


def test_openapi_documents_the_routes_with_examples(client: TestClient) -> None:
    spec = client.get("/openapi.json").json()
    routes = {p: ops for p, ops in spec["paths"].items() if p.startswith(WORKPIECES)}
    assert len([op for ops in routes.values() for op in ops]) == 6
    for ops in routes.values():
        for op in ops.values():
            assert op.get("description"), op["operationId"]
    upload = routes[WORKPIECES]["post"]["requestBody"]["content"]
    assert list(upload) == ["multipart/form-data"]
    mesh = routes[f"{WORKPIECES}/{{workpiece_id}}/mesh"]["get"]["responses"]["200"]["content"]
    assert {"model/stl", "model/obj", "application/ply"} <= set(mesh)
    schemas = spec["components"]["schemas"]
    for name in ("WorkpiecePublic", "WorkpiecePose", "WorkpiecePoseUpdate", "WorkpieceUpdate"):
        assert schemas[name].get("examples"), name
    assert schemas["WorkpieceCreate"]["properties"]["file"]["format"] == "binary"
