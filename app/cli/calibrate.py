"""``polishcell calibrate-payload``: fit the tool's mass, centre of mass and the sensor bias.

``polishcell calibrate-payload --readings READINGS.csv [--config PATH]`` reads free-space
sensor readings taken at several orientations, fits the payload
(:func:`core.gravity.fit_payload`) and prints it on stdout as a TOML ``[payload]`` table to
paste into the cell file, with the fit's residual and conditioning as comments (and a one-line
summary on stderr). With ``--config`` the cell's current payload is shown beside the fit.

READINGS.csv has a header naming at least ``rx, ry, rz`` (the sensor's orientation in the
robot base frame, a rotation vector in rad) and ``fx, fy, fz, tx, ty, tz`` (the reading, N and
N·m, sensor frame), in any order; other columns (a time, a TCP position) are ignored. Blank
lines and lines starting with ``#`` are skipped. Each row should be the mean of about a second
of samples with the arm at rest and nothing touching the tool.

The two comment lines above the table are the calibration's results; pasted into the cell
file with it, they are what the cell page shows (:func:`read_calibration` reads them back).

Bad input exits 2 with one line: a missing column, a value that is not a finite number (named
by row and column), or fewer than three sufficiently different orientations (the fit's own
reason). Collecting the readings by moving the arm is the worker's job (``docs/cell.md``).
"""

from __future__ import annotations

import argparse
import csv
import math
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.cli.errors import UsageError
from app.config.cell import CellConfigError, load_cell_config, resolve_cell_config
from core.gravity import Payload, fit_payload, orientation_spread
from core.poses import MM_PER_M, matrix_from_rotvec

#: The first comment line of the printed table; the summary line follows it.
CALIBRATION_MARK = "# polishcell calibrate-payload "
_NUMBER = r"([0-9.]+(?:e[+-]?[0-9]+)?)"
_SUMMARY = re.compile(
    rf"^# (\d+) readings at (\d+) distinct orientations, condition {_NUMBER}; "
    rf"residual rms {_NUMBER} N, {_NUMBER} N·m\s*$"
)
ROTATION_COLUMNS = ("rx", "ry", "rz")
WRENCH_COLUMNS = ("fx", "fy", "fz", "tx", "ty", "tz")
_MAX_BYTES = 16 << 20


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "calibrate-payload",
        help="fit the tool's mass, centre of mass and sensor bias from readings",
        description=(
            "Fit the payload (mass, centre of mass, force and torque bias) to free-space "
            "force/torque readings at several orientations (CSV: rx,ry,rz of the sensor in "
            "the base frame, rad; fx,fy,fz,tx,ty,tz in N and N·m) and print it as a TOML "
            "[payload] table for the cell file."
        ),
    )
    p.add_argument("--readings", required=True, type=Path, metavar="CSV")
    p.add_argument(
        "--config",
        metavar="PATH",
        help="a cell file (or built-in name): its current payload is shown beside the fit",
    )
    p.set_defaults(func=run)


def parse_readings_csv(text: str) -> tuple[np.ndarray, np.ndarray]:
    """``(R_base_sensor (n, 3, 3), wrenches (n, 6))`` from the CSV text.

    Raises
    ------
    ValueError
        No header, a required column missing, a row too short, a value not a finite number.
    """
    lines = [
        (number, line)
        for number, line in enumerate(text.splitlines(), start=1)
        if line.strip() and not line.lstrip().startswith("#")
    ]
    if not lines:
        raise ValueError("no header row (expected rx,ry,rz,fx,fy,fz,tx,ty,tz)")
    # Line by line, so every message can name the line it is about.
    rows = [next(csv.reader([line])) for _, line in lines]
    header = [name.strip().lower() for name in rows[0]]
    missing = [c for c in (*ROTATION_COLUMNS, *WRENCH_COLUMNS) if c not in header]
    if missing:
        raise ValueError(
            f"line {lines[0][0]}: header lacks {', '.join(missing)} "
            "(expected rx,ry,rz,fx,fy,fz,tx,ty,tz)"
        )
    index = {name: header.index(name) for name in (*ROTATION_COLUMNS, *WRENCH_COLUMNS)}
    rotvecs, wrenches = [], []
    for (line_number, _), row in zip(lines[1:], rows[1:], strict=True):
        values: dict[str, float] = {}
        for name, column in index.items():
            if column >= len(row):
                raise ValueError(f"line {line_number}: no value for {name}")
            text_value = row[column].strip()
            try:
                value = float(text_value)
            except ValueError:
                raise ValueError(
                    f"line {line_number}, {name}: not a number ({text_value!r})"
                ) from None
            if not math.isfinite(value):
                raise ValueError(f"line {line_number}, {name}: must be finite ({text_value!r})")
            values[name] = value
        rotvecs.append([values[c] for c in ROTATION_COLUMNS])
        wrenches.append([values[c] for c in WRENCH_COLUMNS])
    if not rotvecs:
        raise ValueError("no readings after the header")
    return matrix_from_rotvec(np.array(rotvecs)), np.array(wrenches, dtype=np.float64)


@dataclass(frozen=True)
class PayloadCalibration:
    """What a payload fit reported: the readings' file, how many readings at how many
    distinct orientations, the condition number, and the residual RMS (N and N·m)."""

    readings_file: str
    readings: int
    orientations: int
    condition: float
    residual_force_n: float
    residual_torque_nm: float


def summary_line(calibration: PayloadCalibration) -> str:
    """The summary comment as :func:`run` prints it (without its ``# ``)."""
    c = calibration
    return (
        f"{c.readings} readings at {c.orientations} distinct orientations, "
        f"condition {c.condition:.3g}; residual rms {c.residual_force_n:.3g} N, "
        f"{c.residual_torque_nm:.3g} N·m"
    )


def read_calibration(text: str) -> PayloadCalibration | None:
    """The last calibration the cell file's comments hold (the two lines :func:`run` prints
    above its ``[payload]`` table), or None."""
    lines = text.splitlines()
    found = None
    for i, line in enumerate(lines[:-1]):
        if not line.startswith(CALIBRATION_MARK):
            continue
        match = _SUMMARY.match(lines[i + 1])
        if match is None:
            continue
        values = [float(v) for v in match.groups()[2:]]
        if not all(math.isfinite(v) for v in values):
            continue
        found = PayloadCalibration(
            readings_file=line[len(CALIBRATION_MARK) :].strip(),
            readings=int(match.group(1)),
            orientations=int(match.group(2)),
            condition=values[0],
            residual_force_n=values[1],
            residual_torque_nm=values[2],
        )
    return found


def _vector(values: np.ndarray, digits: int) -> str:
    # Adding 0.0 turns a rounded -0.0 into 0.0: "-0.000" in a cell file reads as a sign.
    return "[" + ", ".join(f"{round(float(v), digits) + 0.0:.{digits}f}" for v in values) + "]"


def payload_toml(payload: Payload) -> str:
    """The ``[payload]`` table of a cell file for ``payload`` (mm for the centre of mass)."""
    return "\n".join(
        [
            "[payload]",
            f"mass_kg = {payload.mass_kg:.4f}",
            f"com_mm = {_vector(payload.com_sensor_m * MM_PER_M, 2)}",
            f"force_bias_n = {_vector(payload.force_bias_n, 3)}",
            f"torque_bias_nm = {_vector(payload.torque_bias_nm, 4)}",
        ]
    )


def _describe(payload: Payload) -> str:
    com = ", ".join(f"{v:.1f}" for v in payload.com_sensor_m * MM_PER_M)
    return f"mass {payload.mass_kg:.3f} kg, centre of mass [{com}] mm"


def run(args: argparse.Namespace) -> int:
    current: Payload | None = None
    if args.config is not None:
        try:
            current = load_cell_config(resolve_cell_config(args.config)).payload
        except CellConfigError as exc:
            raise UsageError(f"--config: {exc}") from None
    source = args.readings
    try:
        with source.open("rb") as f:
            data = f.read(_MAX_BYTES + 1)
    except FileNotFoundError:
        raise UsageError(f"{source}: no such file") from None
    except OSError as exc:
        raise UsageError(f"{source}: {exc.strerror or exc}") from None
    if len(data) > _MAX_BYTES:
        raise UsageError(f"{source}: larger than {_MAX_BYTES >> 20} MiB")
    try:
        R, wrenches = parse_readings_csv(data.decode("utf-8-sig"))
        payload = fit_payload(wrenches, R)
    except (ValueError, UnicodeDecodeError) as exc:
        raise UsageError(f"{source}: {exc}") from None
    spread = orientation_spread(R)
    residual = payload.residual_rms
    assert residual is not None
    summary = summary_line(
        PayloadCalibration(
            readings_file=str(source),
            readings=int(wrenches.shape[0]),
            orientations=int(spread.distinct),
            condition=float(spread.condition),
            residual_force_n=float(residual.force_n),
            residual_torque_nm=float(residual.torque_nm),
        )
    )
    lines = [f"{CALIBRATION_MARK}{source}", f"# {summary}"]
    if current is not None:
        lines.append(f"# the cell file has: {_describe(current)}")
    lines.append(payload_toml(payload))
    print("\n".join(lines))
    sys.stdout.flush()
    print(f"fitted {_describe(payload)} from {summary}", file=sys.stderr)
    return 0
