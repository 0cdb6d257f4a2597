"""Tests for app.formats.pose_csv: reading taught UR poses and writing trajectories atomically."""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import app.formats.pose_csv as pose_csv
from app.formats.pose_csv import (
    CSV_CHUNK_ROWS,
    TRAJECTORY_COLUMNS,
    CsvFormatError,
    parse_ur_poses_csv,
    read_ur_poses_csv,
    trajectory_csv_text,
    trajectory_table_mm,
    write_trajectory_csv,
)
from core.planner import PlannerInput, Trajectory, plan_trajectory
from core.poses import pq_from_ur_pose_mm

TABLE1 = Path(__file__).resolve().parents[1] / "fixtures" / "paper-table1.csv"

ROWS = [
    [-761.58, 273.71, 201.17, 1.6850, -1.6046, 0.6381],
    [-751.25, 167.53, 260.11, 1.8299, -1.8496, 0.2826],
    [-758.49, 42.49, 297.31, 2.0191, -2.2469, -0.1053],
]
HEADER = "x,y,z,rx,ry,rz"
NEED = "(need x,y,z,rx,ry,rz)"


def csv_text(rows: list[list[float]] = ROWS, header: str = HEADER) -> str:
    return header + "\n" + "".join(",".join(f"{v:g}" for v in row) + "\n" for row in rows)


def error_of(text: str) -> str:
    with pytest.raises(CsvFormatError) as info:
        parse_ur_poses_csv(text)
    return str(info.value)


# --------------------------------------------------------------------------------------------
# parse_ur_poses_csv: what it accepts


def test_parses_rows_in_mm_and_rad() -> None:
    poses = parse_ur_poses_csv(csv_text())
    assert poses.dtype == np.float64
    assert poses.shape == (3, 6)
    np.testing.assert_array_equal(poses, np.array(ROWS))


def test_parses_the_paper_fixture_file() -> None:
    poses = read_ur_poses_csv(TABLE1)
    assert poses.shape == (9, 6)
    np.testing.assert_array_equal(poses, np.loadtxt(TABLE1, delimiter=",", skiprows=1))


def test_column_order_does_not_matter() -> None:
    order = ["rz", "x", "ry", "z", "rx", "y"]
    index = [HEADER.split(",").index(c) for c in order]
    text = (
        ",".join(order)
        + "\n"
        + "".join(",".join(f"{row[i]:g}" for i in index) + "\n" for row in ROWS)
    )
    np.testing.assert_array_equal(parse_ur_poses_csv(text), np.array(ROWS))


def test_extra_columns_are_ignored() -> None:
    text = "name,x,y,z,speed,rx,ry,rz,comment\n" + "".join(
        f"P{k},{r[0]},{r[1]},{r[2]},fast,{r[3]},{r[4]},{r[5]},not a number\n"
        for k, r in enumerate(ROWS)
    )
    np.testing.assert_array_equal(parse_ur_poses_csv(text), np.array(ROWS))


def test_byte_order_mark_is_skipped() -> None:
    np.testing.assert_array_equal(parse_ur_poses_csv("\ufeff" + csv_text()), np.array(ROWS))


def test_byte_order_mark_in_a_file(tmp_path: Path) -> None:
    path = tmp_path / "bom.csv"
    path.write_text(csv_text(), encoding="utf-8-sig")
    assert path.read_bytes().startswith(b"\xef\xbb\xbf")
    np.testing.assert_array_equal(read_ur_poses_csv(path), np.array(ROWS))


def test_blank_lines_are_skipped_anywhere() -> None:
    lines = csv_text().splitlines()
    text = "\n\n" + lines[0] + "\n\n" + lines[1] + "\n   \n,,,,,\n" + "\n".join(lines[2:]) + "\n\n"
    np.testing.assert_array_equal(parse_ur_poses_csv(text), np.array(ROWS))


def test_whitespace_and_case_around_names_and_values() -> None:
    text = " X , y ,Z,  rx,RY ,rz\n" + "".join(
        ", ".join(f"  {v:g} " for v in row) + "\n" for row in ROWS
    )
    np.testing.assert_array_equal(parse_ur_poses_csv(text), np.array(ROWS))


def test_crlf_line_ends_and_quoted_cells() -> None:
    text = '"x","y","z","rx","ry","rz"\r\n' + "".join(
        ",".join(f'"{v:g}"' for v in row) + "\r\n" for row in ROWS
    )
    np.testing.assert_array_equal(parse_ur_poses_csv(text), np.array(ROWS))


def test_scientific_notation_and_signs() -> None:
    text = HEADER + "\n1e3,-2.5E-1,+3,0,0,0\n4,5,6,-0.0,1e-3,3.14159\n"
    np.testing.assert_array_equal(
        parse_ur_poses_csv(text),
        np.array([[1000.0, -0.25, 3.0, 0.0, 0.0, 0.0], [4.0, 5.0, 6.0, -0.0, 0.001, 3.14159]]),
    )


def test_header_only_gives_no_poses() -> None:
    poses = parse_ur_poses_csv(HEADER + "\n")
    assert poses.shape == (0, 6)


def test_a_repeated_point_that_is_not_consecutive_is_allowed() -> None:
    rows = [ROWS[0], ROWS[1], ROWS[0]]
    np.testing.assert_array_equal(parse_ur_poses_csv(csv_text(rows)), np.array(rows))


def test_same_orientation_at_a_new_position_is_allowed() -> None:
    rows = [ROWS[0], [*ROWS[1][:3], *ROWS[0][3:]]]
    np.testing.assert_array_equal(parse_ur_poses_csv(csv_text(rows)), np.array(rows))


# --------------------------------------------------------------------------------------------
# parse_ur_poses_csv: the error messages (rows are file lines, header = 1)


@pytest.mark.parametrize(
    ("cell", "message"),
    [
        ("abc", "row 3, column y: 'abc' is not a number"),
        ("1.2.3", "row 3, column y: '1.2.3' is not a number"),
        ("12mm", "row 3, column y: '12mm' is not a number"),
        ("nan", "row 3, column y: 'nan' is not finite"),
        ("NaN", "row 3, column y: 'NaN' is not finite"),
        ("inf", "row 3, column y: 'inf' is not finite"),
        ("-Infinity", "row 3, column y: '-Infinity' is not finite"),
        ("1e999", "row 3, column y: '1e999' is not finite"),
        ("", "row 3, column y: missing value"),
        ("   ", "row 3, column y: missing value"),
    ],
)
def test_bad_cell_message(cell: str, message: str) -> None:
    lines = csv_text().splitlines()
    cells = lines[2].split(",")
    cells[1] = cell
    lines[2] = ",".join(cells)
    assert error_of("\n".join(lines) + "\n") == message


def test_bad_cell_message_names_the_column_not_its_position() -> None:
    # y is the last column of this file; the message still says "column y".
    text = "rz,ry,rx,z,x,y\n0,0,0,1,2,3\n0,0,0,4,5,zz\n"
    assert error_of(text) == "row 3, column y: 'zz' is not a number"


def test_row_numbers_count_blank_lines() -> None:
    text = HEADER + "\n\n1,2,3,0,0,0\n\n\n4,5,6,0,0,x\n"
    assert error_of(text) == "row 6, column rz: 'x' is not a number"


def test_row_numbers_count_lines_before_the_header() -> None:
    text = "\n\n" + HEADER + "\n1,2,3,0,0,0\n1,2,nan,0,0,0\n"
    assert error_of(text) == "row 5, column z: 'nan' is not finite"


def test_short_row_message() -> None:
    text = HEADER + "\n1,2,3,0,0,0\n4,5,6,0\n"
    assert error_of(text) == "row 3, column ry: missing value"


def test_missing_one_column_message() -> None:
    assert error_of("x,y,z,rx,ry\n1,2,3,0,0\n") == f"header: missing column rz {NEED}"


def test_missing_several_columns_message() -> None:
    assert error_of("x,z,rx,rz\n1,3,0,0\n") == f"header: missing columns y, ry {NEED}"


def test_misspelt_header_is_a_missing_column() -> None:
    # A data row taken for the header: every column is missing.
    text = "1,2,3,0,0,0\n4,5,6,0,0,0\n"
    assert error_of(text) == f"header: missing columns x, y, z, rx, ry, rz {NEED}"


@pytest.mark.parametrize("text", ["", "\n", "\n\n  \n", "\ufeff", ",,,\n"])
def test_empty_file_message(text: str) -> None:
    assert error_of(text) == f"header: the file is empty {NEED}"


def test_consecutive_duplicate_message() -> None:
    rows = [ROWS[0], ROWS[1], [*ROWS[1][:3], 0.0, 0.0, 0.0], ROWS[2]]
    assert error_of(csv_text(rows)) == (
        "row 4: same position as row 3 (consecutive duplicate point)"
    )


def test_consecutive_duplicate_message_across_a_blank_line() -> None:
    lines = csv_text().splitlines()
    text = "\n".join([lines[0], lines[1], "", lines[1], lines[2]]) + "\n"
    assert error_of(text) == "row 4: same position as row 2 (consecutive duplicate point)"


def test_error_is_a_value_error() -> None:
    with pytest.raises(ValueError, match=r"^row 2, column x: 'q' is not a number$"):
        parse_ur_poses_csv(HEADER + "\nq,0,0,0,0,0\n")


def test_read_missing_file_raises_file_not_found(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        read_ur_poses_csv(tmp_path / "missing.csv")


def test_read_non_utf8_file(tmp_path: Path) -> None:
    path = tmp_path / "latin1.csv"
    path.write_bytes("x,y,z,rx,ry,rz\n1,2,3,0,0,0 # \xb0\n".encode("latin-1"))
    with pytest.raises(CsvFormatError, match=r"latin1\.csv: not a UTF-8 text file"):
        read_ur_poses_csv(path)


# --------------------------------------------------------------------------------------------
# write_trajectory_csv


@pytest.fixture(scope="module")
def trajectory() -> Trajectory:
    p, q = pq_from_ur_pose_mm(np.array(ROWS))
    return plan_trajectory(PlannerInput(p_base_m=p, q_base_tcp=q, v_max_m_per_s=0.05, rate_hz=20))


@pytest.mark.parametrize(
    "n", [1, 2, CSV_CHUNK_ROWS - 1, CSV_CHUNK_ROWS, CSV_CHUNK_ROWS + 1, 2 * CSV_CHUNK_ROWS + 7]
)
def test_csv_text_is_what_savetxt_writes(trajectory: Trajectory, n: int) -> None:
    """Formatted a chunk of rows at a time, the text is np.savetxt's, on either side of a
    chunk's end."""
    traj = trajectory.resample(np.linspace(0.0, trajectory.duration_s, n))
    out = io.StringIO()
    out.write(",".join(TRAJECTORY_COLUMNS) + "\n")
    fmt = ["%.6f"] + ["%.6f"] * 3 + ["%.9f"] * 3 + ["%.12f"] * 4 + ["%.6f"] * 2
    np.savetxt(out, trajectory_table_mm(traj), delimiter=",", fmt=fmt)
    assert trajectory_csv_text(traj) == out.getvalue()


def test_write_header_and_values(tmp_path: Path, trajectory: Trajectory) -> None:
    out = tmp_path / "traj.csv"
    write_trajectory_csv(out, trajectory)
    text = out.read_text(encoding="utf-8")
    assert text.splitlines()[0] == ",".join(TRAJECTORY_COLUMNS)
    assert text.splitlines()[0] == "t,x,y,z,rx,ry,rz,qw,qx,qy,qz,s,v"
    assert text.endswith("\n")
    data = np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1)
    assert data.shape == (trajectory.n_samples, 13)
    np.testing.assert_allclose(data, trajectory_table_mm(trajectory), rtol=0, atol=1e-6)
    # Units: mm and mm/s in the file, m and m/s in the trajectory.
    np.testing.assert_allclose(data[:, 1:4], trajectory.p_base_m * 1e3, atol=1e-6)
    np.testing.assert_allclose(data[:, 11], trajectory.s_m * 1e3, atol=1e-6)
    np.testing.assert_allclose(data[:, 12], trajectory.v_m_per_s * 1e3, atol=1e-6)
    np.testing.assert_allclose(data[0, 1:4], ROWS[0][:3], atol=1e-6)
    np.testing.assert_allclose(data[-1, 1:4], ROWS[-1][:3], atol=1e-6)
    assert sorted(os.listdir(tmp_path)) == ["traj.csv"]


def test_write_replaces_an_existing_file(tmp_path: Path, trajectory: Trajectory) -> None:
    out = tmp_path / "traj.csv"
    out.write_text("old\n", encoding="utf-8")
    write_trajectory_csv(out, trajectory)
    assert out.read_text(encoding="utf-8").startswith("t,x,y,z,")
    assert sorted(os.listdir(tmp_path)) == ["traj.csv"]


def test_write_to_a_relative_path(
    tmp_path: Path, trajectory: Trajectory, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    write_trajectory_csv("traj.csv", trajectory)
    assert sorted(os.listdir(tmp_path)) == ["traj.csv"]


def _failing_fdopen(exc: BaseException) -> Any:
    """``os.fdopen`` whose file takes half of what it is given, then fails with ``exc``."""
    real = os.fdopen

    class HalfWritten:
        def __init__(self, fh: Any) -> None:
            self.fh = fh

        def __enter__(self) -> HalfWritten:
            return self

        def __exit__(self, *exc_info: object) -> None:
            self.fh.close()

        def write(self, text: str) -> int:
            self.fh.write(text[: len(text) // 2])  # half a table reaches the file first
            self.fh.flush()
            raise exc

    def fdopen(fd: int, *args: Any, **kwargs: Any) -> HalfWritten:
        return HalfWritten(real(fd, *args, **kwargs))

    return fdopen


@pytest.mark.parametrize(
    "exc", [OSError(28, "No space left on device"), KeyboardInterrupt()], ids=repr
)
def test_failed_write_leaves_no_file(
    tmp_path: Path, trajectory: Trajectory, monkeypatch: pytest.MonkeyPatch, exc: BaseException
) -> None:
    monkeypatch.setattr(pose_csv.os, "fdopen", _failing_fdopen(exc))
    out = tmp_path / "traj.csv"
    with pytest.raises(type(exc)):
        write_trajectory_csv(out, trajectory)
    assert not out.exists()
    assert os.listdir(tmp_path) == []  # no .traj.csv.* temp file either


def test_failed_write_leaves_an_existing_file_unchanged(
    tmp_path: Path, trajectory: Trajectory, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "traj.csv"
    out.write_bytes(b"t,x\n0,1\n")
    monkeypatch.setattr(pose_csv.os, "fdopen", _failing_fdopen(RuntimeError("boom")))
    with pytest.raises(RuntimeError, match="boom"):
        write_trajectory_csv(out, trajectory)
    assert out.read_bytes() == b"t,x\n0,1\n"
    assert os.listdir(tmp_path) == ["traj.csv"]


def test_failed_rename_leaves_no_temp_file(
    tmp_path: Path, trajectory: Trajectory, monkeypatch: pytest.MonkeyPatch
) -> None:
    def replace(src: Any, dst: Any) -> None:
        raise PermissionError(13, "Permission denied", str(dst))

    monkeypatch.setattr(pose_csv.os, "replace", replace)
    out = tmp_path / "traj.csv"
    with pytest.raises(PermissionError):
        write_trajectory_csv(out, trajectory)
    monkeypatch.undo()
    assert os.listdir(tmp_path) == []


def test_write_into_a_missing_directory_fails_cleanly(
    tmp_path: Path, trajectory: Trajectory
) -> None:
    with pytest.raises(FileNotFoundError):
        write_trajectory_csv(tmp_path / "missing" / "traj.csv", trajectory)
    assert os.listdir(tmp_path) == []
