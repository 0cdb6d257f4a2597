"""What a job leaves behind: its telemetry as CSV and its metrics.

The telemetry is stored in SI (:data:`app.worker.telemetry.TELEMETRY_COLUMNS`); files speak
millimetres, so every ``*_m`` column leaves as ``*_mm`` (and ``v_plan_m_per_s`` as
``v_plan_mm_per_s``), multiplied by 1000. ``t_s`` counts from the job's first tick; ``phase``
is the phase's name (the final tick says ``done`` or ``failed``). A value that was not there
(no command sent on a fault's tick) is an empty field.

Metrics are stored on the job when its telemetry writer has committed everything
(:mod:`app.services.cell`). A job whose worker died has no such moment: its metrics are
computed from the chunks that were committed, the first time anyone asks.
"""

from __future__ import annotations

import io
from collections.abc import Iterator
from typing import Any

import numpy as np
from sqlalchemy import Engine, select
from sqlalchemy.orm import Session

from app.models import Job, RecipeVersion, TelemetryChunk, User
from app.services import jobs as job_svc
from app.services.common import ConflictError
from app.worker.telemetry import (
    DTYPE,
    TELEMETRY_COLUMNS,
    metrics_from_telemetry,
    phase_names,
    read_telemetry,
)
from core.metrics import metrics_to_jsonable
from core.poses import MM_PER_M

__all__ = ["csv_columns", "job_metrics_view", "telemetry_csv"]

#: Stored chunks (0.2 s of ticks each) formatted per piece of the streamed CSV.
CHUNKS_PER_PIECE = 10
NOT_RUN_STATES = frozenset({"draft", "ready", "cancelled"})


def csv_columns(names: list[str]) -> list[tuple[str, str, float]]:
    """``(stored name, CSV name, factor)`` for each stored column."""
    out = []
    for name in names:
        if name.endswith("_n_per_m"):
            # A stiffness: N/m is a thousand times N/mm (it once went out multiplied).
            out.append((name, name + "m", 1.0 / MM_PER_M))
        elif name.endswith("_m"):
            # Lengths; and torques, N·m as N·mm (``tx_n_mm``), as the files speak millimetres.
            out.append((name, name[:-2] + "_mm", MM_PER_M))
        elif name.endswith("_m_per_s"):
            out.append((name, name[: -len("_m_per_s")] + "_mm_per_s", MM_PER_M))
        else:
            out.append((name, name, 1.0))
    return out


def _has_run(job: Job) -> None:
    if job.state in NOT_RUN_STATES:
        raise ConflictError(f"job {job.id} is {job.state}: it has not run, so it has no telemetry")


def telemetry_csv(
    session: Session, engine: Engine, actor: User, job_id: int
) -> tuple[Job, Iterator[str]]:
    """The job and its telemetry CSV in pieces (header first); 409 for a job that never ran.

    Streamed a batch of stored chunks at a time on a connection of its own (the pieces are
    produced after the request's session has closed): an hour of telemetry is half a
    gigabyte as one array, a batch is ~100 kB.
    """
    job = job_svc.get_job(session, actor, job_id)
    _has_run(job)
    return job, _pieces(engine, job.id)


def _pieces(engine: Engine, job_id: int) -> Iterator[str]:
    names = [n for n in TELEMETRY_COLUMNS if n != "phase"]
    mapping = csv_columns(names)
    yield "phase," + ",".join(csv for _n, csv, _f in mapping) + "\n"
    factors = np.array([f for _n, _c, f in mapping])
    t_index = names.index("t_s")
    t0: float | None = None
    with engine.connect() as conn:
        result = conn.execution_options(yield_per=CHUNKS_PER_PIECE).execute(
            select(TelemetryChunk.n, TelemetryChunk.columns, TelemetryChunk.data)
            .where(TelemetryChunk.job_id == job_id)
            .order_by(TelemetryChunk.seq)
        )
        for batch in result.partitions():
            buf = io.StringIO()
            for n, columns_text, data in batch:
                stored = columns_text.split(",")
                matrix = np.frombuffer(data, dtype=DTYPE).reshape(n, len(stored))
                where = {name: i for i, name in enumerate(stored)}
                # Columns by name: a chunk written before a column existed has NaN there.
                out = np.full((n, len(names)), np.nan)
                for k, name in enumerate(names):
                    if name in where:
                        out[:, k] = matrix[:, where[name]]
                out *= factors
                if t0 is None:
                    t0 = float(out[0, t_index])
                out[:, t_index] -= t0
                phases = phase_names(matrix[:, where["phase"]]) if "phase" in where else [""] * n
                for phase, row in zip(phases, out.tolist(), strict=True):
                    buf.write(phase)
                    for value in row:
                        buf.write("," if value != value else f",{value:.9g}")
                    buf.write("\n")
            yield buf.getvalue()


def job_metrics_view(
    session: Session, engine: Engine, actor: User, job_id: int, nominal_period_s: float | None
) -> dict[str, Any]:
    """``GET /jobs/{id}/metrics``: the stored metrics, or computed now (see the docstring).

    A running job's metrics are computed from what is committed so far (``final`` false).
    """
    job = job_svc.get_job(session, actor, job_id)
    _has_run(job)
    stored = job.metrics or {}
    final = job.state != "running"
    if final and any(k not in ("telemetry", "error") for k in stored):
        metrics = {k: v for k, v in stored.items() if k != "telemetry"}
        telemetry = stored.get("telemetry", {})
    else:
        version = session.get(RecipeVersion, job.recipe_version_id)
        threshold = 0.5 if version is None else float(version.contact_threshold_n)
        cols = read_telemetry(engine, job.id)
        metrics = dict(
            metrics_to_jsonable(
                metrics_from_telemetry(
                    cols, contact_threshold_n=threshold, nominal_period_s=nominal_period_s
                )
            )
        )
        telemetry = {**stored.get("telemetry", {}), "committed_rows": len(cols["t_s"])}
    return {
        "job_id": job.id,
        "state": job.state,
        "final": final,
        "metrics": metrics,
        "telemetry": telemetry,
    }
