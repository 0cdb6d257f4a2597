"""Tests for ``polishcell calibrate-payload``: readings CSV in, a ``[payload]`` table out."""

from __future__ import annotations

import argparse
import math
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose
from scipy.spatial.transform import Rotation

from app.cli import calibrate as calibrate_command
from app.cli.errors import UsageError
from app.config.cell import load_cell_config
from core.gravity import Payload, wrench_sensor_from_payload

HEADER = "rx,ry,rz,fx,fy,fz,tx,ty,tz"
TRUTH = Payload(
    mass_kg=1.35,
    com_sensor_m=np.array([0.004, -0.002, 0.072]),
    force_bias_n=np.array([2.5, -1.0, 4.0]),
    torque_bias_nm=np.array([0.05, 0.12, -0.03]),
)


def cli(argv: list[str]) -> int:
    """What ``app.cli.main`` does for this subcommand: UsageError → one line, exit 2."""
    parser = argparse.ArgumentParser(prog="polishcell")
    sub = parser.add_subparsers(dest="command", required=True)
    calibrate_command.add_parser(sub)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except UsageError as exc:
        print(f"polishcell {args.command}: error: {exc}", file=sys.stderr)
        return 2


def write_readings(
    path: Path, rotations: Rotation, payload: Payload = TRUTH, seed: int = 0, noise: float = 1.0
) -> Path:
    rng = np.random.default_rng(seed)
    w = wrench_sensor_from_payload(payload, rotations.as_matrix())
    w = w + noise * rng.normal(0.0, 1.0, w.shape) * np.array([0.1] * 3 + [0.003] * 3)
    rotvecs = rotations.as_rotvec()
    lines = [HEADER] + [
        ",".join(f"{v:.6f}" for v in (*r, *wrench)) for r, wrench in zip(rotvecs, w, strict=True)
    ]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_synthetic_readings_give_the_truth_as_a_payload_table(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    csv = write_readings(tmp_path / "r.csv", Rotation.random(12, random_state=5), seed=5)
    rc = cli(["calibrate-payload", f"--readings={csv}"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    table = tomllib.loads(out)["payload"]
    assert set(table) == {"mass_kg", "com_mm", "force_bias_n", "torque_bias_nm"}
    assert table["mass_kg"] == pytest.approx(TRUTH.mass_kg, abs=0.02)
    assert_allclose(table["com_mm"], TRUTH.com_sensor_m * 1000, atol=2.0)
    assert_allclose(table["force_bias_n"], TRUTH.force_bias_n, atol=0.15)
    assert_allclose(table["torque_bias_nm"], TRUTH.torque_bias_nm, atol=0.01)
    assert "# 12 readings at 12 distinct orientations" in out
    assert "residual rms" in out
    assert err.startswith("fitted mass 1.3")
    assert err.count("\n") == 1


def test_the_printed_table_pastes_into_a_cell_file(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    csv = write_readings(tmp_path / "r.csv", Rotation.random(8, random_state=9), noise=0.0)
    assert cli(["calibrate-payload", f"--readings={csv}"]) == 0
    out = capsys.readouterr().out
    spec = load_cell_config(text='[robot]\nkind = "sim"\n[sensor]\nkind = "sim"\n' + out)
    assert spec.payload.mass_kg == pytest.approx(TRUTH.mass_kg, abs=1e-4)
    assert_allclose(spec.payload.com_sensor_m, TRUTH.com_sensor_m, atol=1e-5)


def test_the_configured_payload_is_shown_beside_the_fit(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    csv = write_readings(tmp_path / "r.csv", Rotation.random(6, random_state=1))
    assert cli(["calibrate-payload", f"--readings={csv}", "--config=sim"]) == 0
    out = capsys.readouterr().out
    assert "# the cell file has: mass 0.600 kg, centre of mass [0.0, 0.0, 60.0] mm" in out


def test_columns_in_any_order_with_extras_and_comments(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    rotations = Rotation.random(5, random_state=2)
    w = wrench_sensor_from_payload(TRUTH, rotations.as_matrix())
    lines = ["# taken 2025-06-01, tool pad-80", "t,tz,ty,tx,fz,fy,fx,rz,ry,rx", ""]
    for k, (r, wrench) in enumerate(zip(rotations.as_rotvec(), w, strict=True)):
        lines.append(",".join(str(v) for v in (k, *wrench[::-1], *r[::-1])))
    csv = tmp_path / "r.csv"
    csv.write_text("\n".join(lines))
    assert cli(["calibrate-payload", f"--readings={csv}"]) == 0
    table = tomllib.loads(capsys.readouterr().out)["payload"]
    assert table["mass_kg"] == pytest.approx(TRUTH.mass_kg, abs=1e-4)


def test_two_orientations_exit_2_with_the_reason(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    # Many readings, but only two gravity directions.
    rotations = Rotation.from_rotvec([[0.0, 0.0, 0.0], [math.pi / 2, 0.0, 0.0]] * 4)
    csv = write_readings(tmp_path / "r.csv", rotations)
    rc = cli(["calibrate-payload", f"--readings={csv}"])
    out, err = capsys.readouterr()
    assert rc == 2
    assert out == ""
    assert err.count("\n") == 1
    assert "≥ 3 sufficiently different orientations, got 2 (8 readings" in err


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("rx,ry,rz,fx,fy,fz\n0,0,0,1,2,3\n", "line 1: header lacks tx, ty, tz"),
        (HEADER + "\n0,0,0,1,2,3,4,5,x\n", "line 2, tz: not a number ('x')"),
        (HEADER + "\n0,0,0,1,2,3,4,5,nan\n", "line 2, tz: must be finite"),
        (HEADER + "\n0,0,0,1,2,3\n", "line 2: no value for tx"),
        (HEADER + "\n", "no readings after the header"),
        ("", "no header row"),
    ],
)
def test_a_bad_csv_exits_2_naming_the_line(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, content: str, message: str
) -> None:
    csv = tmp_path / "r.csv"
    csv.write_text(content)
    rc = cli(["calibrate-payload", f"--readings={csv}"])
    _, err = capsys.readouterr()
    assert rc == 2
    assert err.count("\n") == 1
    assert message in err


def test_a_missing_file_or_bad_config_exits_2(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    assert cli(["calibrate-payload", f"--readings={tmp_path / 'none.csv'}"]) == 2
    assert "no such file" in capsys.readouterr().err
    csv = write_readings(tmp_path / "r.csv", Rotation.random(6, random_state=1))
    bad = tmp_path / "bad.toml"
    bad.write_text('[robot]\nkind = "sim"\n')
    assert cli(["calibrate-payload", f"--readings={csv}", f"--config={bad}"]) == 2
    assert "--config: " in capsys.readouterr().err
