"""What an upload stores about its mesh, computed in memory a small multiple of the file.

trimesh is the service's mesh library (the 3D scene and the simulated surface load stored
meshes with it), but loading and processing a 38 MB binary PLY of 2 million faces through it
took ~500 MB at its peak and computing ``is_watertight`` another ~340 MB, because it keeps
the file's raw elements, int64 copies and cached edge tables. An upload needs far less: the
face count, the vertices merged as trimesh merges them, whether every edge is shared by two
faces, the bounds and the area. So the two binary formats that carry millions of faces in a
few tens of MB (binary PLY of triangles, binary STL) are read here as numpy views of the
uploaded bytes, and everything is computed on int32/int64 columns; any other file (text
formats, polygons, extra elements) is parsed by trimesh and summarised the same way.

Functions raise :class:`MeshError` with a sentence for the operator; the caller adds the field.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

#: trimesh merges vertices whose coordinates agree to 8 decimals (``tol.merge`` = 1e-8).
MERGE_DIGITS = 8
#: A mesh whose faces enclose less than this times its extent squared has no area: float32
#: corners on one line leave a cross product of ~1e-7 of it, any real part thousands of times
#: more than this.
MIN_AREA_OF_EXTENT2 = 1e-6
#: Faces per step where a step makes temporaries per face: ~6 MB of them at a time.
CHUNK_FACES = 65_536

_STL_HEADER_BYTES = 84
_STL_FACE_BYTES = 50
_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}
#: A PLY header is a few hundred bytes; past this it is not one.
_PLY_HEADER_MAX_BYTES = 64 * 1024


class MeshError(ValueError):
    """The file is not a mesh this service accepts; the message says why, in words.

    ``malformed``: the file is broken (the caller says "not a readable mesh"), not merely
    over a limit or holding values it refuses.
    """

    def __init__(self, message: str, *, malformed: bool = True) -> None:
        super().__init__(message)
        self.malformed = malformed


@dataclass(frozen=True)
class MeshFacts:
    """An uploaded mesh's summary, in the file's units.

    Attributes
    ----------
    n_vertices : distinct positions used by a face (merged to 8 decimals, as trimesh does)
    n_faces : triangles
    watertight : every edge is shared by exactly two faces
    bounds : array (2, 3), min and max corner of the vertices used by a face
    area : float, the faces' total area
    """

    n_vertices: int
    n_faces: int
    watertight: bool
    bounds: FloatArray
    area: float


# --- what the header says ---------------------------------------------------------------------


def is_binary_stl(data: bytes) -> bool:
    if len(data) < _STL_HEADER_BYTES:
        return False
    count = int.from_bytes(data[80:_STL_HEADER_BYTES], "little")
    return len(data) == _STL_HEADER_BYTES + count * _STL_FACE_BYTES


def declared_faces(data: bytes, fmt: str) -> int | None:
    """How many faces the file says it has, before anything is parsed (None: it does not say).

    A PLY's ``element face N`` and a binary STL's count are exact; an ASCII STL's ``facet``
    keywords and an OBJ's ``f`` lines are counted. A polygon is at least one triangle, so the
    number is never more than the triangles the file will make.
    """
    if fmt == "ply":
        header = _ply_header_text(data)
        found = None if header is None else re.search(r"^element\s+face\s+(\d+)", header, re.M)
        return None if found is None else int(found.group(1))
    if fmt == "stl":
        if is_binary_stl(data):
            return int.from_bytes(data[80:_STL_HEADER_BYTES], "little")
        return data.count(b"endfacet")
    if fmt == "obj":
        return data.count(b"\nf ") + data.count(b"\nf\t") + int(data.startswith(b"f "))
    return None


def _ply_header_text(data: bytes) -> str | None:
    end = data.find(b"end_header", 0, _PLY_HEADER_MAX_BYTES)
    if not data.startswith(b"ply") or end < 0:
        return None
    try:
        return data[:end].decode("ascii")
    except UnicodeDecodeError:
        return None


# --- lean readers of the binary formats --------------------------------------------------------


def read_binary_triangles(
    data: bytes, fmt: str
) -> tuple[npt.NDArray[np.floating], npt.NDArray[np.integer]] | None:
    """``(vertices (V, 3), faces (F, 3))`` as views of ``data`` for a binary STL or a binary
    PLY of triangles; None for any other file (trimesh reads those).

    Raises
    ------
    MeshError
        A binary PLY whose data is shorter than its header says.
    """
    if fmt == "stl" and is_binary_stl(data):
        count = int.from_bytes(data[80:_STL_HEADER_BYTES], "little")
        rows = np.frombuffer(
            data,
            dtype=np.dtype([("n", "<f4", 3), ("v", "<f4", (3, 3)), ("a", "<u2")]),
            count=count,
            offset=_STL_HEADER_BYTES,
        )
        vertices = rows["v"].reshape(-1, 3)
        return vertices, np.arange(3 * count, dtype=np.int32).reshape(-1, 3)
    if fmt == "ply":
        return _read_binary_ply(data)
    return None


def _read_binary_ply(
    data: bytes,
) -> tuple[npt.NDArray[np.floating], npt.NDArray[np.integer]] | None:
    header = _ply_header_text(data)
    if header is None:
        return None
    start = data.find(b"\n", data.find(b"end_header")) + 1
    lines = [line.split() for line in header.splitlines()]
    fmt_line = next((w for w in lines if w and w[0] == "format"), None)
    if fmt_line is None or len(fmt_line) < 2 or not fmt_line[1].startswith("binary_"):
        return None
    order = "<" if fmt_line[1] == "binary_little_endian" else ">"
    elements: list[tuple[str, int, list[list[str]]]] = []
    for words in lines:
        if words and words[0] == "element" and len(words) == 3 and words[2].isdigit():
            elements.append((words[1], int(words[2]), []))
        elif words and words[0] == "property" and elements:
            elements[-1][2].append(words[1:])
    if [e[0] for e in elements] != ["vertex", "face"]:
        return None
    (_, n_vertices, vprops), (_, n_faces, fprops) = elements
    if any(p[0] == "list" or p[0] not in _PLY_TYPES or len(p) != 2 for p in vprops):
        return None
    names = [p[1] for p in vprops]
    if not {"x", "y", "z"} <= set(names) or len(set(names)) != len(names):
        return None
    if len(fprops) != 1 or len(fprops[0]) != 4 or fprops[0][0] != "list":
        return None
    count_type, index_type = fprops[0][1], fprops[0][2]
    if count_type not in _PLY_TYPES or index_type not in _PLY_TYPES:
        return None
    if _PLY_TYPES[index_type][0] == "f":
        return None
    vdtype = np.dtype([(p[1], order + _PLY_TYPES[p[0]]) for p in vprops])
    fdtype = np.dtype(
        [("n", order + _PLY_TYPES[count_type]), ("v", order + _PLY_TYPES[index_type], 3)]
    )
    need = start + n_vertices * vdtype.itemsize + n_faces * fdtype.itemsize
    if len(data) < need:
        raise MeshError(
            f"the file ends after {len(data):,} bytes; its header announces {n_vertices:,} "
            f"vertices and {n_faces:,} faces ({need:,} bytes)"
        )
    vrows = np.frombuffer(data, dtype=vdtype, count=n_vertices, offset=start)
    frows = np.frombuffer(
        data, dtype=fdtype, count=n_faces, offset=start + n_vertices * vdtype.itemsize
    )
    if n_faces and not bool(np.all(frows["n"] == 3)):
        return None  # polygons: trimesh triangulates them
    if vdtype["x"] == vdtype["y"] == vdtype["z"] and names[:3] == ["x", "y", "z"]:
        # x, y, z side by side in each record: one (V, 3) view.
        vertices = np.ndarray(
            (n_vertices, 3),
            dtype=vdtype["x"],
            buffer=data,
            offset=start,
            strides=(vdtype.itemsize, vdtype["x"].itemsize),
        )
    else:
        vertices = np.column_stack([vrows["x"], vrows["y"], vrows["z"]])
    return vertices, frows["v"]


# --- the summary ------------------------------------------------------------------------------


def check_arrays(
    vertices: npt.NDArray[np.floating], faces: npt.NDArray[np.integer], max_faces: int
) -> None:
    """Faces present and within ``max_faces``, vertices finite, every index a vertex."""
    n_faces = int(faces.shape[0])
    if n_faces == 0:
        raise MeshError("it has no faces")
    if n_faces > max_faces:
        raise MeshError(f"{n_faces:,} faces, more than the limit of {max_faces:,}", malformed=False)
    finite = np.isfinite(vertices).all(axis=1)
    if not bool(finite.all()):
        bad = np.flatnonzero(~finite)
        raise MeshError(
            f"{bad.size} vertices are not finite (the first is vertex {bad[0]})", malformed=False
        )
    del finite
    if int(faces.min()) < 0 or int(faces.max()) >= vertices.shape[0]:
        raise MeshError("a face refers to a vertex that does not exist")


def mesh_facts(vertices: npt.NDArray[np.floating], faces: npt.NDArray[np.integer]) -> MeshFacts:
    """The summary of a checked mesh (:func:`check_arrays`): the numbers trimesh gives after
    ``process()`` (merge to 8 decimals), without building its tables."""
    n_all = vertices.shape[0]
    referenced = np.zeros(n_all, dtype=bool)
    for chunk in _chunks(faces):
        referenced[chunk] = True
    # Every vertex used (always so in an STL): no index array of them.
    used = None if bool(referenced.all()) else np.flatnonzero(referenced)
    n_used = n_all if used is None else used.size
    del referenced
    index_type = np.int32 if n_used < 2**31 else np.int64
    bounds = np.empty((2, 3))
    keys = []
    for c in range(3):
        col = np.asarray(vertices[:, c] if used is None else vertices[used, c], dtype=np.float64)
        bounds[0, c], bounds[1, c] = col.min(), col.max()
        keys.append(np.round(col * 10.0**MERGE_DIGITS).astype(np.int64))
        del col
    order = np.lexsort((keys[2], keys[1], keys[0]))
    # A merged vertex starts where the sorted keys change in any coordinate.
    new = np.zeros(n_used, dtype=bool)
    new[0] = True
    for key in keys:
        ranked = key[order]
        new[1:] |= ranked[1:] != ranked[:-1]
        del ranked
    del keys
    group = np.cumsum(new, dtype=index_type) - 1
    n_vertices = int(group[-1]) + 1
    merged_of = np.zeros(n_all, dtype=index_type)
    merged_of[order if used is None else used[order]] = group
    del group, order, new, used
    merged = np.empty(faces.shape, dtype=index_type)
    for start, chunk in zip(range(0, faces.shape[0], CHUNK_FACES), _chunks(faces), strict=True):
        merged[start : start + chunk.shape[0]] = merged_of[chunk]
    del merged_of
    watertight = _watertight(merged, n_vertices)
    del merged
    return MeshFacts(
        n_vertices=n_vertices,
        n_faces=int(faces.shape[0]),
        watertight=watertight,
        bounds=bounds,
        area=_area(vertices, faces),
    )


def _chunks(faces: npt.NDArray[np.integer]) -> Iterator[npt.NDArray[np.integer]]:
    """Blocks of :data:`CHUNK_FACES` faces: numpy turns an index array into intp (int64)
    before it indexes, and the faces of a binary file are int32 views, so whole they would
    be copied to twice their size at every use."""
    for start in range(0, faces.shape[0], CHUNK_FACES):
        yield faces[start : start + CHUNK_FACES]


def _watertight(faces: npt.NDArray[np.integer], n_vertices: int) -> bool:
    """Every undirected edge in exactly two faces (trimesh's ``is_watertight``)."""
    f = faces.shape[0]
    edges = np.empty(3 * f, dtype=np.int64)
    for k, (i, j) in enumerate(((0, 1), (1, 2), (2, 0))):
        for start in range(0, f, CHUNK_FACES):
            a = faces[start : start + CHUNK_FACES, i].astype(np.int64)
            b = faces[start : start + CHUNK_FACES, j].astype(np.int64)
            lo = k * f + start
            edges[lo : lo + a.shape[0]] = np.minimum(a, b) * n_vertices + np.maximum(a, b)
    edges.sort()
    if edges.size % 2:
        return False
    if not bool(np.all(edges[0::2] == edges[1::2])):
        return False
    # Pairs, and no edge in a third face (it would join the next pair).
    return bool(np.all(edges[1:-1:2] != edges[2::2]))


def _area(vertices: npt.NDArray[np.floating], faces: npt.NDArray[np.integer]) -> float:
    total = 0.0
    for chunk in _chunks(faces):
        a = np.asarray(vertices[chunk[:, 0]], dtype=np.float64)
        ab = np.asarray(vertices[chunk[:, 1]], dtype=np.float64) - a
        ac = np.asarray(vertices[chunk[:, 2]], dtype=np.float64) - a
        total += 0.5 * float(np.linalg.norm(np.cross(ab, ac), axis=1).sum())
    return total


def degenerate(facts: MeshFacts) -> str | None:
    """Why the mesh is no surface (one point, or no area), else None."""
    extent = facts.bounds[1] - facts.bounds[0]
    size = float(extent.max())
    if size == 0.0:
        x, y, z = (f"{v:g}" for v in facts.bounds[0])
        return f"all its vertices are one point ({x}, {y}, {z}): it has no surface"
    if facts.area <= MIN_AREA_OF_EXTENT2 * size**2:
        return (
            f"its faces enclose no area ({facts.area:.3g} for an extent of {size:g}): its "
            "every face's corners lie on one line"
        )
    return None
