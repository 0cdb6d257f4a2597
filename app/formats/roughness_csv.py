"""CSV files of roughness sub-measurements and of height maps, for the report page.

Roughness: a header naming at least ``point,metric,stage,value`` (any order, other columns
ignored), one sub-measurement a row. ``metric`` is ``Ra`` or ``Rz`` and ``stage`` is
``before``, ``baseline`` or ``after`` (both case-insensitive); ``value`` is in µm, finite and
≥ 0. The rows of one point, metric and stage are its sub-measurements in file order, and the
``k``-th row of each stage of a point and metric is the same sub-measurement (the pairing of
the paired t-test): write them in the same location/scan order in every stage. Every point
and metric needs ``before`` and ``after`` with at least two rows each, and a ``baseline`` if
there is one with as many rows. :func:`parse_roughness_csv` gives the input of
:func:`core.roughness.roughness_table`.

Height map: the XYZ export of a profilometer. A header naming at least ``x_mm,y_mm,z_mm``
(any order, other columns ignored), one grid node a row in any order, all in mm. The nodes
must fill a full rectangle of a regular, axis-aligned grid: every node once, at least two grid
lines along x and along y, and each grid line within :data:`GRID_TOLERANCE` of a step of its
place on the grid. The rows of one grid line must give it the same coordinate, up to float
noise (:data:`SAME_COORDINATE`), as an exporter writes it. The origin is the smallest x and y,
the spacings are the spans over the number of steps. :func:`parse_height_map_csv` gives a
:class:`HeightMap` for :func:`core.removal.removal`.

Bad input raises :class:`RoughnessCsvError`, one line naming the row (numbered as lines of the
file, header = 1) or column and the reason.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from app.formats.csv_rows import column_rows, number_cell
from core.removal import Removal, removal
from core.roughness import METRICS, MIN_SAMPLES, STAGES, check_roughness_input

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

ROUGHNESS_COLUMNS = ("point", "metric", "stage", "value")
HEIGHT_MAP_COLUMNS = ("x_mm", "y_mm", "z_mm")
#: A node may be this far, as a fraction of the grid step, from its place on a regular grid.
GRID_TOLERANCE = 0.01
#: Coordinates closer than this, relative to the largest coordinate (or 1 mm), are one grid line.
SAME_COORDINATE = 1e-9

RoughnessInput = dict[str, dict[str, dict[str, FloatArray]]]


class RoughnessCsvError(ValueError):
    """A roughness or height-map CSV that cannot be read; the message names the row or column
    and the reason, on one line."""


# -- shared ---------------------------------------------------------------------------------


def _rows(text: str, columns: tuple[str, ...]) -> Iterator[tuple[int, list[str]]]:
    return column_rows(text, columns, RoughnessCsvError)


def _number(cell: str, line: int, column: str) -> float:
    return number_cell(cell, line, column, RoughnessCsvError)


def _read_text(path: str | os.PathLike[str]) -> str:
    try:
        return Path(path).read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise RoughnessCsvError(f"{path}: not a UTF-8 text file") from None


# -- roughness ------------------------------------------------------------------------------


def parse_roughness_csv(text: str) -> RoughnessInput:
    """Parse CSV text of roughness sub-measurements (the module docstring has the format).

    Returns
    -------
    points : dict
        ``points[point][metric][stage]``: the values in µm, shape (n,), in file order; points
        in the order they first appear.

    Raises
    ------
    RoughnessCsvError
        A missing column or value, an unknown metric or stage, a value that is not a finite
        number ≥ 0, an empty file or one without data rows, or a point and metric whose stages
        are missing, too short or of unequal length.
    """
    metric_names = {m.lower(): m for m in METRICS}
    values: dict[str, dict[str, dict[str, list[float]]]] = {}
    first_line: dict[tuple[str, str, str], int] = {}
    for line, (point, metric_cell, stage_cell, value_cell) in _rows(text, ROUGHNESS_COLUMNS):
        metric = metric_names.get(metric_cell.lower())
        if metric is None:
            raise RoughnessCsvError(
                f"row {line}, column metric: {metric_cell!r} is not one of {', '.join(METRICS)}"
            )
        stage = stage_cell.lower()
        if stage not in STAGES:
            raise RoughnessCsvError(
                f"row {line}, column stage: {stage_cell!r} is not one of {', '.join(STAGES)}"
            )
        value = _number(value_cell, line, "value")
        if value < 0.0:
            raise RoughnessCsvError(f"row {line}, column value: {value_cell!r} µm is negative")
        values.setdefault(point, {}).setdefault(metric, {}).setdefault(stage, []).append(value)
        first_line.setdefault((point, metric, stage), line)
    if not values:
        raise RoughnessCsvError("no data rows after the header")

    for point, metrics in values.items():
        for metric, stages in metrics.items():
            where = f"measuring point {point}, {metric}"
            for stage in ("before", "after"):
                if stage not in stages:
                    raise RoughnessCsvError(f"{where}: no rows with stage {stage}")
            counts = {stage: len(v) for stage, v in stages.items()}
            for stage in STAGES:
                if stage in counts and counts[stage] < MIN_SAMPLES:
                    raise RoughnessCsvError(
                        f"{where}, {stage} (row {first_line[point, metric, stage]}): "
                        f"{counts[stage]} row, need at least {MIN_SAMPLES} for a sample SD"
                    )
            if len(set(counts.values())) > 1:
                listed = ", ".join(f"{s} {counts[s]}" for s in STAGES if s in counts)
                raise RoughnessCsvError(
                    f"{where}: stages have unequal row counts ({listed}); paired stages need "
                    "one row per sub-measurement each"
                )

    points = {
        point: {
            metric: {stage: np.array(v, dtype=np.float64) for stage, v in stages.items()}
            for metric, stages in metrics.items()
        }
        for point, metrics in values.items()
    }
    try:
        return check_roughness_input(points)
    except ValueError as e:  # not expected after the checks above; keep the one-line contract
        raise RoughnessCsvError(str(e)) from None


def read_roughness_csv(path: str | os.PathLike[str]) -> RoughnessInput:
    """Read a roughness CSV file; see :func:`parse_roughness_csv`."""
    return parse_roughness_csv(_read_text(path))


# -- height maps ----------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class HeightMap:
    """A height map on a regular grid, mm.

    Attributes
    ----------
    x0_mm, y0_mm : float
        Coordinates of the node ``z_mm[0, 0]``, the smallest x and y.
    dx_mm, dy_mm : float
        Grid spacings, > 0.
    z_mm : array, shape (ny, nx)
        ``z_mm[j, i]`` is the height at ``(x0 + i·dx, y0 + j·dy)``; read-only.
    """

    x0_mm: float
    y0_mm: float
    dx_mm: float
    dy_mm: float
    z_mm: FloatArray

    @property
    def x_mm(self) -> FloatArray:
        """Grid x coordinates, shape (nx,), mm."""
        out: FloatArray = self.x0_mm + self.dx_mm * np.arange(self.z_mm.shape[1], dtype=np.float64)
        return out

    @property
    def y_mm(self) -> FloatArray:
        """Grid y coordinates, shape (ny,), mm."""
        out: FloatArray = self.y0_mm + self.dy_mm * np.arange(self.z_mm.shape[0], dtype=np.float64)
        return out


def _grid_axis(
    values: FloatArray, lines: IntArray, column: str
) -> tuple[float, float, int, IntArray]:
    """Origin, step, number of grid lines and each row's grid index along one axis."""
    distinct = np.unique(values)
    if distinct.shape[0] > 1:
        # Rows of one grid line may differ by float noise (x0 + i·dx computed per row).
        noise = SAME_COORDINATE * max(float(np.max(np.abs(distinct))), 1.0)
        distinct = distinct[np.r_[True, np.diff(distinct) > noise]]
    if distinct.shape[0] < 2:
        raise RoughnessCsvError(
            f"column {column}: every row has {column} = {distinct[0]:g}; a height map needs at "
            "least two grid lines along x and along y"
        )
    # The step: the median gap between grid lines (robust to a stray value), refined to the
    # span over the number of steps (robust to the rounding of the coordinates).
    origin = float(distinct[0])
    span = float(distinct[-1]) - origin
    count = round(span / float(np.median(np.diff(distinct)))) + 1
    step = span / (count - 1)
    index = np.rint((values - origin) / step).astype(np.int64)
    # Judge each row against a least-squares line through all of them, so that one bad value
    # is the worst off even when it sets the span.
    slope, intercept = np.polyfit(index.astype(np.float64), values, 1)
    off = np.abs(values - (intercept + index * slope))
    worst = int(np.argmax(off))
    if off[worst] > GRID_TOLERANCE * step:
        raise RoughnessCsvError(
            f"row {lines[worst]}, column {column}: {values[worst]:g} is {off[worst]:.3g} mm off "
            f"the regular grid from {origin:g} in steps of {step:.6g} mm"
        )
    used = np.unique(index)
    if used.shape[0] < count:
        k = int(np.argmax(used != np.arange(used.shape[0])))
        below, above = (np.flatnonzero(index == used[i])[0] for i in (k - 1, k))
        raise RoughnessCsvError(
            f"column {column}: no grid line between {values[below]:g} (row {lines[below]}) and "
            f"{values[above]:g} (row {lines[above]}) though the step is {step:.6g} mm; the "
            "nodes must fill a regular grid"
        )
    return origin, step, count, index


def parse_height_map_csv(text: str) -> HeightMap:
    """Parse CSV text of a height map (the module docstring has the format).

    Returns
    -------
    HeightMap

    Raises
    ------
    RoughnessCsvError
        A missing column or value, a value that is not a finite number, an empty file, fewer
        than two grid lines along an axis, a node off the regular grid, a gap in the grid, a
        node given twice or missing.
    """
    lines_list: list[int] = []
    xyz: list[tuple[float, float, float]] = []
    for line, cells in _rows(text, HEIGHT_MAP_COLUMNS):
        x, y, height = (_number(c, line, n) for c, n in zip(cells, HEIGHT_MAP_COLUMNS, strict=True))
        xyz.append((x, y, height))
        lines_list.append(line)
    if not xyz:
        raise RoughnessCsvError("no data rows after the header")
    data = np.array(xyz, dtype=np.float64)
    lines = np.array(lines_list, dtype=np.int64)
    x0, dx, nx, ix = _grid_axis(data[:, 0], lines, "x_mm")
    y0, dy, ny, iy = _grid_axis(data[:, 1], lines, "y_mm")

    key = iy * nx + ix
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    same = np.flatnonzero(sorted_key[1:] == sorted_key[:-1])
    if same.size:
        a, b = sorted(int(lines[order[k]]) for k in (same[0], same[0] + 1))
        k = order[same[0]]
        raise RoughnessCsvError(
            f"row {b}: the same grid node as row {a} (x_mm = {data[k, 0]:g}, y_mm = {data[k, 1]:g})"
        )
    if sorted_key.shape[0] < nx * ny:
        gap = int(np.argmax(sorted_key != np.arange(sorted_key.shape[0])))
        missing = gap if sorted_key[gap] != gap else sorted_key.shape[0]
        j, i = divmod(missing, nx)
        raise RoughnessCsvError(
            f"no row for the grid node x_mm = {x0 + i * dx:g}, y_mm = {y0 + j * dy:g}; the "
            f"nodes must fill the {nx} × {ny} grid"
        )
    z = np.empty((ny, nx))
    z[iy, ix] = data[:, 2]
    z.flags.writeable = False
    return HeightMap(x0_mm=x0, y0_mm=y0, dx_mm=dx, dy_mm=dy, z_mm=z)


def read_height_map_csv(path: str | os.PathLike[str]) -> HeightMap:
    """Read a height-map CSV file; see :func:`parse_height_map_csv`."""
    return parse_height_map_csv(_read_text(path))


def check_same_grid(before: HeightMap, after: HeightMap) -> None:
    """Check that two height maps share one grid (shape, origin and spacings, the origin and
    spacings within :data:`GRID_TOLERANCE` of a step).

    Raises
    ------
    ValueError
        Naming what differs.
    """
    if before.z_mm.shape != after.z_mm.shape:
        raise ValueError(
            f"after has {after.z_mm.shape[1]} × {after.z_mm.shape[0]} nodes but before has "
            f"{before.z_mm.shape[1]} × {before.z_mm.shape[0]}: the maps must share one grid"
        )
    nx, ny = before.z_mm.shape[1], before.z_mm.shape[0]
    for name, a, b, step, lines in (
        ("the grid's first x", before.x0_mm, after.x0_mm, before.dx_mm, 1),
        ("the grid's first y", before.y0_mm, after.y0_mm, before.dy_mm, 1),
        ("the grid's step along x", before.dx_mm, after.dx_mm, before.dx_mm, nx),
        ("the grid's step along y", before.dy_mm, after.dy_mm, before.dy_mm, ny),
    ):
        # A spacing error adds up over the grid: compare it at the far edge.
        if abs(a - b) * lines > GRID_TOLERANCE * step:
            raise ValueError(
                f"{name}: after has {b:g} mm but before has {a:g} mm: the maps must share one grid"
            )


def removal_from_maps(before: HeightMap, after: HeightMap, time_s: float | None = None) -> Removal:
    """:func:`core.removal.removal` of two height maps on the same grid.

    Raises
    ------
    ValueError
        From :func:`check_same_grid` or :func:`core.removal.removal`.
    """
    check_same_grid(before, after)
    return removal(before.z_mm, after.z_mm, before.dx_mm, before.dy_mm, time_s)
