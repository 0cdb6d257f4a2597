"""Mesh uploads in bounded memory: the face cap from the header, degenerate meshes refused, the
summary equal to trimesh's, the peak a small multiple of the file."""

from __future__ import annotations

import tracemalloc
from typing import Any

import numpy as np
import pytest
import trimesh
from fastapi.testclient import TestClient
from sqlalchemy import Engine

from app.config.settings import Settings
from app.services import workpieces as svc
from app.services.mesh_facts import declared_faces
from app.services.workpieces import check_mesh
from tests.app.api_helpers import locs as _locs
from tests.app.api_helpers import problem as _problem
from tests.app.test_api_workpieces import _box, _bytes, _ico, _snapshot, _upload


def grid_ply(n: int, *, endian: str = "<", vertex_type: str = "f4", normals: bool = False) -> bytes:
    """A wavy n × n vertex grid, 2 (n-1)² triangles, as a binary PLY built with numpy."""
    x, y = np.meshgrid(np.linspace(0, 200, n), np.linspace(0, 100, n))
    z = 5 * np.sin(x / 20) * np.cos(y / 15)
    fields = [("x", vertex_type), ("y", vertex_type), ("z", vertex_type)]
    if normals:
        fields += [("nx", "f4"), ("ny", "f4"), ("nz", "f4")]
    v = np.zeros(n * n, dtype=np.dtype([(k, endian + t) for k, t in fields]))
    v["x"], v["y"], v["z"] = x.ravel(), y.ravel(), z.ravel()
    i = np.arange(n * n, dtype=np.int32).reshape(n, n)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel()
    tris = np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])
    face = np.empty(len(tris), dtype=[("n", "u1"), ("v", endian + "i4", (3,))])
    face["n"] = 3
    face["v"] = tris
    names = {"f4": "float", "f8": "double"}
    props = "".join(f"property {names[t]} {k}\n" for k, t in fields)
    order = "little" if endian == "<" else "big"
    header = (
        f"ply\nformat binary_{order}_endian 1.0\ncomment polishcell test grid\n"
        f"element vertex {len(v)}\n{props}"
        f"element face {len(tris)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    return header.encode() + v.tobytes() + face.tobytes()


def grid_stl(n: int) -> bytes:
    """The same grid as a binary STL: three vertices of its own per face."""
    from app.services.mesh_facts import read_binary_triangles

    arrays = read_binary_triangles(grid_ply(n), "ply")
    assert arrays is not None
    corners = np.asarray(arrays[0], dtype="<f4")[np.asarray(arrays[1])]
    rows = np.zeros(len(corners), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rows["v"] = corners
    return b"\0" * 80 + len(corners).to_bytes(4, "little") + rows.tobytes()


def _trimesh_facts(data: bytes, fmt: str) -> tuple[int, int, bool, list[list[float]], float]:
    mesh = trimesh.load_mesh(trimesh.util.wrap_as_stream(data), file_type=fmt, process=True)
    return (
        len(mesh.vertices),
        len(mesh.faces),
        bool(mesh.is_watertight),
        np.asarray(mesh.bounds).tolist(),
        float(mesh.area),
    )


def _open_box() -> trimesh.Trimesh:
    box = _box()
    return trimesh.Trimesh(box.vertices, box.faces[2:], process=False)


CASES: list[tuple[str, str, Any]] = [
    ("binary stl, closed", "stl", lambda: _bytes(_box(), "stl")),
    ("ascii stl, closed", "stl", lambda: _bytes(_box(), "stl_ascii")),
    ("obj, closed", "obj", lambda: _bytes(_ico(), "obj")),
    ("binary ply, closed", "ply", lambda: _bytes(_ico(), "ply")),
    ("ascii ply, closed", "ply", lambda: _bytes(_ico(), "ply", encoding="ascii")),
    ("binary stl, open", "stl", lambda: _bytes(_open_box(), "stl")),
    ("binary ply grid", "ply", lambda: grid_ply(30)),
    ("binary stl grid", "stl", lambda: grid_stl(30)),
    ("big-endian ply, double", "ply", lambda: grid_ply(20, endian=">", vertex_type="f8")),
    ("ply with normals", "ply", lambda: grid_ply(20, normals=True)),
]


@pytest.mark.parametrize(("name", "fmt", "make"), CASES, ids=[c[0] for c in CASES])
def test_the_summary_is_trimeshs(name: str, fmt: str, make: Any) -> None:
    """What an upload stores, computed without trimesh's tables, is what trimesh computes."""
    data = make()
    n_vertices, n_faces, watertight, bounds, area = _trimesh_facts(data, fmt)
    facts = check_mesh(data, fmt)
    assert (facts.n_vertices, facts.n_faces, facts.watertight) == (
        n_vertices,
        n_faces,
        watertight,
    )
    np.testing.assert_allclose(facts.bounds, bounds, rtol=0, atol=1e-6)
    assert facts.area == pytest.approx(area, rel=1e-9)


def test_an_edge_in_three_faces_is_not_watertight() -> None:
    box = _box()
    fin = trimesh.Trimesh(
        np.vstack([box.vertices, [[0.0, 0.0, 50.0]]]),
        np.vstack([box.faces, [[int(box.edges_unique[0][0]), int(box.edges_unique[0][1]), 8]]]),
        process=False,
    )
    data = _bytes(fin, "ply")
    assert _trimesh_facts(data, "ply")[2] is False
    assert check_mesh(data, "ply").watertight is False
    assert check_mesh(_bytes(box, "ply"), "ply").watertight is True


def test_the_peak_memory_of_an_upload_is_a_small_multiple_of_the_file() -> None:
    """~200,000 faces, 3.8 MB: trimesh's load, process and is_watertight peaked at ~25× the
    file (traced); the service's own reading stays under 3×."""
    data = grid_ply(317)
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        facts = check_mesh(data, "ply")
        _now, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert facts.n_faces == 2 * 316**2
    assert peak < 3 * len(data), f"peak {peak / len(data):.1f}× the file"


def test_the_peak_memory_of_a_binary_stl_upload_is_under_4x_the_file() -> None:
    """An STL repeats every vertex in every face (merging makes the most work): 200,000
    faces, 10 MB; trimesh's load, process and is_watertight peaked at ~11× (traced)."""
    data = grid_stl(317)
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        facts = check_mesh(data, "stl")
        _now, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert facts.n_faces == 2 * 316**2
    assert facts.n_vertices == 317**2
    assert peak < 4 * len(data), f"peak {peak / len(data):.1f}× the file"


# --- refusals through the API -----------------------------------------------------------------


def _point_mesh(kind: str) -> trimesh.Trimesh:
    if kind == "one point":
        vertices = np.full((4, 3), 7.5)
    elif kind == "collinear":
        vertices = np.column_stack([np.arange(4.0), 2 * np.arange(4.0), np.zeros(4)])
    else:  # four corners of a square, every face on one of its edges
        vertices = np.array([[0.0, 0, 0], [10, 0, 0], [10, 10, 0], [0, 10, 0]])
        return trimesh.Trimesh(vertices, [[0, 1, 1], [1, 2, 2], [2, 3, 3]], process=False)
    return trimesh.Trimesh(vertices, [[0, 1, 2], [1, 2, 3], [0, 2, 3]], process=False)


@pytest.mark.parametrize("kind", ["one point", "collinear", "zero-area faces"])
@pytest.mark.parametrize("file_type", ["stl", "stl_ascii", "ply", "obj"])
def test_a_mesh_with_no_surface_is_a_422_and_stores_nothing(
    client: TestClient,
    db: Engine,
    settings: Settings,
    h: dict[str, dict[str, str]],
    kind: str,
    file_type: str,
) -> None:
    data = _bytes(_point_mesh(kind), file_type)
    ext = "stl" if file_type.startswith("stl") else file_type
    before = _snapshot(db, settings)
    body = _problem(_upload(client, h["operator"], f"flat.{ext}", data), 422)
    assert _locs(body) == {("body", "file")}
    assert "not a surface" in body["detail"]
    if kind == "one point":
        assert "all its vertices are one point (7.5, 7.5, 7.5)" in body["detail"]
    else:
        assert "no area" in body["detail"]
    assert _snapshot(db, settings) == before


def test_the_face_cap_is_checked_from_the_header_before_the_file_is_read(
    client: TestClient, db: Engine, settings: Settings, h: dict[str, dict[str, str]]
) -> None:
    """A PLY that announces 2,000,001 faces is refused by the announcement: its body (one
    vertex, no faces at all) is never parsed, and the cap is the setting."""
    header = (
        b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\n"
        b"property float y\nproperty float z\nelement face 2000001\n"
        b"property list uchar int vertex_indices\nend_header\n"
    )
    data = header + np.zeros(3, "<f4").tobytes()
    assert declared_faces(data, "ply") == 2_000_001
    before = _snapshot(db, settings)
    body = _problem(_upload(client, h["operator"], "huge.ply", data), 422)
    assert _locs(body) == {("body", "file")}
    assert "2,000,001 faces, more than the limit of 2,000,000" in body["detail"]
    assert "header" in body["detail"]
    # The cap is POLISHCELL_MAX_MESH_FACES: lowered, an ordinary grid is over it too.
    settings.max_mesh_faces = 1000
    body = _problem(_upload(client, h["operator"], "grid.ply", grid_ply(30)), 422)
    assert "1,682 faces, more than the limit of 1,000" in body["detail"]
    settings.max_mesh_faces = 2000
    r = _upload(client, h["operator"], "grid.ply", grid_ply(30))
    assert r.status_code == 201, r.text
    assert r.json()["n_faces"] == 1682
    assert _snapshot(db, settings)[2] != before[2]


@pytest.mark.parametrize(
    ("fmt", "make", "count"),
    [
        ("stl", lambda: _bytes(_box(), "stl"), 12),
        ("stl", lambda: _bytes(_box(), "stl_ascii"), 12),
        ("obj", lambda: _bytes(_ico(), "obj"), 80),
        ("ply", lambda: _bytes(_ico(), "ply", encoding="ascii"), 80),
    ],
)
def test_every_format_declares_its_faces(fmt: str, make: Any, count: int) -> None:
    assert declared_faces(make(), fmt) == count


def test_a_truncated_binary_ply_is_a_422_naming_what_is_missing() -> None:
    data = grid_ply(10)
    with pytest.raises(svc.InvalidInputError) as info:
        check_mesh(data[:-100], "ply")
    assert "not a readable PLY mesh: the file ends after" in str(info.value)


@pytest.mark.parametrize(("name", "fmt", "make"), CASES, ids=[c[0] for c in CASES])
def test_a_stored_mesh_loads_as_trimesh_loads_it(name: str, fmt: str, make: Any) -> None:
    """The scene's and the simulated surface's mesh (parse_mesh): the same vertices and faces
    as trimesh's loader gives, built from the arrays for the binary formats."""
    data = make()
    ours = svc.parse_mesh(data, fmt)
    theirs = trimesh.load_mesh(trimesh.util.wrap_as_stream(data), file_type=fmt, process=True)
    np.testing.assert_array_equal(ours.vertices, theirs.vertices)
    np.testing.assert_array_equal(ours.faces, theirs.faces)
    assert "_ply_raw" not in ours.metadata


def test_a_loaded_binary_ply_keeps_no_copy_of_the_file() -> None:
    """~200,000 faces: trimesh's loader kept ~9× the file (its raw elements); built from the
    arrays, the mesh holds its vertices and faces, under 2.5× the file."""
    data = grid_ply(317)
    tracemalloc.start()
    try:
        mesh = svc.parse_mesh(data, "ply")
        kept, _peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert len(mesh.faces) == 2 * 316**2
    assert kept < 2.5 * len(data), f"kept {kept / len(data):.1f}× the file"
