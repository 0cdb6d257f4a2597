"""A CSV the csv module refuses (a field over its 128 KiB limit, a bare carriage return) is a
refusal naming the row, in every parser of uploaded CSV and on the routes that read them: a
422, not a 500 (``_csv.Error``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine, func, select

from app.cli.main import main
from app.db import session_scope
from app.formats.csv_rows import field_limit_chars
from app.formats.pose_csv import CsvFormatError, parse_ur_poses_csv
from app.formats.roughness_csv import RoughnessCsvError, parse_height_map_csv, parse_roughness_csv
from app.main import API_PREFIX
from app.models import RoughnessMeasurement, Waypoint
from tests.app.api_helpers import problem
from tests.app.test_api_reports import finished_job

BIG = "1" * (200 * 1024)  # 200 KiB of digits in one cell
POSES = "x,y,z,rx,ry,rz\n1,2,3,0,0,0\n4,5,6,0,0," + BIG + "\n"
ROUGHNESS = "point,metric,stage,value\nMP1,Ra,before,1\nMP1,Ra,before," + BIG + "\n"
HEIGHTS = "x_mm,y_mm,z_mm\n0,0,0\n" + BIG + ",1,0\n"


def test_the_field_limit_is_the_csv_modules_default() -> None:
    # The fixtures below are over it; if someone raised the limit they would not test much.
    assert field_limit_chars() == 128 * 1024 < len(BIG)


def test_a_huge_pose_field_names_the_row_and_column() -> None:
    with pytest.raises(CsvFormatError) as info:
        parse_ur_poses_csv(POSES)
    assert str(info.value).startswith("row 3, column rz: a field longer than 131072 characters")


def test_a_huge_field_in_the_header_names_the_row() -> None:
    with pytest.raises(CsvFormatError, match=r"^row 1, column 2: a field longer"):
        parse_ur_poses_csv("x," + BIG + "\n")


def test_a_huge_quoted_field_over_several_lines_names_the_row() -> None:
    text = 'x,y,z,rx,ry,rz\n1,2,3,0,0,"0\n' + BIG + '"\n'
    with pytest.raises(CsvFormatError, match=r"^row 3: a field longer"):
        parse_ur_poses_csv(text)


def test_a_bare_carriage_return_is_a_format_error() -> None:
    with pytest.raises(CsvFormatError, match=r"^row 2: a line break inside a field"):
        parse_ur_poses_csv("x,y,z,rx,ry,rz\n1,2\r3,0,0,0\n")


def test_roughness_and_height_map_parsers_name_the_row_and_column() -> None:
    with pytest.raises(RoughnessCsvError, match=r"^row 3, column value: a field longer"):
        parse_roughness_csv(ROUGHNESS)
    with pytest.raises(RoughnessCsvError, match=r"^row 3, column x_mm: a field longer"):
        parse_height_map_csv(HEIGHTS)


def test_a_normal_file_still_parses() -> None:
    assert parse_ur_poses_csv("x,y,z,rx,ry,rz\n1,2,3,0,0,0\n4,5,6,0,0,0\n").shape == (2, 6)


def _count(db: Engine, model: Any) -> int:
    with session_scope(db) as s:
        return int(s.scalar(select(func.count()).select_from(model)) or 0)


def test_waypoint_import_with_a_huge_field_is_a_422(
    client: TestClient, db: Engine, h: dict[str, dict[str, str]]
) -> None:
    op = h["operator"]
    r = client.post(f"{API_PREFIX}/paths", json={"name": "p"}, headers=op)
    assert r.status_code == 201, r.text
    pid, version = r.json()["id"], r.json()["version"]
    r = client.put(
        f"{API_PREFIX}/paths/{pid}/waypoints.csv",
        content=POSES.encode(),
        headers={**op, "content-type": "text/csv", "If-Match": f'"{version}"'},
    )
    body = problem(r, 422)
    assert "row 3, column rz: a field longer than 131072 characters" in body["detail"]
    assert _count(db, Waypoint) == 0


def test_roughness_upload_with_a_huge_field_is_a_422(
    client: TestClient, db: Engine, h: dict[str, dict[str, str]]
) -> None:
    job = finished_job(client, db, h)
    r = client.put(
        f"{API_PREFIX}/reports/{job}/roughness",
        content=ROUGHNESS,
        headers={**h["operator"], "Content-Type": "text/csv"},
    )
    body = problem(r, 422)
    assert "row 3, column value: a field longer than 131072 characters" in body["detail"]
    assert _count(db, RoughnessMeasurement) == 0


def test_the_plan_command_exits_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    points = tmp_path / "points.csv"
    points.write_text(POSES, encoding="utf-8")
    out = tmp_path / "out.csv"
    try:
        code = main(["plan", str(points), "-o", str(out)])
    except SystemExit as exc:
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "row 3, column rz: a field longer" in err[0], err
    assert not out.exists()
