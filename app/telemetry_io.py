"""Files of a simulated run: ``telemetry.csv`` (one row per control tick) and ``metrics.json``.

``telemetry.csv`` columns (:data:`TELEMETRY_COLUMNS`):

``t_s``
    Time since the job started, s.
``phase``
    The job phase of the tick: approach, contact, ramp, polish or retract. A job's final tick
    says ``done`` (or ``failed``, with the reason in ``metrics.json``) instead: that is the
    tick on which it ended.
``force_desired_n``, ``force_measured_n``, ``force_true_n``
    The job's desired force, the sensor reading and the spring's true force, N.
``x_ref_mm``, ``x_cmd_mm``, ``x_act_mm``
    Planned, commanded and actual TCP projected on the current planned tool axis (depth,
    positive into the surface), mm.
``x, y, z, rx, ry, rz``
    Actual TCP pose: position in mm, rotation vector in rad (UR format), robot base frame.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from core.metrics import metrics_to_jsonable
from core.poses import MM_PER_M
from drivers.sim.cell import SimResult

TELEMETRY_COLUMNS = (
    "t_s",
    "phase",
    "force_desired_n",
    "force_measured_n",
    "force_true_n",
    "x_ref_mm",
    "x_cmd_mm",
    "x_act_mm",
    "x",
    "y",
    "z",
    "rx",
    "ry",
    "rz",
)


def telemetry_text(r: SimResult) -> str:
    """The CSV text of a run (``%.9g`` numbers: reproducible to the byte)."""
    numeric = np.column_stack(
        [
            r.force_desired_n,
            r.force_measured_n,
            r.force_true_n,
            r.x_ref_m * MM_PER_M,
            r.x_cmd_m * MM_PER_M,
            r.x_act_m * MM_PER_M,
            r.p_act_m * MM_PER_M,
            r.rotvec_act,
        ]
    )
    lines = [",".join(TELEMETRY_COLUMNS)]
    for t, phase, row in zip(r.t_s.tolist(), r.phase, numeric.tolist(), strict=True):
        lines.append(f"{t:.6f},{phase}," + ",".join(f"{v:.9g}" for v in row))
    return "\n".join(lines) + "\n"


def write_telemetry_csv(path: Path, r: SimResult) -> None:
    path.write_text(telemetry_text(r), encoding="utf-8")


def metrics_document(
    r: SimResult,
    *,
    scenario: str,
    controller: str,
    seed: int,
    overrides: list[str] | None = None,
    warnings: list[str] | None = None,
) -> dict[str, Any]:
    """``metrics_to_jsonable`` of the run's metrics plus what identifies the run."""
    doc: dict[str, Any] = dict(metrics_to_jsonable(r.metrics))
    doc.update(
        scenario=scenario,
        controller=controller,
        outcome=r.outcome,
        fault=r.fault,
        seed=seed,
        overrides=list(overrides or []),
        warnings=list(warnings or []),
    )
    return doc


def write_metrics_json(path: Path, doc: dict[str, Any]) -> None:
    path.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n", encoding="utf-8")


def format_number(value: float | None, digits: int = 3) -> str:
    """A metric for a table: ``n/a`` for a missing (NaN) one, else ``digits`` significant."""
    if value is None or not math.isfinite(value):
        return "n/a"
    if value == 0:
        return "0"
    magnitude = math.floor(math.log10(abs(value)))
    decimals = max(digits - 1 - magnitude, 0)
    return f"{value:.{decimals}f}"
