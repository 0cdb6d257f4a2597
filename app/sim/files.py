"""Files of a simulated run: ``telemetry.csv`` (one row per control tick) and ``metrics.json``.

``telemetry.csv`` is a served job's telemetry CSV (``GET /jobs/{id}/telemetry.csv``,
:mod:`app.services.job_results`): the worker's columns
(:data:`app.worker.telemetry.TELEMETRY_COLUMNS`) with every ``*_m`` column in mm (``*_mm``)
and ``t_s`` from the job's first tick, ``phase`` first as a name (the final tick says
``done``, ``stopped`` or ``failed``), an empty field where there was no value (no command on
the last tick). After them, what only a simulation knows (:data:`app.sim.runner.SIM_COLUMNS`):
``force_true_n``, the spring's true force along the tool axis (N), and ``penetration_mm``,
how far the tool is into the part behind the tick's sample (negative: clear of it).

``metrics.json`` holds a served job's figures (the measured force), the same figures with the
true force under ``true_force``, and what identifies the run.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from app.services.job_results import csv_columns
from app.sim.runner import COLUMNS, SimResult
from core.metrics import metrics_to_jsonable

_STORED = [n for n in COLUMNS if n != "phase"]
_CSV = csv_columns(_STORED)
#: The header of ``telemetry.csv``: ``phase``, then the stored columns in file units.
TELEMETRY_COLUMNS: tuple[str, ...] = ("phase", *(name for _n, name, _f in _CSV))


def telemetry_text(r: SimResult) -> str:
    """The CSV text of a run (``%.9g`` numbers, as a served job's: reproducible to the byte)."""
    cols = r.columns
    factors = np.array([f for _n, _c, f in _CSV])
    data = np.column_stack([cols[n] for n in _STORED]) * factors
    lines = [",".join(TELEMETRY_COLUMNS)]
    for phase, row in zip(r.phase, data.tolist(), strict=True):
        lines.append(phase + "".join("," if v != v else f",{v:.9g}" for v in row))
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
    """``metrics_to_jsonable`` of the run's metrics (a served job's), those with the true
    force (``true_force``), and what identifies the run."""
    doc: dict[str, Any] = dict(metrics_to_jsonable(r.metrics))
    doc["true_force"] = dict(metrics_to_jsonable(r.true_metrics))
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
