"""Tests for ``polishcell plan``: taught poses (CSV, mm/rad) → sampled trajectory (CSV).

Most runs call :func:`app.cli.main` in-process; two go through the installed console script
and ``python -m app.cli.main`` to prove the entry point and its exit status.
"""

from __future__ import annotations

import io
import math
import os
import re
import shutil
import subprocess
import sys
import warnings
from collections.abc import Callable, Sequence
from contextlib import redirect_stderr, redirect_stdout
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
from scipy.spatial.transform import Rotation

from app.cli.main import main

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
TABLES = {name: FIXTURES / f"paper-{name}.csv" for name in ("table1", "table2", "table3")}
REPO = Path(__file__).resolve().parents[2]

HEADER = "t,x,y,z,rx,ry,rz,qw,qx,qy,qz,s,v"
SUMMARY = re.compile(
    r"^planned (?P<points>\d+) points: length (?P<length>[\d.]+) mm, "
    r"duration (?P<duration>[\d.]+) s, (?P<samples>\d+) samples at (?P<rate>[\d.e+]+) Hz, "
    r"v_max (?P<vmax>[\d.]+) mm/s -> (?P<out>.+)$"
)

FloatArray = npt.NDArray[np.float64]


# --------------------------------------------------------------------------------------------
# helpers


@dataclass(frozen=True)
class Run:
    code: int
    stdout: str
    stderr: str
    output: Path

    @property
    def stderr_lines(self) -> list[str]:
        return self.stderr.splitlines()

    @property
    def summary(self) -> dict[str, float]:
        m = SUMMARY.match(self.stderr_lines[0])
        assert m, f"no summary line in {self.stderr!r}"
        return {k: float(v) for k, v in m.groupdict().items() if k != "out"}

    @property
    def warning_codes(self) -> list[str]:
        return [
            line.split(":")[1].strip()
            for line in self.stderr_lines[1:]
            if line.startswith("warning: ")
        ]

    @property
    def table(self) -> FloatArray:
        text = self.output.read_text(encoding="utf-8")
        assert text.splitlines()[0] == HEADER
        data = np.loadtxt(io.StringIO(text), delimiter=",", skiprows=1, ndmin=2)
        assert data.shape[1] == 13
        return data


def _exit_code(exc: SystemExit) -> int:
    assert isinstance(exc.code, int)
    return exc.code


def run_cli(args: Sequence[str], output: Path) -> Run:
    """``polishcell plan ARGS -o OUTPUT`` in-process, stdout and stderr captured."""
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        try:
            code = main(["plan", *args, "-o", str(output)])
        except SystemExit as exc:
            code = _exit_code(exc)
    return Run(code, out.getvalue(), err.getvalue(), output)


def run_cli_capsys(args: Sequence[str], output: Path, capsys: pytest.CaptureFixture[str]) -> Run:
    capsys.readouterr()
    try:
        code = main(["plan", *args, "-o", str(output)])
    except SystemExit as exc:
        code = _exit_code(exc)
    cap = capsys.readouterr()
    return Run(code, cap.out, cap.err, output)


def taught(name: str) -> FloatArray:
    return np.loadtxt(TABLES[name], delimiter=",", skiprows=1)


def rotation_angle(rv_a: npt.ArrayLike, rv_b: npt.ArrayLike) -> FloatArray:
    """Angle of the rotation between rotation vectors (sign- and 2π-invariant), rad."""
    ra, rb = Rotation.from_rotvec(rv_a), Rotation.from_rotvec(rv_b)
    return np.asarray((ra.inv() * rb).magnitude())


def quat_wxyz_to_rotation(q: FloatArray) -> Rotation:
    return Rotation.from_quat(q[..., [1, 2, 3, 0]])


class Cache:
    """Runs of the CLI on the fixtures, shared across tests (each plan takes ~0.3 s)."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.runs: dict[tuple[str, ...], Run] = {}

    def __call__(self, table: str, *args: str) -> Run:
        key = (table, *args)
        if key not in self.runs:
            out = self.root / f"out{len(self.runs)}.csv"
            run = run_cli([str(TABLES[table]), *args], out)
            assert run.code == 0, run.stderr
            self.runs[key] = run
        return self.runs[key]


@pytest.fixture(scope="module")
def plan(tmp_path_factory: pytest.TempPathFactory) -> Cache:
    return Cache(tmp_path_factory.mktemp("plans"))


# --------------------------------------------------------------------------------------------
# happy path on the paper's tables

HAPPY = [("table1", "50"), ("table2", "65"), ("table3", "40")]


@pytest.mark.parametrize(("table", "vmax"), HAPPY)
def test_happy_path_output_columns_and_summary(plan: Cache, table: str, vmax: str) -> None:
    run = plan(table, "--vmax", vmax)
    assert run.code == 0
    assert run.stdout == ""
    assert run.output.read_text(encoding="utf-8").splitlines()[0] == HEADER
    summary = run.summary
    assert summary["points"] == taught(table).shape[0]
    assert summary["rate"] == 500
    assert summary["vmax"] == pytest.approx(float(vmax), abs=0.05)
    data = run.table
    assert data.shape[0] == summary["samples"]
    # Every line after the summary is a warning.
    assert all(line.startswith("warning: ") for line in run.stderr_lines[1:])


@pytest.mark.parametrize(("table", "vmax"), HAPPY)
def test_happy_path_starts_and_ends_at_the_taught_poses(plan: Cache, table: str, vmax: str) -> None:
    data = plan(table, "--vmax", vmax).table
    poses = taught(table)
    np.testing.assert_allclose(data[0, 1:4], poses[0, :3], rtol=0, atol=1e-6)
    np.testing.assert_allclose(data[-1, 1:4], poses[-1, :3], rtol=0, atol=1e-6)
    assert rotation_angle(data[0, 4:7], poses[0, 3:]) < 1e-6
    assert rotation_angle(data[-1, 4:7], poses[-1, 3:]) < 1e-6
    # The quaternion columns say the same at both ends.
    q_ends = quat_wxyz_to_rotation(data[[0, -1], 7:11])
    taught_ends = Rotation.from_rotvec(poses[[0, -1], 3:])
    assert np.all((taught_ends.inv() * q_ends).magnitude() < 1e-6)


@pytest.mark.parametrize(("table", "vmax"), HAPPY)
def test_happy_path_time_arc_length_and_speed(plan: Cache, table: str, vmax: str) -> None:
    run = plan(table, "--vmax", vmax)
    data, summary = run.table, run.summary
    t, p, s, v = data[:, 0], data[:, 1:4], data[:, 11], data[:, 12]

    assert t[0] == 0.0
    assert np.all(np.diff(t) > 0)
    np.testing.assert_allclose(np.diff(t), 1 / 500, rtol=0, atol=1e-6)
    # The grid reaches the end of the motion and stops within one step past it.
    assert summary["duration"] - 1e-3 <= t[-1] < summary["duration"] + 1 / 500 + 1e-3

    assert s[0] == 0.0
    assert np.all(np.diff(s) >= 0)
    assert s[-1] == pytest.approx(summary["length"], abs=0.05 + 1e-9)

    assert np.all(v >= 0)
    assert v[0] == 0.0
    assert v[-1] == 0.0
    assert v.max() == pytest.approx(float(vmax), rel=5e-3)
    # v is ds/dt (trapezoid rule at 500 Hz is far better than 0.01 mm/s here).
    np.testing.assert_allclose(np.diff(s) / np.diff(t), 0.5 * (v[1:] + v[:-1]), atol=0.01)

    # s is the arc length of the written positions: every step moves |Δp| = Δs.
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    np.testing.assert_allclose(step, np.diff(s), rtol=0, atol=1e-3)
    assert step.sum() == pytest.approx(s[-1], rel=1e-5)


@pytest.mark.parametrize(("table", "vmax"), HAPPY)
def test_happy_path_orientation_columns(plan: Cache, table: str, vmax: str) -> None:
    data = plan(table, "--vmax", vmax).table
    rv, q = data[:, 4:7], data[:, 7:11]
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, rtol=0, atol=1e-9)
    # Hemisphere-continuous: neighbouring quaternions never flip sign.
    assert np.all(np.sum(q[1:] * q[:-1], axis=1) > 0)
    # The rotation vector and quaternion columns describe the same rotation on every row.
    mismatch = (Rotation.from_rotvec(rv).inv() * quat_wxyz_to_rotation(q)).magnitude()
    assert mismatch.max() < 1e-6
    # Rotation vectors as the pendant shows them: angle in [0, π].
    assert np.linalg.norm(rv, axis=1).max() <= math.pi + 1e-6


@pytest.mark.parametrize(("table", "vmax"), HAPPY)
def test_interpolated_path_passes_through_every_taught_pose(
    plan: Cache, table: str, vmax: str
) -> None:
    data = plan(table, "--vmax", vmax).table
    poses = taught(table)
    dist = np.linalg.norm(data[None, :, 1:4] - poses[:, None, :3], axis=2)
    nearest = dist.argmin(axis=1)
    # At 500 Hz a sample is never more than v·dt/2 ≤ 0.065 mm from any point of the path.
    assert dist.min(axis=1).max() < float(vmax) / 500 / 2 + 1e-3
    assert np.all(np.diff(nearest) > 0), "taught points must be visited in order"
    # With --spin fixed the taught orientations are kept (within what one sample turns).
    assert rotation_angle(poses[:, 3:], data[nearest, 4:7]).max() < 5e-3


def test_default_vmax_is_50_mm_per_s(plan: Cache) -> None:
    run = plan("table1")
    assert run.summary["vmax"] == 50.0
    assert run.table[:, 12].max() == pytest.approx(50.0, rel=5e-3)


def test_duration_sets_the_last_time(plan: Cache) -> None:
    run = plan("table1", "--duration", "40")
    data, summary = run.table, run.summary
    assert summary["duration"] == pytest.approx(40.0, abs=1e-3)
    assert data[-1, 0] == pytest.approx(40.0, abs=1e-6)
    assert data.shape[0] == summary["samples"] == 40 * 500 + 1
    # The speed follows from the length: S = v (2·T − t_acc − t_dec) / 2.
    length = plan("table1").summary["length"]
    expected_v = 2 * length / (2 * 40.0 - 1.0 - 1.0)
    assert data[:, 12].max() == pytest.approx(expected_v, rel=5e-3)
    np.testing.assert_allclose(data[-1, 1:4], taught("table1")[-1, :3], rtol=0, atol=1e-6)


def test_rate_125_gives_8_ms_steps(plan: Cache) -> None:
    run = plan("table1", "--rate", "125")
    data, summary = run.table, run.summary
    assert summary["rate"] == 125
    np.testing.assert_allclose(np.diff(data[:, 0]), 0.008, rtol=0, atol=1e-9)
    assert data.shape[0] == summary["samples"] == math.ceil(summary["duration"] * 125 - 1e-6) + 1
    # Same motion as at 500 Hz, only sampled more coarsely.
    coarse = plan("table1").table[::4]
    n = min(coarse.shape[0], data.shape[0])
    assert n >= data.shape[0] - 1
    np.testing.assert_allclose(data[:n, [0, 11, 12]], coarse[:n, [0, 11, 12]], atol=1e-6)
    np.testing.assert_allclose(data[:n, 1:4], coarse[:n, 1:4], atol=1e-6)


def test_ramp_times_change_the_profile(plan: Cache) -> None:
    base, ramps = plan("table1"), plan("table1", "--t-acc", "3", "--t-dec", "2")
    assert ramps.summary["length"] == base.summary["length"]
    # T = S / v + (t_acc + t_dec) / 2.
    length = base.summary["length"]
    assert ramps.summary["duration"] == pytest.approx(length / 50 + 2.5, abs=2e-3)
    t, v = ramps.table[:, 0], ramps.table[:, 12]
    assert v[t < 2.9].max() < 50.0
    assert v[(t > 1.0) & (t < 2.0)].max() < v[(t > 2.0) & (t < 2.9)].max()
    assert v[(t > 3.0) & (t < t[-1] - 2.0)].min() == pytest.approx(50.0, rel=1e-6)


@pytest.mark.parametrize("vmax", ["20", "47", "50"])
def test_back_and_forth_stroke_is_refused_by_point(tmp_path: Path, vmax: str) -> None:
    """A stroke A → B → A stops at B and turns back: no constant-speed profile can run it.

    It must be refused with the taught point and what to do, never sampled: a naive inverse of
    the arc length divides by the zero speed at B and makes a sample jump or go NaN.
    """
    points = tmp_path / "stroke.csv"
    points.write_text(
        "x,y,z,rx,ry,rz\n-700,0,200,3.1,0,0\n-600,0,200,3.1,0,0\n-700,0,200,3.1,0,0\n",
        encoding="utf-8",
    )
    out = tmp_path / "out.csv"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        run = run_cli([str(points), "--vmax", vmax], out)
    assert run.code == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1
    assert "turns back at taught point 2" in lines[0]  # B, counted from 1
    assert "stroke" in lines[0]
    assert not out.exists()
    assert [str(w.message) for w in caught] == []


# --------------------------------------------------------------------------------------------
# warnings


def test_table3_warns_orientation_jump(plan: Cache) -> None:
    run = plan("table3")
    assert "orientation_jump" in run.warning_codes
    jumps = [line for line in run.stderr_lines if line.startswith("warning: orientation_jump:")]
    # P4 as printed is ~172° from P3 and ~177° from P5 (see the fixture README; the paper
    # counts from P0, the messages from 1).
    assert any("points 4 and 5" in line and "172." in line for line in jumps)
    assert any("points 5 and 6" in line and "177." in line for line in jumps)


def test_table1_interpolate_warns_curve_excursion(plan: Cache) -> None:
    run = plan("table1")
    assert "curve_excursion" in run.warning_codes
    assert "orientation_jump" not in run.warning_codes  # P2 → P3 is a sign flip, not a jump
    assert run.summary["points"] == 9


def test_warning_lines_are_one_per_warning(plan: Cache) -> None:
    run = plan("table3")
    lines = run.stderr_lines
    assert SUMMARY.match(lines[0])
    assert len(lines) == 1 + len(run.warning_codes)
    assert run.warning_codes.count("orientation_jump") == 2


# --------------------------------------------------------------------------------------------
# each option value runs and changes the output


def test_fit_composite_differs_and_still_interpolates(plan: Cache) -> None:
    base, comp = plan("table1"), plan("table1", "--fit", "composite")
    assert comp.summary["samples"] != base.summary["samples"]
    assert comp.summary["length"] < base.summary["length"]  # no 270 mm swing
    data, poses = comp.table, taught("table1")
    dist = np.linalg.norm(data[None, :, 1:4] - poses[:, None, :3], axis=2)
    assert dist.min(axis=1).max() < 50 / 500 / 2 + 1e-3
    np.testing.assert_allclose(data[-1, 1:4], poses[-1, :3], rtol=0, atol=1e-6)


def test_fit_approximate_degree_5_differs(plan: Cache) -> None:
    base, approx = plan("table1"), plan("table1", "--fit", "approximate", "--degree", "5")
    assert approx.summary["length"] != base.summary["length"]
    data, poses = approx.table, taught("table1")
    assert data.shape != base.table.shape
    # A least-squares curve keeps its end points but misses inner ones.
    np.testing.assert_allclose(data[[0, -1], 1:4], poses[[0, -1], :3], rtol=0, atol=1e-6)
    assert "fit_deviation" in approx.warning_codes
    # A different degree is a different curve.
    other = plan("table1", "--fit", "approximate", "--degree", "7")
    assert other.summary["length"] != approx.summary["length"]


def test_timing_quintic_differs_in_position_not_in_profile(plan: Cache) -> None:
    base, quintic = plan("table1").table, plan("table1", "--timing", "quintic").table
    assert quintic.shape == base.shape
    # Same hexic profile in s, t …
    np.testing.assert_allclose(quintic[:, [0, 11, 12]], base[:, [0, 11, 12]], atol=1e-6)
    # … but the quintic u(s) puts the tool elsewhere between the ends.
    assert np.abs(quintic[:, 1:4] - base[:, 1:4]).max() > 1.0


@pytest.mark.parametrize("table", ["table1", "table2"])
def test_timing_quintic_still_starts_and_ends_at_the_taught_points(plan: Cache, table: str) -> None:
    """The robot stands at the first taught point: sample 0 must be there, not a fit away."""
    data, poses = plan(table, "--timing", "quintic").table, taught(table)
    np.testing.assert_allclose(data[[0, -1], 1:4], poses[[0, -1], :3], rtol=0, atol=1e-3)


def test_spin_free_changes_orientation_only(plan: Cache) -> None:
    base, free = plan("table1").table, plan("table1", "--spin", "free").table
    assert free.shape == base.shape
    np.testing.assert_allclose(free[:, 1:4], base[:, 1:4], atol=1e-6)
    angle = rotation_angle(free[:, 4:7], base[:, 4:7])
    assert angle.max() > 0.05
    # Only the spin about the tool axis is free: the tool z axis stays where it was taught.
    z_free = Rotation.from_rotvec(free[[0, -1], 4:7]).apply([0.0, 0.0, 1.0])
    z_taught = Rotation.from_rotvec(taught("table1")[[0, -1], 3:]).apply([0.0, 0.0, 1.0])
    np.testing.assert_allclose(z_free, z_taught, atol=1e-6)
    q = free[:, 7:11]
    assert np.all(np.sum(q[1:] * q[:-1], axis=1) > 0)


# --------------------------------------------------------------------------------------------
# bad input: exit 2, one line on stderr naming the row / option, no output file

TABLE1_LINES = TABLES["table1"].read_text(encoding="utf-8").splitlines(keepends=True)


def _lines(mutate: Callable[[list[str]], list[str]]) -> Callable[[], str]:
    return lambda: "".join(mutate(list(TABLE1_LINES)))


def _replace_cell(line_no: int, column: int, value: str) -> Callable[[], str]:
    """Table 1 with the cell of a file line (header = 1) and column index replaced."""

    def mutate(lines: list[str]) -> list[str]:
        cells = lines[line_no - 1].rstrip("\n").split(",")
        cells[column] = value
        lines[line_no - 1] = ",".join(cells) + "\n"
        return lines

    return _lines(mutate)


def _drop_column(name: str) -> Callable[[], str]:
    def mutate(lines: list[str]) -> list[str]:
        i = lines[0].strip().split(",").index(name)
        out = []
        for line in lines:
            cells = line.rstrip("\n").split(",")
            del cells[i]
            out.append(",".join(cells) + "\n")
        return out

    return _lines(mutate)


# (id, CSV text, words the message must contain)
BAD_CSV: list[tuple[str, Callable[[], str], list[str]]] = [
    ("one_point", _lines(lambda ls: ls[:2]), ["points", "at least 2", "got 1"]),
    ("header_only", _lines(lambda ls: ls[:1]), ["points", "at least 2", "got 0"]),
    ("nan", _replace_cell(3, 0, "nan"), ["row 3", "column x", "'nan'", "not finite"]),
    ("inf", _replace_cell(5, 5, "inf"), ["row 5", "column rz", "'inf'", "not finite"]),
    ("minus_inf", _replace_cell(4, 2, "-inf"), ["row 4", "column z", "not finite"]),
    ("not_a_number", _replace_cell(4, 1, "abc"), ["row 4", "column y", "'abc'", "not a number"]),
    ("empty_cell", _replace_cell(6, 4, ""), ["row 6", "column ry", "missing value"]),
    ("short_row", _lines(lambda ls: [*ls[:3], "1,2,3\n", *ls[3:]]), ["row 4", "column rx"]),
    ("missing_rz", _drop_column("rz"), ["header", "rz", "missing column"]),
    ("missing_x", _drop_column("x"), ["header", "x", "missing column"]),
    (
        "duplicate_row",
        _lines(lambda ls: [*ls[:3], ls[2], *ls[3:]]),
        ["row 4", "row 3", "duplicate"],
    ),
    ("empty_file", lambda: "", ["empty"]),
    ("blank_file", lambda: "\n \n\n", ["empty"]),
]


def _assert_one_line_error(run: Run, words: Sequence[str]) -> str:
    assert run.code == 2, run.stderr
    assert run.stdout == ""
    assert run.stderr.endswith("\n")
    lines = run.stderr.splitlines()
    assert len(lines) == 1, run.stderr
    line = lines[0]
    assert line.startswith("polishcell plan: error: ")
    for word in words:
        assert word in line, f"{word!r} not in {line!r}"
    return line


@pytest.mark.parametrize(("text", "words"), [c[1:] for c in BAD_CSV], ids=[c[0] for c in BAD_CSV])
def test_bad_csv_exits_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: Callable[[], str], words: list[str]
) -> None:
    points = tmp_path / "points.csv"
    points.write_text(text(), encoding="utf-8")
    out = tmp_path / "out.csv"
    run = run_cli_capsys([str(points)], out, capsys)
    _assert_one_line_error(run, words)
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["points.csv"]


BAD_OPTIONS: list[tuple[str, list[str], list[str]]] = [
    ("vmax_zero", ["--vmax", "0"], ["--vmax", "positive"]),
    ("vmax_negative", ["--vmax", "-5"], ["--vmax", "positive"]),
    ("vmax_nan", ["--vmax", "nan"], ["--vmax"]),
    ("vmax_inf", ["--vmax", "inf"], ["--vmax"]),
    ("vmax_not_a_number", ["--vmax", "abc"], ["--vmax", "'abc'"]),
    ("rate_zero", ["--rate", "0"], ["--rate", "positive"]),
    ("rate_negative", ["--rate", "-125"], ["--rate", "positive"]),
    ("duration_zero", ["--duration", "0"], ["--duration", "positive"]),
    ("t_acc_zero", ["--t-acc", "0"], ["--t-acc", "positive"]),
    ("t_dec_negative", ["--t-dec", "-1"], ["--t-dec", "positive"]),
    ("vmax_and_duration", ["--vmax", "10", "--duration", "50"], ["--vmax", "--duration"]),
    ("degree_too_large", ["--fit", "approximate", "--degree", "9"], ["--degree", "9", "10"]),
    ("degree_zero", ["--fit", "approximate", "--degree", "0"], ["--degree"]),
    ("degree_without_approximate", ["--degree", "3"], ["--degree", "approximate"]),
    ("fit_unknown", ["--fit", "bspline"], ["--fit", "'bspline'"]),
    ("too_many_samples", ["--rate", "1e9"], ["--rate", "samples"]),
    # Infeasible timing: the ramps do not fit into the duration …
    ("ramps_exceed_duration", ["--duration", "1.5"], ["--duration", "--t-acc"]),
    # … or a 1682 mm path is too short to reach 100 mm/s within two 20 s ramps (needs 2000 mm).
    (
        "too_short_for_vmax",
        ["--vmax", "100", "--t-acc", "20", "--t-dec", "20"],
        ["--vmax", "too short"],
    ),
]


@pytest.mark.parametrize(
    ("options", "words"), [c[1:] for c in BAD_OPTIONS], ids=[c[0] for c in BAD_OPTIONS]
)
def test_bad_option_exits_2_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], options: list[str], words: list[str]
) -> None:
    out = tmp_path / "out.csv"
    run = run_cli_capsys([str(TABLES["table1"]), *options], out, capsys)
    _assert_one_line_error(run, words)
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_too_short_message_speaks_the_command_line_units(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The user gave mm/s and --vmax; the message must not switch to m/s and v_max_m_per_s."""
    out = tmp_path / "out.csv"
    run = run_cli_capsys(
        [str(TABLES["table1"]), "--vmax", "100", "--t-acc", "20", "--t-dec", "20"], out, capsys
    )
    line = _assert_one_line_error(run, ["--vmax"])
    assert "_m_per_s" not in line and "t_acc_s" not in line
    assert "m/s" in line  # units are stated with every number


def test_missing_points_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out.csv"
    missing = tmp_path / "nowhere.csv"
    run = run_cli_capsys([str(missing)], out, capsys)
    _assert_one_line_error(run, ["nowhere.csv", "no such file"])
    assert not out.exists()


def test_absurd_sample_count_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A typo in --rate or --duration must not try to allocate billions of samples."""
    out = tmp_path / "out.csv"
    run = run_cli_capsys([str(TABLES["table1"]), "--duration", "1e6", "--rate", "1e6"], out, capsys)
    _assert_one_line_error(run, ["--rate", "samples"])
    assert not out.exists()


def test_output_directory_missing(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "no" / "such" / "out.csv"
    run = run_cli_capsys([str(TABLES["table1"])], out, capsys)
    _assert_one_line_error(run, ["-o"])
    assert not out.parent.exists()


def test_points_path_is_a_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    folder = tmp_path / "teach"
    folder.mkdir()
    out = tmp_path / "out.csv"
    run = run_cli_capsys([str(folder)], out, capsys)
    _assert_one_line_error(run, ["teach"])
    assert not out.exists()


def test_output_path_is_a_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "out.csv"
    out.mkdir()
    run = run_cli_capsys([str(TABLES["table1"])], out, capsys)
    _assert_one_line_error(run, ["-o"])
    assert out.is_dir() and list(out.iterdir()) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv"]


def test_not_utf8_points_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    points = tmp_path / "points.csv"
    points.write_bytes(TABLES["table1"].read_bytes() + b"\xff\xfe\x00\n")
    out = tmp_path / "out.csv"
    run = run_cli_capsys([str(points)], out, capsys)
    _assert_one_line_error(run, ["points.csv", "UTF-8"])
    assert not out.exists()


@pytest.mark.parametrize(
    ("make_points", "options"),
    [
        ("nan", []),
        ("duplicate_row", []),
        ("table1", ["--vmax", "-1"]),
        ("table1", ["--duration", "1.5"]),
        ("table1", ["--vmax", "10", "--duration", "50"]),
    ],
)
def test_bad_input_leaves_an_existing_output_unchanged(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], make_points: str, options: list[str]
) -> None:
    if make_points == "table1":
        points = TABLES["table1"]
    else:
        points = tmp_path / "points.csv"
        text = {c[0]: c[1] for c in BAD_CSV}[make_points]
        points.write_text(text(), encoding="utf-8")
    out = tmp_path / "out.csv"
    out.write_bytes(b"previous,run\n1,2\n")
    before = out.stat()
    run = run_cli_capsys([str(points), *options], out, capsys)
    assert run.code == 2
    assert len(run.stderr.splitlines()) == 1
    assert out.read_bytes() == b"previous,run\n1,2\n"
    assert out.stat().st_mtime_ns == before.st_mtime_ns
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        {"out.csv", *(["points.csv"] if points.parent == tmp_path else [])}
    )


def test_success_replaces_an_existing_output(tmp_path: Path) -> None:
    out = tmp_path / "out.csv"
    out.write_text("stale\n", encoding="utf-8")
    points = tmp_path / "two.csv"
    points.write_text("".join(TABLE1_LINES[:3]), encoding="utf-8")
    run = run_cli([str(points), "--rate", "50"], out)
    assert run.code == 0, run.stderr
    assert run.table.shape[0] == run.summary["samples"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv", "two.csv"]


# --------------------------------------------------------------------------------------------
# the installed entry points


def _console_script() -> str:
    found = shutil.which("polishcell", path=os.path.dirname(sys.executable))
    if found is None:
        pytest.fail(f"console script polishcell not installed next to {sys.executable}")
    return found


def test_console_script_plans(tmp_path: Path) -> None:
    out = tmp_path / "out.csv"
    proc = subprocess.run(
        [_console_script(), "plan", str(TABLES["table2"]), "--rate", "100", "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout == ""
    run = Run(proc.returncode, proc.stdout, proc.stderr, out)
    assert run.summary["points"] == 8
    data = run.table
    assert data.shape[0] == run.summary["samples"]
    np.testing.assert_allclose(data[-1, 1:4], taught("table2")[-1, :3], atol=1e-6)


@pytest.mark.parametrize("how", ["console_script", "python_m"])
def test_entry_point_exits_2_on_bad_input(tmp_path: Path, how: str) -> None:
    points = tmp_path / "points.csv"
    points.write_text(_replace_cell(3, 0, "nan")(), encoding="utf-8")
    out = tmp_path / "out.csv"
    cmd = [_console_script()] if how == "console_script" else [sys.executable, "-m", "app.cli.main"]
    proc = subprocess.run(
        [*cmd, "plan", str(points), "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
        cwd=REPO,
    )
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert "row 3" in lines[0] and "column x" in lines[0]
    assert not out.exists()


def test_console_script_option_conflict_exits_2(tmp_path: Path) -> None:
    out = tmp_path / "out.csv"
    proc = subprocess.run(
        [
            _console_script(),
            "plan",
            str(TABLES["table1"]),
            "--vmax",
            "10",
            "--duration",
            "5",
            "-o",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 2
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert "--vmax" in lines[0] and "--duration" in lines[0]
    assert not out.exists()
