"""CSV files of UR poses and of sampled trajectories (millimetres and radians).

Input: a header naming at least ``x,y,z,rx,ry,rz`` (any order, other columns ignored), one
taught pose a row: position in mm, rotation vector in rad, robot base frame — the format of
the UR pendant and of the paper's Tables 1–3.

Output: ``t,x,y,z,rx,ry,rz,qw,qx,qy,qz,s,v`` with t in s, position and s in mm, v in mm/s.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import numpy.typing as npt

from app.formats.csv_rows import column_rows, number_cell
from core.planner import PlannedMotion, Trajectory, sample_window
from core.poses import MM_PER_M

FloatArray = npt.NDArray[np.float64]

POSE_COLUMNS = ("x", "y", "z", "rx", "ry", "rz")
TRAJECTORY_COLUMNS = ("t", "x", "y", "z", "rx", "ry", "rz", "qw", "qx", "qy", "qz", "s", "v")


class CsvFormatError(ValueError):
    """A CSV that cannot be read as poses; the message names the row or column and the reason."""


def parse_ur_poses_csv(text: str) -> FloatArray:
    """Parse CSV text of UR poses.

    Returns
    -------
    poses_mm : array, shape (n, 6)
        ``[x, y, z, rx, ry, rz]`` in mm and rad.

    Raises
    ------
    CsvFormatError
        Missing columns, a value that is not a number or not finite, an empty file, the same
        point on two consecutive rows, or text the csv module refuses (a field over its
        128 KiB limit, a bare carriage return). Rows are numbered as lines of the file (header = 1).
    """
    rows: list[list[float]] = []
    lines: list[int] = []
    for line, cells in column_rows(text, POSE_COLUMNS, CsvFormatError):
        values = [
            number_cell(cell, line, name, CsvFormatError)
            for name, cell in zip(POSE_COLUMNS, cells, strict=True)
        ]
        if rows and values[:3] == rows[-1][:3]:
            raise CsvFormatError(
                f"row {line}: same position as row {lines[-1]} (consecutive duplicate point)"
            )
        rows.append(values)
        lines.append(line)
    return np.array(rows, dtype=np.float64).reshape(-1, 6)


def read_ur_poses_csv(path: str | os.PathLike[str]) -> FloatArray:
    """Read a CSV file of UR poses; see :func:`parse_ur_poses_csv`."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise CsvFormatError(f"{path}: not a UTF-8 text file") from None
    return parse_ur_poses_csv(text)


def trajectory_table_mm(traj: Trajectory) -> FloatArray:
    """The trajectory as rows of :data:`TRAJECTORY_COLUMNS`, shape (m, 13), mm / rad / s."""
    return np.column_stack(
        [
            traj.t_s,
            traj.p_base_m * MM_PER_M,
            traj.rotvec_base_tcp,
            traj.q_base_tcp,
            traj.s_m * MM_PER_M,
            traj.v_m_per_s * MM_PER_M,
        ]
    )


#: Decimals per column of :data:`TRAJECTORY_COLUMNS`: time to 1 µs, millimetres to 1 nm,
#: rotation vectors to 1 nrad, quaternions to 1e-12.
_TRAJECTORY_ROW = ",".join(["%.6f"] + ["%.6f"] * 3 + ["%.9f"] * 3 + ["%.12f"] * 4 + ["%.6f"] * 2)


#: Rows formatted by one ``%``: about 2.5 ms of work, so the GIL changes hands between them.
CSV_CHUNK_ROWS = 1000


#: Samples per window of a streamed trajectory CSV (~1.2 MB of text, ~3 MB of arrays). A power
#: of two: a Bézier of degree > 12 is evaluated as one matrix product (BLAS), and BLAS blocks a
#: window's rows as it blocks the whole grid's, so the numbers stay the same bit for bit.
CSV_WINDOW_SAMPLES = 8192

_TRAJECTORY_HEADER = ",".join(TRAJECTORY_COLUMNS) + "\n"


def trajectory_csv_text(traj: Trajectory) -> str:
    """The trajectory as CSV text: the header, then one row per sample.

    One ``%`` over a thousand rows at a time, not one per row as ``np.savetxt`` does: the same
    text, about a third faster on 15,001 samples (195,000 numbers, the cost of this call).
    Not one ``%`` over all of them: that single call would hold the GIL for ~40 ms, and the
    service's event loop with it.
    """
    return _TRAJECTORY_HEADER + _trajectory_rows(traj)


def _trajectory_rows(traj: Trajectory) -> str:
    table = trajectory_table_mm(traj)
    row = _TRAJECTORY_ROW + "\n"
    parts = []
    for start in range(0, table.shape[0], CSV_CHUNK_ROWS):
        block = table[start : start + CSV_CHUNK_ROWS]
        parts.append((row * len(block)) % tuple(block.ravel().tolist()))
    return "".join(parts)


def iter_trajectory_csv(
    motion: PlannedMotion, window_samples: int = CSV_WINDOW_SAMPLES
) -> Iterator[bytes]:
    """:func:`trajectory_csv_text` of the sampled motion, as UTF-8, a window of samples at a
    time: the same bytes, in memory that does not grow with the number of samples.

    Each window gets the planner's finite check: a non-finite sample raises
    :class:`core.planner.PlanningError` after the windows before it were yielded (a response
    under way then ends short, never with a NaN in it).
    """
    yield _TRAJECTORY_HEADER.encode()
    n = motion.n_samples
    for start in range(0, n, window_samples):
        window = sample_window(motion, start, min(start + window_samples, n))
        yield _trajectory_rows(window).encode()


def write_trajectory_csv(path: str | os.PathLike[str], traj: Trajectory) -> None:
    """Write the trajectory atomically: a reader never sees a half-written file."""
    text = trajectory_csv_text(traj)
    target = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", dir=target.parent or Path("."))
    try:
        # mkstemp creates the file 0600; give it the mode a plain open() would have.
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)
        with os.fdopen(fd, "w", newline="") as fh:
            fh.write(text)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
