"""Tests for app.formats.roughness_csv: roughness sub-measurements and XYZ height maps from CSV.

Round trips write seeded random data in the documented formats (rows shuffled where the
format allows it) and read it back; every bad input must give one line naming the row or
column.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from app.formats.roughness_csv import (
    GRID_TOLERANCE,
    HeightMap,
    RoughnessCsvError,
    check_same_grid,
    parse_height_map_csv,
    parse_roughness_csv,
    read_height_map_csv,
    read_roughness_csv,
    removal_from_maps,
)
from core.removal import removal
from core.roughness import roughness_table

SEEDS = range(6)


def roughness_rows(seed: int) -> tuple[dict[str, dict[str, dict[str, np.ndarray]]], list[str]]:
    """Random sub-measurements and CSV rows for them, the groups interleaved at random."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 12))
    data: dict[str, dict[str, dict[str, np.ndarray]]] = {}
    for p in range(int(rng.integers(1, 5))):
        point = f"MP{p + 1}"
        data[point] = {}
        for metric in ("Ra", "Rz")[: int(rng.integers(1, 3))]:
            stages = ("before", "after", "baseline")[: int(rng.integers(2, 4))]
            data[point][metric] = {s: np.round(rng.gamma(3.0, 10.0, n), 4) for s in stages}
    queues = [
        [(point, metric, stage, float(v)) for v in values]
        for point, metrics in data.items()
        for metric, stages in metrics.items()
        for stage, values in stages.items()
    ]
    rows = []
    while any(queues):
        q = [q for q in queues if q][int(rng.integers(0, sum(1 for q in queues if q)))]
        point, metric, stage, value = q.pop(0)
        rows.append(f"{point},{metric},{stage},{value!r}")
    return data, rows


# -- roughness ------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
def test_roughness_round_trip(seed: int) -> None:
    data, rows = roughness_rows(seed)
    parsed = parse_roughness_csv("point,metric,stage,value\n" + "\n".join(rows) + "\n")
    assert list(parsed) == list(dict.fromkeys(row.split(",")[0] for row in rows))
    for point, metrics in data.items():
        assert set(parsed[point]) == set(metrics)
        for metric, stages in metrics.items():
            assert set(parsed[point][metric]) == set(stages)
            for stage, values in stages.items():
                assert_allclose(parsed[point][metric][stage], values, rtol=0, atol=0)
    assert len(roughness_table(parsed)) == sum(len(m) for m in data.values())


def test_roughness_header_in_any_order_case_bom_blank_lines_and_extra_columns(
    tmp_path: Path,
) -> None:
    text = (
        "\ufeffValue, Stage ,operator,METRIC,Point\n"
        "1.5,BEFORE,ann,ra,MP1\n"
        "\n"
        "2.5,before,ann,Ra,MP1\n"
        "0.5,After,bob,RA,MP1\n"
        " 0.75 ,after,bob,Ra, MP1 \n"
    )
    path = tmp_path / "r.csv"
    path.write_text(text, encoding="utf-8")
    parsed = read_roughness_csv(path)
    assert list(parsed) == ["MP1"]
    assert list(parsed["MP1"]) == ["Ra"]
    assert_allclose(parsed["MP1"]["Ra"]["before"], [1.5, 2.5])
    assert_allclose(parsed["MP1"]["Ra"]["after"], [0.5, 0.75])


GOOD = "MP1,Ra,before,3\nMP1,Ra,before,4\nMP1,Ra,after,1\nMP1,Ra,after,2\n"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "header: the file is empty"),
        ("point,metric,value\n", "header: missing column stage"),
        ("x,y\n", "header: missing columns point, metric, stage, value"),
        ("point,metric,stage,value\n", "no data rows"),
        ("point,metric,stage,value\n" + GOOD + "MP1,Rq,after,2\n", "row 6, column metric"),
        ("point,metric,stage,value\n" + GOOD + "MP1,Ra,later,2\n", "row 6, column stage"),
        ("point,metric,stage,value\n" + GOOD + "MP1,Ra,after,abc\n", "row 6, column value:"),
        ("point,metric,stage,value\n" + GOOD + "MP1,Ra,after,nan\n", "not finite"),
        ("point,metric,stage,value\n" + GOOD + "MP1,Ra,after,-0.1\n", "row 6, .* negative"),
        ("point,metric,stage,value\n" + GOOD + ",Ra,after,1\n", "row 6, column point: missing"),
        ("point,metric,stage,value\n" + GOOD + "MP1,Ra\n", "row 6, column stage: missing"),
        (
            "point,metric,stage,value\n" + GOOD + "MP1,Ra,after,2\n",
            r"measuring point MP1, Ra: stages have unequal row counts \(before 2, after 3\)",
        ),
        (
            "point,metric,stage,value\n" + GOOD + "MP1,Rz,before,3\nMP1,Rz,before,3\n",
            "measuring point MP1, Rz: no rows with stage after",
        ),
        (
            "point,metric,stage,value\n" + GOOD + "MP1,Ra,baseline,3\n",
            r"MP1, Ra, baseline \(row 6\): 1 row, need at least 2",
        ),
    ],
)
def test_roughness_errors_name_the_row_or_column(text: str, message: str) -> None:
    with pytest.raises(RoughnessCsvError, match=message) as info:
        parse_roughness_csv(text)
    assert "\n" not in str(info.value)
    assert isinstance(info.value, ValueError)


def test_roughness_file_must_be_utf8(tmp_path: Path) -> None:
    path = tmp_path / "r.csv"
    path.write_bytes(b"point,metric,stage,value\n\xff\xfe\n")
    with pytest.raises(RoughnessCsvError, match="not a UTF-8 text file"):
        read_roughness_csv(path)


# -- height maps ----------------------------------------------------------------------------


def grid_text(
    rng: np.random.Generator,
    nx: int,
    ny: int,
    x0: float,
    y0: float,
    dx: float,
    dy: float,
    jitter: float = 0.0,
) -> tuple[str, np.ndarray]:
    """An XYZ export of a random map, rows shuffled.

    ``jitter`` moves each x grid line by up to that fraction of the step (the same for all its
    rows); every coordinate also gets float noise, as ``x0 + i·dx`` computed per row would.
    """
    z = rng.normal(3.0, 0.01, (ny, nx))
    x = x0 + dx * (np.arange(nx) + jitter * rng.uniform(-1, 1, nx))
    rows = [
        (
            float(x[i] * (1 + 1e-15 * rng.uniform(-1, 1))),
            float((y0 + j * dy) * (1 + 1e-15 * rng.uniform(-1, 1))),
            float(z[j, i]),
        )
        for j in range(ny)
        for i in range(nx)
    ]
    order = rng.permutation(len(rows))
    body = "\n".join(f"{rows[k][0]!r},{rows[k][1]!r},{rows[k][2]!r}" for k in order)
    return "x_mm,y_mm,z_mm\n" + body + "\n", z


@pytest.mark.parametrize("seed", SEEDS)
def test_height_map_round_trip(seed: int) -> None:
    rng = np.random.default_rng(seed)
    nx, ny = int(rng.integers(2, 30)), int(rng.integers(2, 30))
    x0, y0 = float(rng.uniform(-10, 10)), float(rng.uniform(-10, 10))
    dx, dy = float(rng.uniform(0.001, 0.5)), float(rng.uniform(0.001, 0.5))
    jitter = 0.2 * GRID_TOLERANCE if seed % 2 else 0.0
    text, z = grid_text(rng, nx, ny, x0, y0, dx, dy, jitter)
    hm = parse_height_map_csv(text)
    assert isinstance(hm, HeightMap)
    assert hm.z_mm.shape == (ny, nx)
    assert_allclose(hm.z_mm, z, rtol=0, atol=0)
    assert hm.dx_mm == pytest.approx(dx, rel=2 * jitter + 1e-9)
    assert hm.dy_mm == pytest.approx(dy, rel=1e-9)
    assert hm.y0_mm == pytest.approx(y0, abs=1e-9)
    assert hm.x0_mm == pytest.approx(x0, abs=jitter * dx + 1e-9)
    assert_allclose(hm.x_mm[[0, -1]], [hm.x0_mm, hm.x0_mm + (nx - 1) * hm.dx_mm])
    assert hm.y_mm.shape == (ny,)
    assert not hm.z_mm.flags.writeable


def test_height_maps_to_removal(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    text, z = grid_text(rng, 6, 4, 0.0, 0.0, 0.1, 0.2)
    path = tmp_path / "before.csv"
    path.write_text(text, encoding="utf-8")
    before = read_height_map_csv(path)
    after = HeightMap(before.x0_mm, before.y0_mm, before.dx_mm, before.dy_mm, z - 0.002)
    r = removal_from_maps(before, after, time_s=20.0)
    assert r.removed_volume_mm3 == pytest.approx(24 * 0.002 * 0.1 * 0.2, rel=1e-9)
    assert r.mrr_mm3_per_s == pytest.approx(removal(z, z - 0.002, 0.1, 0.2, 20.0).mrr_mm3_per_s)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"z_mm": np.zeros((4, 5))}, r"after has 5 × 4 nodes but before has 6 × 4"),
        ({"x0_mm": 0.05}, "first x: after has 0.05 mm but before has 0 mm"),
        ({"dy_mm": 0.2 * (1 + 0.01)}, "step along y: after has"),
    ],
)
def test_maps_on_different_grids_are_refused(change: dict[str, object], message: str) -> None:
    before = HeightMap(0.0, 0.0, 0.1, 0.2, np.zeros((4, 6)))
    fields = {"x0_mm": 0.0, "y0_mm": 0.0, "dx_mm": 0.1, "dy_mm": 0.2, "z_mm": np.zeros((4, 6))}
    after = HeightMap(**(fields | change))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=message):
        check_same_grid(before, after)
    # Within the tolerance is the same grid.
    check_same_grid(before, HeightMap(1e-4, 0.0, 0.1, 0.2, np.zeros((4, 6))))


HEADER = "x_mm,y_mm,z_mm\n"
SQUARE = "0,0,1\n1,0,1\n0,1,1\n1,1,1\n"  # rows 2-5


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "header: the file is empty"),
        ("x,y,z\n0,0,0\n", "header: missing columns x_mm, y_mm, z_mm"),
        (HEADER, "no data rows"),
        (HEADER + SQUARE + "2,0,x\n", "row 6, column z_mm: 'x' is not a number"),
        (HEADER + SQUARE + "2,inf,1\n", "row 6, column y_mm: 'inf' is not finite"),
        (HEADER + "0,0,1\n1,0,1\n2,0,1\n", "column y_mm: every row has y_mm = 0"),
        (HEADER + SQUARE + "1.2,1,1\n", r"row 6, column x_mm: 1.2 is 0.133 mm off the regular"),
        (HEADER + SQUARE + "0.5,1,1\n", "no row for the grid node x_mm = 0.5, y_mm = 0;"),
        (HEADER + SQUARE + "1,1,2\n", "row 6: the same grid node as row 5"),
        (HEADER + "0,0,1\n1,0,1\n0,1,1\n", "no row for the grid node x_mm = 1, y_mm = 1"),
        (
            HEADER + SQUARE + "3,0,1\n3,1,1\n4,0,1\n4,1,1\n",
            r"column x_mm: no grid line between 1 \(row 3\) and 3 \(row 6\)",
        ),
        (HEADER + "0,0,1\n1,0\n", "row 3, column z_mm: missing value"),
    ],
)
def test_height_map_errors_name_the_row_or_column(text: str, message: str) -> None:
    with pytest.raises(RoughnessCsvError, match=message) as info:
        parse_height_map_csv(text)
    assert "\n" not in str(info.value)


def test_an_outlier_coordinate_is_named() -> None:
    rows = [f"{i * 0.1!r},{j * 0.1!r},1" for j in range(3) for i in range(5)]
    rows[7] = f"100.0,{0.1!r},1"  # row 9 of the file
    with pytest.raises(RoughnessCsvError, match=r"and 100 \(row 9\)"):
        parse_height_map_csv(HEADER + "\n".join(rows))


def test_height_map_missing_last_node() -> None:
    rows = [f"{i},{j},{i + j}" for j in range(3) for i in range(4)][:-1]
    with pytest.raises(RoughnessCsvError, match=r"x_mm = 3, y_mm = 2; .* 4 × 3 grid"):
        parse_height_map_csv(HEADER + "\n".join(rows))
    assert math.isclose(parse_height_map_csv(HEADER + SQUARE).dx_mm, 1.0)
