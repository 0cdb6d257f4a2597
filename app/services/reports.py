"""A job's report: metrics, tracking plots, roughness statistics, material removal, exports.

What the report holds (``GET /api/v1/reports/{id}``, the page ``/reports/{id}``, the PDF and the
CSV all come from :func:`report_data`):

- the job (its path, workpiece, operator) and recipe version, and its metrics
  (docs/reports.md, "Metrics": :data:`core.metrics.METRIC_NAMES`, through
  :func:`app.services.job_results.job_metrics_view`);
- the verdict (:func:`app.services.verdict.verdict`: did the job meet its recipe?) and what
  the report cannot show, with why (a failed or stopped job: ``missing``);
- a telemetry summary: ticks, duration, time in each phase (each tick lasts until the next,
  the last one as long as the step before it, as :meth:`core.metrics.Telemetry.tick_durations_s`);
- the roughness table of the paper's Table 6 (:func:`core.roughness.roughness_table`);
- the material removal of the paper's Table 7 (:func:`app.roughness_csv.removal_from_maps`).

Roughness
    A job's roughness data is replaced as a whole (:func:`replace_roughness`, from JSON, or
    :func:`replace_roughness_csv` from the ``point,metric,stage,value`` CSV of
    :mod:`app.roughness_csv`), in the caller's transaction with one audit row
    (``report.roughness``). One row per sub-measurement (:class:`app.models.RoughnessMeasurement`).
    The statistics are computed when read, never stored. **Holm family:** by default
    (``holm_family="table"``) one family of every paired test the table shows (each point ×
    metric × comparison: after vs before and, where a baseline was measured, after vs
    baseline), so the family-wise error rate holds over everything a reader can pick from;
    ``"comparison"`` corrects each comparison separately over the points and metrics
    (docs/reports.md, "Which Holm family"). A non-finite statistic (``t = ±inf`` when every
    difference is the same, NaN when all are zero) is ``None`` in JSON.

Height maps and removal
    The before and after maps (CSV, :func:`app.roughness_csv.parse_height_map_csv`) must share
    one grid; both are replaced together with one audit row (``report.height_maps``).
    **Polishing time:** the MRR divides the removed volume by a time given with the maps, or
    else by the job's *polish-phase duration* from its telemetry: the time the tool spent
    polishing at the recipe's force. The approach, contact, ramp and retract are left out
    because little material comes off while the force is not yet (or no longer) at its set
    point; the paper's Table 7 likewise divides by one polishing time per run. That time is for
    the whole path, so the MRR is the job's when the maps cover everything polished; for a map
    of a part of the path, give the time the tool spent over the mapped area. A job without
    polish ticks (failed before it polished) has no MRR unless a time is given.

Writes need a job that has finished running (done, stopped, failed or interrupted): a part
that was never polished has no "after". Plots and the PDF need a job that ran (not draft,
ready or cancelled); a running job's plots show what is committed so far.

The CSV export is one long ("tidy") table, ``section,point,metric,stage,quantity,value,unit``,
so one CSV reader (or a pivot) takes all of it; :func:`report_csv` lists the rows.

Plots are matplotlib (Agg, no pyplot: :mod:`app.plots`, whose phase shading and decimation
they reuse), each series decimated to at most :data:`PLOT_POINTS` points; matplotlib is
imported on first use and rendering is serialised by a lock (its caches are not made for
concurrent threads).
"""

from __future__ import annotations

import csv
import io
import math
import textwrap
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt
from sqlalchemy import Engine, delete, insert, select
from sqlalchemy.orm import Session

from app import labels
from app.models import (
    AuditLog,
    Job,
    JobHeightMap,
    Recipe,
    RecipeVersion,
    RoughnessMeasurement,
    TaughtPath,
    User,
    Workpiece,
)
from app.roughness_csv import (
    HeightMap,
    RoughnessCsvError,
    check_same_grid,
    parse_height_map_csv,
    parse_roughness_csv,
    removal_from_maps,
)
from app.services import job_results
from app.services import jobs as job_svc
from app.services.common import (
    ConflictError,
    InvalidInputError,
    Loc,
    NotFoundError,
    audit,
    has_control_characters,
    require,
)
from app.services.verdict import verdict
from app.worker.telemetry import PHASE_CODES, read_telemetry
from core.metrics import METRIC_NAMES, PHASES, tangential
from core.poses import MM_PER_M
from core.roughness import (
    MIN_SAMPLES,
    PairedResult,
    RoughnessRow,
    Summary,
    check_roughness_input,
    roughness_table,
)

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "METRIC_UNITS",
    "PLOTS",
    "READ_ROLES",
    "WRITE_ROLES",
    "check_points",
    "compare",
    "finished_jobs",
    "fmt_p",
    "plot_svg",
    "removal_view",
    "replace_roughness",
    "replace_roughness_csv",
    "report_csv",
    "report_data",
    "report_pdf",
    "roughness_view",
    "store_height_maps",
]

READ_ROLES = ("operator", "engineer", "admin", "mes")
WRITE_ROLES = ("operator", "engineer", "admin")
OBJECT_TYPE = "job"

#: Jobs that never ran: no telemetry, no plots, no PDF.
NOT_RUN_STATES = job_results.NOT_RUN_STATES
#: Jobs that ran and ended: their part can be measured.
FINISHED_STATES = ("done", "stopped", "failed", "interrupted")
PLOTS = ("force", "position", "speed", "path3d")
HOLM_FAMILIES = ("table", "comparison")
METRICS = ("Ra", "Rz")
STAGES = ("before", "baseline", "after")

MAX_LABEL_CHARS = 64
MAX_POINTS = 100
MAX_VALUES_PER_STAGE = 1000
MAX_VALUES = 100_000
MAX_NODES = 1_000_000
#: A plotted series keeps at most this many samples (the PDF and the SVGs alike).
PLOT_POINTS = 2500

METRIC_UNITS: dict[str, str] = {
    "samples": "",
    "force_rms_error_n": "N",
    "force_max_abs_error_n": "N",
    "force_peak_n": "N",
    "force_overshoot_pct": "%",
    "settling_time_s": "s",
    "contact_lost_s": "s",
    "path_rms_error_mm": "mm",
    "path_max_error_mm": "mm",
    "speed_rms_error_pct": "%",
    "loop_period_p50_us": "µs",
    "loop_period_p99_us": "µs",
    "loop_period_max_us": "µs",
    "overruns": "",
}
REMOVAL_UNITS: dict[str, str] = {
    "area_mm2": "mm²",
    "removed_volume_mm3": "mm³",
    "added_volume_mm3": "mm³",
    "net_volume_mm3": "mm³",
    "removed_depth_mm": "mm",
    "mean_depth_mm": "mm",
    "max_depth_mm": "mm",
    "time_s": "s",
    "mrr_mm3_per_s": "mm³/s",
}

_RENDER_LOCK = threading.Lock()

#: ``points[point][metric][stage]``: the sub-measurements, µm.
PointsInput = Sequence[tuple[str, Mapping[str, Mapping[str, Sequence[float]]]]]


class ReportNotFoundError(NotFoundError):
    pass


# --- helpers ----------------------------------------------------------------------------------


def _finite(x: float | None) -> float | None:
    """``x`` as a JSON number: None for None, NaN and ±inf."""
    if x is None:
        return None
    value = float(x)
    return value if math.isfinite(value) else None


def _job(session: Session, actor: User, job_id: int) -> Job:
    require(actor, READ_ROLES)
    return job_svc.get_job(session, actor, job_id)


def _writable_job(session: Session, actor: User, job_id: int) -> Job:
    """The job, locked for the rest of the transaction (``SELECT … FOR UPDATE`` on
    PostgreSQL; SQLite's write transaction is one at a time anyway): two replacements of its
    data at once queue instead of both deleting and then both inserting."""
    require(actor, WRITE_ROLES)
    job = job_svc.get_job(session, actor, job_id)
    session.execute(select(Job.id).where(Job.id == job.id).with_for_update())
    if job.state not in FINISHED_STATES:
        raise ConflictError(
            f"job {job.id} is {job.state}: roughness and height maps belong to a job that has "
            "run and ended (done, stopped, failed or interrupted)"
        )
    return job


def _has_run(job: Job) -> None:
    if job.state in NOT_RUN_STATES:
        raise ConflictError(f"job {job.id} is {job.state}: it has not run, so it has no telemetry")


# --- roughness: input -------------------------------------------------------------------------


def _label_error(label: object) -> str | None:
    if not isinstance(label, str):
        return "must be a string"
    if not label.strip():
        return "must not be blank"
    if len(label) > MAX_LABEL_CHARS:
        return f"at most {MAX_LABEL_CHARS} characters, got {len(label)}"
    if has_control_characters(label):
        return "must not hold control characters"
    return None


def point_words(loc: Loc, labels: Sequence[object]) -> str:
    """Where a roughness problem is, in the words of the report page's entry.

    ``loc`` is the machine path of the problem JSON without ``body`` (``("points", 0, "Ra",
    "after", 3)``), ``labels`` the points' labels as given. The point is named by its label
    (its place in the table, from 1, when the label is the problem or unusable), then the
    metric, the stage and the value (from 1): "Measuring point MP1, Ra, after, value 4".
    """
    if len(loc) < 2 or not isinstance(loc[1], int):
        return ", ".join(["Roughness data", *(str(p) for p in loc if p != "points")])
    k = loc[1]
    label = labels[k] if 0 <= k < len(labels) else None
    usable = isinstance(label, str) and _label_error(label) is None and loc[2:3] != ("point",)
    words = [f"Measuring point {label if usable else k + 1}"]
    for part in loc[2:]:
        if part == "point":
            words.append("label")
        elif isinstance(part, int):
            words.append(f"value {part + 1}")
        else:
            words.append(str(part))
    return ", ".join(words)


def _value_error(values: object) -> tuple[int | None, str] | None:
    """The first problem of a stage's values: ``(index or None, message)``."""
    if not isinstance(values, Sequence) or isinstance(values, str | bytes):
        return None, "must be a list of numbers (µm)"
    if len(values) < MIN_SAMPLES:
        return None, f"needs at least {MIN_SAMPLES} sub-measurements for an SD, got {len(values)}"
    if len(values) > MAX_VALUES_PER_STAGE:
        return None, f"at most {MAX_VALUES_PER_STAGE} sub-measurements, got {len(values)}"
    for i, v in enumerate(values):
        if isinstance(v, bool) or not isinstance(v, int | float):
            return i, f"must be a number (µm), got {v!r}"
        if not math.isfinite(v):
            return i, f"must be finite, got {v}"
        if v < 0:
            return i, f"must be ≥ 0 µm, got {v}"
    return None


def check_points(points: PointsInput) -> dict[str, dict[str, dict[str, FloatArray]]]:
    """Check roughness input given as ``[(point, {metric: {stage: values}})]``.

    Returns the input of :func:`core.roughness.roughness_table`, points in the given order.

    Raises
    ------
    InvalidInputError
        Every problem with its location ``("points", k, metric, stage[, i])``: no points, too
        many, a bad or repeated label, no metric, an unknown metric or stage, a missing
        ``before`` or ``after``, values that are not finite numbers ≥ 0, fewer than two or
        more than :data:`MAX_VALUES_PER_STAGE`, stages of unequal length, more than
        :data:`MAX_VALUES` values in all.
    """
    errors: list[tuple[Loc, str]] = []
    labels = [label for label, _metrics in points]

    def bad(loc: Loc, message: str) -> None:
        # The loc stays a machine path for clients; the message is for the operator.
        errors.append((loc, f"{point_words(loc, labels)}: {message}"))

    if len(points) == 0:
        bad(("points",), "give at least one measuring point")
    if len(points) > MAX_POINTS:
        bad(("points",), f"at most {MAX_POINTS} measuring points, got {len(points)}")
    seen: dict[str, int] = {}
    total = 0
    out: dict[str, dict[str, dict[str, FloatArray]]] = {}
    for k, (label, metrics) in enumerate(points[:MAX_POINTS]):
        where: Loc = ("points", k)
        problem = _label_error(label)
        if problem is not None:
            bad((*where, "point"), problem)
        elif label in seen:
            bad(
                (*where, "point"),
                f"{label} is given twice (also measuring point {seen[label] + 1})",
            )
        else:
            seen[label] = k
        if not metrics:
            bad(where, f"give {' or '.join(METRICS)} (or both)")
            continue
        checked: dict[str, dict[str, FloatArray]] = {}
        for metric, stages in metrics.items():
            if metric not in METRICS:
                bad((*where, metric), f"unknown metric, expected {' or '.join(METRICS)}")
                continue
            ok = True
            for stage in ("before", "after"):
                if stage not in stages:
                    bad((*where, metric, stage), "required: each metric needs before and after")
                    ok = False
            for stage, values in stages.items():
                if stage not in STAGES:
                    bad((*where, metric, stage), f"unknown stage, expected {', '.join(STAGES)}")
                    ok = False
                    continue
                found = _value_error(values)
                if found is not None:
                    i, message = found
                    bad(
                        (*where, metric, stage) if i is None else (*where, metric, stage, i),
                        message,
                    )
                    ok = False
            if not ok:
                continue
            n_before = len(stages["before"])
            for stage in ("baseline", "after"):
                if stage in stages and len(stages[stage]) != n_before:
                    bad(
                        (*where, metric, stage),
                        f"{len(stages[stage])} values, but before has {n_before}: paired "
                        "stages need one value per sub-measurement each",
                    )
                    ok = False
            if ok:
                checked[metric] = {
                    s: np.asarray(stages[s], dtype=np.float64) for s in STAGES if s in stages
                }
                total += sum(len(v) for v in stages.values())
        if isinstance(label, str):
            out[label] = checked
    if total > MAX_VALUES:
        bad(("points",), f"at most {MAX_VALUES} values in all, got {total}")
    if errors:
        raise InvalidInputError(errors)
    return check_roughness_input(out)


def _points_of(data: Mapping[str, Mapping[str, Mapping[str, Any]]]) -> PointsInput:
    return [
        (point, {m: {s: [float(v) for v in vs] for s, vs in st.items()} for m, st in ms.items()})
        for point, ms in data.items()
    ]


# --- roughness: storage -----------------------------------------------------------------------


def _stored_roughness(session: Session, job_id: int) -> dict[str, dict[str, dict[str, FloatArray]]]:
    rows = session.execute(
        select(
            RoughnessMeasurement.point,
            RoughnessMeasurement.metric,
            RoughnessMeasurement.stage,
            RoughnessMeasurement.value_um,
        )
        .where(RoughnessMeasurement.job_id == job_id)
        .order_by(
            RoughnessMeasurement.point_order,
            RoughnessMeasurement.metric,
            RoughnessMeasurement.stage,
            RoughnessMeasurement.index,
        )
    ).all()
    values: dict[str, dict[str, dict[str, list[float]]]] = {}
    for point, metric, stage, value in rows:
        values.setdefault(point, {}).setdefault(metric, {}).setdefault(stage, []).append(value)
    return {
        p: {m: {s: np.asarray(v, dtype=np.float64) for s, v in st.items()} for m, st in ms.items()}
        for p, ms in values.items()
    }


def _roughness_state(data: Mapping[str, Mapping[str, Mapping[str, FloatArray]]]) -> dict[str, Any]:
    count = sum(len(v) for ms in data.values() for st in ms.values() for v in st.values())
    return {"points": list(data), "values": count}


def _store(
    session: Session, actor: User, job: Job, data: dict[str, dict[str, dict[str, FloatArray]]]
) -> None:
    old = _stored_roughness(session, job.id)
    session.execute(delete(RoughnessMeasurement).where(RoughnessMeasurement.job_id == job.id))
    rows = [
        {
            "job_id": job.id,
            "point": point,
            "point_order": order,
            "metric": metric,
            "stage": stage,
            "index": i,
            "value_um": float(value),
        }
        for order, (point, metrics) in enumerate(data.items())
        for metric, stages in metrics.items()
        for stage, values in stages.items()
        for i, value in enumerate(values.tolist())
    ]
    session.execute(insert(RoughnessMeasurement), rows)
    audit(
        session,
        actor,
        "report.roughness",
        OBJECT_TYPE,
        job.id,
        _roughness_state(old) if old else None,
        _roughness_state(data),
    )
    session.flush()


def replace_roughness(
    session: Session,
    actor: User,
    job_id: int,
    points: PointsInput,
    holm_family: str = "table",
) -> dict[str, Any]:
    """Replace the job's roughness data with ``points`` (:func:`check_points`); audited.

    Returns :func:`roughness_view` of the stored data. Raises 404 for no job, 409 for a job
    that has not run and ended, 422 (:func:`check_points`) for bad input, storing nothing.
    """
    job = _writable_job(session, actor, job_id)
    data = check_points(points)
    _check_family(holm_family)
    _store(session, actor, job, data)
    return _points_json(_roughness_of(job.id, data, holm_family))


def replace_roughness_csv(
    session: Session, actor: User, job_id: int, text: str, holm_family: str = "table"
) -> dict[str, Any]:
    """:func:`replace_roughness` from CSV text (``point,metric,stage,value``,
    :func:`app.roughness_csv.parse_roughness_csv`); a bad file is a 422 naming its row."""
    job = _writable_job(session, actor, job_id)
    try:
        parsed = parse_roughness_csv(text)
    except RoughnessCsvError as e:
        raise InvalidInputError([(("body",), f"CSV file: {e}")]) from None
    for label in parsed:
        problem = _label_error(label)
        if problem is not None:
            raise InvalidInputError(
                [(("body",), f"CSV file: measuring point {label[:80]!r}: {problem}")]
            )
    try:
        data = check_points(_points_of(parsed))
    except InvalidInputError as e:
        # The messages name the point, metric and stage in words; a CSV's loc is its body.
        raise InvalidInputError([(("body",), msg) for _loc, msg in e.errors]) from None
    _check_family(holm_family)
    _store(session, actor, job, data)
    return _points_json(_roughness_of(job.id, data, holm_family))


def _check_family(holm_family: str) -> None:
    if holm_family not in HOLM_FAMILIES:
        raise InvalidInputError(
            [(("holm_family",), f"holm_family: must be one of {', '.join(HOLM_FAMILIES)}")]
        )


def _summary_json(s: Summary | None) -> dict[str, Any] | None:
    if s is None:
        return None
    return {"mean": _finite(s.mean), "sd": _finite(s.sd), "n": s.n}


def _paired_json(r: PairedResult | None, p_adj: float | None) -> dict[str, Any] | None:
    if r is None:
        return None
    return {
        "n": r.n,
        "mean_difference": _finite(r.mean_difference),
        "sd_difference": _finite(r.sd_difference),
        "t": _finite(r.t),
        "df": r.df,
        "p": _finite(r.p),
        "p_adj": _finite(p_adj),
        "d_z": _finite(r.d_z),
        "d_av": _finite(r.d_av),
    }


def _row_json(row: RoughnessRow) -> dict[str, Any]:
    return {
        "point": row.point,
        "metric": row.metric,
        "n": row.after.n,
        "before": _summary_json(row.before),
        "baseline": _summary_json(row.baseline),
        "after": _summary_json(row.after),
        "after_vs_before": _paired_json(row.after_vs_before, row.p_adj_after_vs_before),
        "after_vs_baseline": _paired_json(row.after_vs_baseline, row.p_adj_after_vs_baseline),
    }


def _roughness_of(
    job_id: int, data: Mapping[str, Mapping[str, Mapping[str, FloatArray]]], holm_family: str
) -> dict[str, Any]:
    rows = roughness_table(data, holm_family=holm_family) if data else []  # type: ignore[arg-type]
    table = [_row_json(r) for r in rows]
    tests = sum(
        1
        for r in rows
        for p in (r.p_adj_after_vs_before, r.p_adj_after_vs_baseline)
        if p is not None and not math.isnan(p)
    )
    return {
        "job_id": job_id,
        "holm_family": holm_family,
        "tests": tests,
        "points": [
            {
                "point": point,
                **{
                    metric: (
                        None
                        if metric not in metrics
                        else {s: metrics[metric].get(s, None) for s in STAGES}
                    )
                    for metric in METRICS
                },
            }
            for point, metrics in data.items()
        ],
        "table": table,
    }


def _points_json(view: dict[str, Any]) -> dict[str, Any]:
    """Arrays in ``points`` as lists (JSON)."""
    for point in view["points"]:
        for metric in METRICS:
            stages = point[metric]
            if stages is not None:
                point[metric] = {
                    s: None if v is None else [float(x) for x in v] for s, v in stages.items()
                }
    return view


def roughness_view(
    session: Session, actor: User, job_id: int, holm_family: str = "table"
) -> dict[str, Any]:
    """The job's roughness data and its statistics (the module docstring: the Holm family).

    ``{job_id, holm_family, tests, points: [{point, Ra, Rz}], table: [row]}``; a job without
    data has empty ``points`` and ``table``.
    """
    _check_family(holm_family)
    job = _job(session, actor, job_id)
    return _points_json(_roughness_of(job.id, _stored_roughness(session, job.id), holm_family))


# --- height maps and removal -----------------------------------------------------------------


def _count_rows(text: str) -> int:
    return text.count("\n") + (0 if text.endswith("\n") else 1)


def store_height_maps(
    session: Session,
    engine: Engine,
    actor: User,
    job_id: int,
    before: str,
    after: str,
    *,
    time_s: float | None = None,
    filenames: tuple[str, str] = ("", ""),
) -> dict[str, Any]:
    """Replace the job's before and after height maps (CSV text, ``x_mm,y_mm,z_mm``); audited.

    ``time_s`` is the polishing time for the MRR, s; None: the job's polish-phase duration
    (module docstring). Returns :func:`removal_view`. 404 no job, 409 a job that has not run
    and ended, 422 naming ``before``, ``after`` (with the row) or ``time_s``, storing nothing.
    """
    job = _writable_job(session, actor, job_id)
    errors: list[tuple[Loc, str]] = []
    maps: dict[str, HeightMap] = {}
    for stage, text in (("before", before), ("after", after)):
        if _count_rows(text) > MAX_NODES + 1:
            errors.append(((stage,), f"Height map {stage}: more than {MAX_NODES:,} nodes"))
            continue
        try:
            maps[stage] = parse_height_map_csv(text)
        except RoughnessCsvError as e:
            errors.append(((stage,), f"Height map {stage}: {e}"))
    if time_s is not None and (
        isinstance(time_s, bool) or not math.isfinite(time_s) or not time_s > 0
    ):
        errors.append((("time_s",), f"Polishing time: must be a finite time > 0 s, got {time_s}"))
    if not errors:
        try:
            check_same_grid(maps["before"], maps["after"])
        except ValueError as e:
            errors.append((("after",), f"Height maps: {e}"))
    if errors:
        raise InvalidInputError(errors)

    old = _stored_maps(session, job.id)
    session.execute(delete(JobHeightMap).where(JobHeightMap.job_id == job.id))
    for (stage, hm), name in zip(maps.items(), filenames, strict=True):
        session.add(
            JobHeightMap(
                job_id=job.id,
                stage=stage,
                filename=name[:255],
                x0_mm=hm.x0_mm,
                y0_mm=hm.y0_mm,
                dx_mm=hm.dx_mm,
                dy_mm=hm.dy_mm,
                nx=int(hm.z_mm.shape[1]),
                ny=int(hm.z_mm.shape[0]),
                z=np.ascontiguousarray(hm.z_mm, dtype="<f8").tobytes(),
                time_s=None if time_s is None else float(time_s),
            )
        )
    session.flush()
    view = _removal_of(engine, job, _stored_maps(session, job.id))
    assert view is not None
    audit(
        session,
        actor,
        "report.height_maps",
        OBJECT_TYPE,
        job.id,
        None if not old else _maps_state(old),
        _maps_state(_stored_maps(session, job.id)),
    )
    return view


def _stored_maps(session: Session, job_id: int) -> dict[str, JobHeightMap]:
    rows = session.scalars(select(JobHeightMap).where(JobHeightMap.job_id == job_id)).all()
    return {r.stage: r for r in rows}


def _maps_state(maps: Mapping[str, JobHeightMap]) -> dict[str, Any]:
    return {
        stage: {"filename": m.filename, "nx": m.nx, "ny": m.ny, "time_s": m.time_s}
        for stage, m in maps.items()
    }


def _height_map(row: JobHeightMap) -> HeightMap:
    z = np.frombuffer(row.z, dtype="<f8").reshape(row.ny, row.nx).astype(np.float64)
    return HeightMap(x0_mm=row.x0_mm, y0_mm=row.y0_mm, dx_mm=row.dx_mm, dy_mm=row.dy_mm, z_mm=z)


def _tick_durations(t: FloatArray) -> FloatArray:
    if t.shape[0] < 2:
        return np.zeros_like(t)
    steps = np.diff(t)
    return np.append(steps, steps[-1])


def _phase_times(cols: Mapping[str, FloatArray]) -> dict[str, float]:
    """Seconds in each phase of :data:`core.metrics.PHASES` that the telemetry has."""
    t = cols.get("t_s", np.empty(0))
    if t.shape[0] == 0:
        return {}
    durations = _tick_durations(t)
    codes = cols["phase"]
    out = {}
    for name in PHASES:
        mask = codes == PHASE_CODES[name]
        if mask.any():
            out[name] = float(np.sum(durations[mask]))
    return out


def _removal_of(
    engine: Engine,
    job: Job,
    maps: Mapping[str, JobHeightMap],
    cols: Mapping[str, FloatArray] | None = None,
    *,
    with_depth: bool = False,
) -> dict[str, Any] | None:
    if set(maps) != {"before", "after"}:
        return None
    before, after = maps["before"], maps["after"]
    given = after.time_s
    if given is not None:
        time_s: float | None = given
        source: str | None = "given"
    else:
        if cols is None:
            cols = read_telemetry(engine, job.id) if job.state not in NOT_RUN_STATES else {}
        polish = _phase_times(cols).get("polish")
        time_s = polish if polish is not None and polish > 0 else None
        source = None if time_s is None else "polish_phase"
    r = removal_from_maps(_height_map(before), _height_map(after), time_s)
    out: dict[str, Any] = {
        "job_id": job.id,
        "grid": {
            "x0_mm": before.x0_mm,
            "y0_mm": before.y0_mm,
            "dx_mm": before.dx_mm,
            "dy_mm": before.dy_mm,
            "nx": before.nx,
            "ny": before.ny,
        },
        "files": {"before": before.filename, "after": after.filename},
        "area_mm2": r.area_mm2,
        "removed_volume_mm3": r.removed_volume_mm3,
        "added_volume_mm3": r.added_volume_mm3,
        "net_volume_mm3": r.net_volume_mm3,
        "removed_depth_mm": r.removed_volume_mm3 / r.area_mm2,
        "mean_depth_mm": r.mean_depth_mm,
        "max_depth_mm": r.max_depth_mm,
        "time_s": r.time_s,
        "time_source": source,
        "mrr_mm3_per_s": r.mrr_mm3_per_s,
    }
    if with_depth:
        out["_depth_mm"] = r.depth_mm
    return out


def removal_view(session: Session, engine: Engine, actor: User, job_id: int) -> dict[str, Any]:
    """The removal between the job's height maps (module docstring: the polishing time).

    404 for no job or a job without both maps.
    """
    job = _job(session, actor, job_id)
    view = _removal_of(engine, job, _stored_maps(session, job.id))
    if view is None:
        raise ReportNotFoundError(f"job {job.id} has no height maps: upload before and after")
    return view


# --- the report -------------------------------------------------------------------------------


def _telemetry_summary(job: Job, cols: Mapping[str, FloatArray] | None) -> dict[str, Any]:
    counts = dict((job.metrics or {}).get("telemetry", {}))
    t = np.empty(0) if cols is None else cols.get("t_s", np.empty(0))
    phases = {} if cols is None else _phase_times(cols)
    return {
        "rows": int(t.shape[0]),
        "duration_s": float(t[-1] - t[0]) if t.shape[0] > 1 else None,
        "phases_s": phases,
        "polish_time_s": phases.get("polish"),
        "dropped": counts.get("dropped"),
        "chunks": counts.get("chunks"),
    }


def _recipe(session: Session, job: Job) -> tuple[RecipeVersion, Recipe]:
    version = session.get(RecipeVersion, job.recipe_version_id)
    assert version is not None  # a foreign key
    return version, version.recipe


def _operator(session: Session, job: Job, created_by: str | None) -> str | None:
    """Who started the job (its ``job.start`` audit row), else who created it: the person
    at the cell, where an MES created the job."""
    name = session.scalar(
        select(User.username)
        .join(AuditLog, AuditLog.actor_id == User.id)
        .where(
            AuditLog.action == "job.start",
            AuditLog.object_type == OBJECT_TYPE,
            AuditLog.object_id == str(job.id),
        )
        .order_by(AuditLog.id.desc())
        .limit(1)
    )
    return name if name is not None else created_by


def _workpiece(session: Session, job: Job) -> dict[str, Any] | None:
    path = session.get(TaughtPath, job.path_id)
    if path is None or path.workpiece_id is None:
        return None
    wp = session.get(Workpiece, path.workpiece_id)
    return None if wp is None else {"id": wp.id, "name": wp.name}


def _job_json(session: Session, job: Job) -> dict[str, Any]:
    (view,) = job_svc.views(session, [job])
    version, recipe = _recipe(session, job)
    return {
        "id": job.id,
        "state": job.state,
        "phase": job.phase,
        "reason": job.reason,
        "path_id": job.path_id,
        "path_name": view.path_name,
        "path_version": job.path_version,
        "workpiece": _workpiece(session, job),
        "cell": job.cell,
        "mes_reference": job.mes_reference,
        "created_by": view.created_by,
        "operator": _operator(session, job, view.created_by),
        "created_at": job.created_at,
        "started_at": job.started_at,
        "finished_at": job.finished_at,
        "recipe": {
            "id": recipe.id,
            "name": recipe.name,
            "version": version.version,
            "version_id": version.id,
            "force_n": version.force_n,
            "v_max_mm_per_s": version.v_max_mm_per_s,
            "duration_s": version.duration_s,
            "controller": version.controller,
            "abrasive_grit": version.abrasive_grit,
            "air_pressure_bar": version.air_pressure_bar,
            "tool_speed_rpm": version.tool_speed_rpm,
            "force_ramp_s": version.force_ramp_s,
            "contact_threshold_n": version.contact_threshold_n,
        },
    }


def _ended(job: Job) -> str:
    return f"the job {job.state}" + (f" ({job.reason})" if job.reason else "")


def _missing(job: Job, telemetry: Mapping[str, Any], metrics: Mapping[str, Any]) -> list[str]:
    """What this report cannot show, and why, in sentences for the page and the PDF: a job
    that failed or was stopped has telemetry up to its end, and the metrics of phases it
    never reached are not defined."""
    if job.state in NOT_RUN_STATES:
        return [f"The job has not run ({job.state}): there is no telemetry, plot or metric yet."]
    out: list[str] = []
    if job.state == "running":
        out.append("The job is still running: the numbers are what is stored so far.")
    if telemetry["rows"] == 0:
        out.append(
            f"No telemetry was stored: {_ended(job)} before its first ticks were written, so "
            "there are no plots and no metrics."
        )
        return out
    phases = telemetry["phases_s"]
    reached = [p for p in PHASES if p in phases]
    if "polish" not in phases:
        last = reached[-1] if reached else "first"
        out.append(
            f"The tool never polished: {_ended(job)} in the {last} phase. The force, path and "
            "speed metrics are measured over the polish phase, so they are not defined; the "
            f"plots show the {', '.join(reached) or 'recorded'} phase"
            f"{'s' if len(reached) != 1 else ''}."
        )
    elif job.state in ("stopped", "failed", "interrupted"):
        out.append(
            f"The path was not finished: {_ended(job)} after {_fmt(phases['polish'])} s of "
            "polishing. The metrics cover what was polished."
        )
    if not any(p in phases for p in CONTACT_PHASES):
        out.append("The tool never touched the part: the 3D path has no force colouring.")
    if metrics.get("error"):
        out.append(f"The metrics could not be computed: {metrics['error']}.")
    return out


def _links(job_id: int, has_run: bool) -> dict[str, Any]:
    base = f"/api/v1/reports/{job_id}"
    return {
        "plots": {name: f"{base}/plots/{name}.svg" for name in PLOTS} if has_run else {},
        "pdf": f"{base}/report.pdf" if has_run else None,
        "csv": f"{base}/report.csv",
        "telemetry": f"/api/v1/jobs/{job_id}/telemetry" if has_run else None,
    }


def _report(
    session: Session,
    engine: Engine,
    actor: User,
    job: Job,
    nominal_period_s: float | None,
    holm_family: str,
    *,
    with_depth: bool = False,
    cols: Mapping[str, FloatArray] | None = None,
) -> dict[str, Any]:
    has_run = job.state not in NOT_RUN_STATES
    if has_run and cols is None:
        cols = read_telemetry(engine, job.id)
    if has_run:
        view = job_results.job_metrics_view(session, engine, actor, job.id, nominal_period_s)
        values = view["metrics"]
        metrics: dict[str, Any] = {
            "final": view["final"],
            "values": {name: _finite(values.get(name)) for name in METRIC_NAMES},
            "units": METRIC_UNITS,
            "error": values.get("error"),
        }
    else:
        metrics = {
            "final": False,
            "values": dict.fromkeys(METRIC_NAMES),
            "units": METRIC_UNITS,
            "error": None,
        }
    data = _stored_roughness(session, job.id)
    job_json = _job_json(session, job)
    telemetry = _telemetry_summary(job, cols)
    return {
        "job": job_json,
        "has_run": has_run,
        "verdict": verdict(job.state, job.reason, job_json["recipe"]["force_n"], metrics["values"]),
        "missing": _missing(job, telemetry, metrics),
        "metrics": metrics,
        "telemetry": telemetry,
        "roughness": _points_json(_roughness_of(job.id, data, holm_family)) if data else None,
        "removal": _removal_of(
            engine, job, _stored_maps(session, job.id), cols or {}, with_depth=with_depth
        ),
        "links": _links(job.id, has_run),
    }


def report_data(
    session: Session,
    engine: Engine,
    actor: User,
    job_id: int,
    *,
    nominal_period_s: float | None = None,
    holm_family: str = "table",
) -> dict[str, Any]:
    """Everything the report page shows: ``{job, has_run, metrics, telemetry, roughness,
    removal, links}`` (the module docstring). ``roughness`` and ``removal`` are None without
    data; a job that never ran has null metrics and no plots."""
    _check_family(holm_family)
    job = _job(session, actor, job_id)
    return _report(session, engine, actor, job, nominal_period_s, holm_family)


def finished_jobs(
    session: Session, actor: User, *, limit: int = 50, offset: int = 0
) -> tuple[list[job_svc.JobView], int]:
    """Jobs that ran and ended (done, stopped, failed, interrupted), newest first."""
    require(actor, READ_ROLES)
    rows, total = job_svc.list_jobs(
        session, actor, job_svc.JobFilter(states=FINISHED_STATES), limit=limit, offset=offset
    )
    return job_svc.views(session, rows), total


# --- comparison -------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Row:
    section: str
    name: str
    unit: str
    a: float | None
    b: float | None


def _compare_rows(ra: dict[str, Any], rb: dict[str, Any]) -> list[_Row]:
    rows = [
        _Row("metrics", n, METRIC_UNITS[n], ra["metrics"]["values"][n], rb["metrics"]["values"][n])
        for n in METRIC_NAMES
    ]
    rows.append(
        _Row(
            "telemetry",
            "polish_time_s",
            "s",
            ra["telemetry"]["polish_time_s"],
            rb["telemetry"]["polish_time_s"],
        )
    )
    for name in ("removed_volume_mm3", "net_volume_mm3", "removed_depth_mm", "mrr_mm3_per_s"):
        va = None if ra["removal"] is None else ra["removal"][name]
        vb = None if rb["removal"] is None else rb["removal"][name]
        rows.append(_Row("removal", name, REMOVAL_UNITS[name], va, vb))

    def means(report: dict[str, Any]) -> dict[tuple[str, str, str], float | None]:
        out: dict[tuple[str, str, str], float | None] = {}
        for row in (report["roughness"] or {}).get("table", []):
            for stage in ("before", "baseline", "after"):
                if row[stage] is not None:
                    out[row["point"], row["metric"], stage] = row[stage]["mean"]
        return out

    ma, mb = means(ra), means(rb)
    for key in [k for k in ma if k in mb]:
        point, metric, stage = key
        rows.append(_Row("roughness", f"{point} {metric} {stage} mean", "µm", ma[key], mb[key]))
    return rows


def compare(
    session: Session,
    engine: Engine,
    actor: User,
    a: int,
    b: int,
    *,
    nominal_period_s: float | None = None,
) -> dict[str, Any]:
    """Two jobs side by side: ``{a, b, rows: [{section, name, unit, a, b, difference,
    relative_pct}]}``; ``difference = b - a``, ``relative_pct = (b - a) / |a| · 100`` (None
    where a value is missing or ``a = 0``). Rows: the metrics, the polish time, the removal
    and the roughness means of the points and metrics both jobs have."""
    require(actor, READ_ROLES)
    errors: list[tuple[Loc, str]] = []
    jobs: dict[str, Job] = {}
    for name, job_id in (("a", a), ("b", b)):
        try:
            jobs[name] = job_svc.get_job(session, actor, job_id)
        except NotFoundError as e:
            errors.append(((name,), f"{name}: {e}"))
    if errors:
        raise ReportNotFoundError("; ".join(m for _l, m in errors))
    ra = _report(session, engine, actor, jobs["a"], nominal_period_s, "table")
    rb = _report(session, engine, actor, jobs["b"], nominal_period_s, "table")
    rows = []
    for row in _compare_rows(ra, rb):
        va, vb = _finite(row.a), _finite(row.b)
        diff = None if va is None or vb is None else vb - va
        rel = None if diff is None or va in (None, 0.0) else diff / abs(va) * 100.0
        rows.append(
            {
                "section": row.section,
                "name": row.name,
                "unit": row.unit,
                "a": va,
                "b": vb,
                "difference": diff,
                "relative_pct": rel,
            }
        )
    return {
        "a": {k: ra[k] for k in ("job", "has_run", "links")},
        "b": {k: rb[k] for k in ("job", "has_run", "links")},
        "rows": rows,
    }


# --- CSV export -------------------------------------------------------------------------------

CSV_COLUMNS = ("section", "point", "metric", "stage", "quantity", "value", "unit")


def _cell(value: object) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return "" if not math.isfinite(value) else f"{value:.9g}"
    if hasattr(value, "isoformat"):
        return str(value.isoformat())
    return str(value)


def report_csv(report: Mapping[str, Any]) -> str:
    """The report as one long table, header :data:`CSV_COLUMNS` (docs/reports.md):

    - ``job``: ``quantity`` id, state, path_id, recipe, recipe_version, controller, force_n,
      started_at, finished_at…;
    - ``metrics``: each metric of :data:`core.metrics.METRIC_NAMES` (empty value: undefined);
    - ``telemetry``: rows, duration_s, polish_time_s and ``phase_s`` per phase (``stage``);
    - ``roughness``: per point and metric, ``stage`` before/baseline/after with ``quantity``
      mean, sd, n (µm), then ``stage`` after_vs_before/after_vs_baseline with n,
      mean_difference, sd_difference, t, df, p, p_adj, d_z, d_av, and the Holm family;
    - ``removal``: the grid and the numbers of :func:`removal_view`.
    """
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(CSV_COLUMNS)

    def row(section: str, quantity: str, value: object, unit: str = "", **where: str) -> None:
        w.writerow(
            [
                section,
                where.get("point", ""),
                where.get("metric", ""),
                where.get("stage", ""),
                quantity,
                _cell(value),
                unit,
            ]
        )

    job = report["job"]
    recipe = job["recipe"]
    for key in ("id", "state", "reason", "path_id", "path_version", "cell", "mes_reference"):
        row("job", key, job[key])
    row("job", "recipe", recipe["name"])
    row("job", "recipe_version", recipe["version"])
    row("job", "controller", recipe["controller"])
    row("job", "force_n", recipe["force_n"], "N")
    row("job", "v_max_mm_per_s", recipe["v_max_mm_per_s"], "mm/s")
    for key in ("created_at", "started_at", "finished_at"):
        row("job", key, job[key])
    for name in METRIC_NAMES:
        row("metrics", name, report["metrics"]["values"][name], METRIC_UNITS[name])
    tel = report["telemetry"]
    row("telemetry", "rows", tel["rows"])
    row("telemetry", "duration_s", tel["duration_s"], "s")
    row("telemetry", "polish_time_s", tel["polish_time_s"], "s")
    for phase, seconds in tel["phases_s"].items():
        row("telemetry", "phase_s", seconds, "s", stage=phase)
    rough = report["roughness"]
    if rough is not None:
        row("roughness", "holm_family", rough["holm_family"])
        row("roughness", "tests", rough["tests"])
        for r in rough["table"]:
            at = {"point": r["point"], "metric": r["metric"]}
            for stage in ("before", "baseline", "after"):
                if r[stage] is not None:
                    for q in ("mean", "sd"):
                        row("roughness", q, r[stage][q], "µm", stage=stage, **at)
                    row("roughness", "n", r[stage]["n"], stage=stage, **at)
            for comparison in ("after_vs_before", "after_vs_baseline"):
                c = r[comparison]
                if c is None:
                    continue
                for q in ("n", "mean_difference", "sd_difference", "t", "df", "p", "p_adj"):
                    unit = "µm" if q in ("mean_difference", "sd_difference") else ""
                    row("roughness", q, c[q], unit, stage=comparison, **at)
                for q in ("d_z", "d_av"):
                    row("roughness", q, c[q], stage=comparison, **at)
    rem = report["removal"]
    if rem is not None:
        for key, value in rem["grid"].items():
            row("removal", key, value, "mm" if key.endswith("_mm") else "")
        for key, unit in REMOVAL_UNITS.items():
            row("removal", key, rem[key], unit)
        row("removal", "time_source", rem["time_source"])
    return out.getvalue()


# --- plots ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Series:
    """A job's telemetry, decimated and in plot units (s, N, mm, mm/s)."""

    t: FloatArray
    phases: list[str]
    force_measured_n: FloatArray
    force_desired_n: FloatArray
    along_act_mm: FloatArray
    along_cmd_mm: FloatArray
    lateral_mm: FloatArray
    v_plan_mm_per_s: FloatArray
    v_act_mm_per_s: FloatArray
    p_act_mm: FloatArray
    force_error_n: FloatArray

    @property
    def n(self) -> int:
        return int(self.t.shape[0])


def _xyz(cols: Mapping[str, FloatArray], prefix: str) -> FloatArray:
    return np.column_stack([cols[f"{prefix}_x_m"], cols[f"{prefix}_y_m"], cols[f"{prefix}_z_m"]])


def _series(cols: Mapping[str, FloatArray], max_points: int = PLOT_POINTS) -> _Series:
    from app.plots import decimate
    from app.worker.telemetry import phase_names

    t_all = cols.get("t_s", np.empty(0))
    n = int(t_all.shape[0])
    k = decimate(max(n, 1), max_points)
    t = t_all[k] - (t_all[0] if n else 0.0)
    plan = _xyz(cols, "plan")[k]
    act = _xyz(cols, "act")[k]
    cmd = _xyz(cols, "cmd")[k]
    axis = np.column_stack([cols["axis_x"], cols["axis_y"], cols["axis_z"]])[k]
    norm = np.linalg.norm(axis, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        axis = axis / np.where(norm > 0, norm, np.nan)[:, np.newaxis]
    d_act = act - plan
    d_cmd = cmd - plan
    along_act = np.einsum("ij,ij->i", d_act, axis)
    along_cmd = np.einsum("ij,ij->i", d_cmd, axis)
    lateral = np.linalg.norm(tangential(d_act, axis), axis=1)
    if t.shape[0] > 1:
        dt = np.diff(t)
        step = tangential(np.diff(act, axis=0), axis[:-1])
        with np.errstate(invalid="ignore", divide="ignore"):
            v = np.linalg.norm(step, axis=1) / dt
        v_act = np.append(v, np.nan)
    else:
        v_act = np.full(t.shape[0], np.nan)
    f_meas = cols["force_measured_n"][k]
    f_des = cols["force_desired_n"][k]
    return _Series(
        t=t,
        phases=phase_names(cols["phase"][k]),
        force_measured_n=f_meas,
        force_desired_n=f_des,
        along_act_mm=along_act * MM_PER_M,
        along_cmd_mm=along_cmd * MM_PER_M,
        lateral_mm=lateral * MM_PER_M,
        v_plan_mm_per_s=cols["v_plan_m_per_s"][k] * MM_PER_M,
        v_act_mm_per_s=v_act * MM_PER_M,
        p_act_mm=act * MM_PER_M,
        force_error_n=np.abs(f_meas - f_des),
    )


def _figure(rows: int) -> tuple[Figure, list[Axes]]:
    """:func:`app.plots._figure` without its layout engine: fixed margins cost nothing, the
    constrained layout measures every tick label first and takes half the drawing time."""
    from matplotlib.figure import Figure

    height = 3.2 * rows
    fig = Figure(figsize=(10, height), dpi=100)
    fig.subplots_adjust(
        left=0.08, right=0.98, top=1 - 0.35 / height, bottom=0.45 / height, hspace=0.25
    )
    axes = [fig.add_subplot(rows, 1, i + 1) for i in range(rows)]
    return fig, axes


def _empty(ax: Axes, what: str = "no telemetry recorded") -> None:
    ax.text(0.5, 0.5, what, ha="center", va="center", transform=ax.transAxes, color="0.4")


def _finish_axes(axes: list[Axes], title: str) -> None:
    """Title, labels, grid and legends. The title and the axis labels get fixed places: left
    to themselves, matplotlib measures every tick label to place them, a third of a plot's
    drawing time."""
    axes[0].set_title(title, y=1.0, pad=6)
    axes[-1].set_xlabel("t (s)")
    bottom = axes[-1]
    height_in = bottom.get_position().height * float(bottom.get_figure().get_figheight())  # type: ignore[union-attr]
    bottom.xaxis.set_label_coords(0.5, -0.36 / height_in)
    for ax in axes:
        ax.yaxis.set_label_coords(-0.055, 0.5)
        ax.locator_params(nbins=6)  # each tick is a line, a grid line and a text to lay out
        ax.grid(True, lw=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="lower right", fontsize=8)


def _force_figure(s: _Series, title: str) -> Figure:
    from app.plots import _phase_spans

    fig, (ax,) = _figure(1)
    if s.n > 1:
        _phase_spans(ax, s.t, s.phases)
        ax.plot(s.t, s.force_measured_n, lw=0.7, color="C0", label="measured")
        ax.plot(s.t, s.force_desired_n, lw=1.0, color="C3", label="desired")
    else:
        _empty(ax)
    ax.set_ylabel("force along tool axis (N)")
    _finish_axes([ax], f"{title}: force")
    return fig


def _position_figure(s: _Series, title: str) -> Figure:
    from app.plots import _phase_spans

    fig, (top, bottom) = _figure(2)
    if s.n > 1:
        _phase_spans(top, s.t, s.phases)
        top.plot(s.t, s.along_cmd_mm, lw=1.0, color="C1", label="commanded - planned")
        top.plot(s.t, s.along_act_mm, lw=1.0, color="C0", label="actual - planned")
        _phase_spans(bottom, s.t, s.phases, label=False)
        bottom.plot(s.t, s.lateral_mm, lw=1.0, color="C2", label="actual - planned, lateral")
    else:
        _empty(top)
        _empty(bottom)
    top.set_ylabel("along the tool axis (mm)")
    bottom.set_ylabel("lateral, tangent plane (mm)")
    _finish_axes([top, bottom], f"{title}: deviation from the plan")
    return fig


def _speed_figure(s: _Series, title: str) -> Figure:
    from app.plots import _phase_spans

    fig, (ax,) = _figure(1)
    if s.n > 1:
        _phase_spans(ax, s.t, s.phases)
        ax.plot(s.t, s.v_act_mm_per_s, lw=0.8, color="C0", label="actual TCP (tangential)")
        ax.plot(s.t, s.v_plan_mm_per_s, lw=1.0, color="C3", label="planned")
    else:
        _empty(ax)
    ax.set_ylabel("path speed (mm/s)")
    _finish_axes([ax], f"{title}: speed")
    return fig


CONTACT_PHASES = ("contact", "ramp", "polish")


def _path3d_figure(s: _Series, title: str) -> Figure:
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.art3d import Line3DCollection  # type: ignore[import-untyped]

    fig = Figure(figsize=(9, 6.4), dpi=100)
    fig.subplots_adjust(left=0.0, right=0.95, top=0.93, bottom=0.02)
    ax = fig.add_subplot(1, 1, 1, projection="3d")
    fig.suptitle(f"{title}: TCP path", fontsize=12)
    p = s.p_act_mm
    ok: npt.NDArray[np.bool_] = np.all(np.isfinite(p), axis=1)
    if s.n > 1 and ok.sum() > 1:
        seg = np.stack([p[:-1], p[1:]], axis=1)
        good = ok[:-1] & ok[1:]
        contact: npt.NDArray[np.bool_] = np.isin(np.asarray(s.phases[:-1]), CONTACT_PHASES) & good
        other = good & ~contact
        if other.any():
            free = Line3DCollection(seg[other], colors="0.65", linewidths=0.8)
            ax.add_collection3d(free)
        err = s.force_error_n[:-1]
        coloured = contact & np.isfinite(err)
        if coloured.any():
            # The scale ends at the 95th percentile: the spikes of first contact and the ramp
            # would otherwise leave the whole polish in the bottom colour.
            top = float(np.percentile(err[coloured], 95))
            peak = float(np.max(err[coloured]))
            norm = Normalize(vmin=0.0, vmax=top if top > 0 else 1.0)
            lines = Line3DCollection(
                seg[coloured], cmap="viridis", norm=norm, linewidths=2.5, rasterized=True
            )
            lines.set_array(err[coloured])
            ax.add_collection3d(lines)
            fig.colorbar(
                lines,
                ax=ax,
                orientation="horizontal",
                location="bottom",
                shrink=0.5,
                pad=0.02,
                aspect=40,
                extend="max" if peak > top else "neither",
                label="|F measured - F desired| in contact (N); grey: not in contact",
            )
        else:
            # An empty 3D collection cannot be projected (matplotlib concatenates its
            # segments): a job that ended before contact shows its free-space path only.
            fig.text(
                0.5,
                0.04,
                "grey: the path in free space; the tool never touched the part",
                ha="center",
                color="0.35",
            )
        # True scale, but no axis shorter than 30 % of the longest: a flat path stays
        # readable as a path on a plane, not a line on a degenerate box.
        lo, hi = np.min(p[ok], axis=0), np.max(p[ok], axis=0)
        centre = 0.5 * (lo + hi)
        big = max(float(np.max(hi - lo)), 1.0)
        half = np.maximum(0.5 * (hi - lo), 0.15 * big) * 1.05
        ax.set_xlim(centre[0] - half[0], centre[0] + half[0])
        ax.set_ylim(centre[1] - half[1], centre[1] + half[1])
        ax.set_zlim(centre[2] - half[2], centre[2] + half[2])
        ax.set_box_aspect((float(half[0]), float(half[1]), float(half[2])), zoom=1.15)
        ax.locator_params(nbins=5)
        ax.view_init(elev=28, azim=-55)
    else:
        ax.text2D(0.5, 0.5, "no positions recorded", ha="center", transform=ax.transAxes)
    ax.set_xlabel("x (mm)", labelpad=10)
    ax.set_ylabel("y (mm)", labelpad=10)
    ax.set_zlabel("z (mm)", labelpad=10)
    return fig


_FIGURES = {
    "force": _force_figure,
    "position": _position_figure,
    "speed": _speed_figure,
    "path3d": _path3d_figure,
}


def _title(session: Session, job: Job) -> str:
    version, recipe = _recipe(session, job)
    return f"job {job.id} ({recipe.name} v{version.version})"


def plot_svg(session: Session, engine: Engine, actor: User, job_id: int, name: str) -> bytes:
    """One plot of the job as SVG: ``force`` (measured and desired force, phases shaded),
    ``position`` (deviation from the plan along the tool axis and laterally, mm), ``speed``
    (planned and actual tangential TCP speed), ``path3d`` (the actual TCP path, coloured by
    ``|F measured - F desired|`` in contact). 404 no job, 409 a job that never ran."""
    if name not in _FIGURES:
        raise InvalidInputError([(("path", "plot"), f"plot: one of {', '.join(PLOTS)}")])
    job = _job(session, actor, job_id)
    _has_run(job)
    series = _series(read_telemetry(engine, job.id))
    title = _title(session, job)
    with _RENDER_LOCK:
        import matplotlib

        fig = _FIGURES[name](series, title)
        buf = io.BytesIO()
        with matplotlib.rc_context({"svg.fonttype": "none", "svg.hashsalt": "polishcell"}):
            fig.savefig(buf, format="svg", metadata={"Date": None})
    return buf.getvalue()


# --- PDF export -------------------------------------------------------------------------------

A4_LANDSCAPE = (11.69, 8.27)
#: The depth map in the PDF keeps at most this many nodes along each axis.
MAP_PIXELS = 300
TABLE_ROWS_PER_PAGE = 24


def _fmt(value: object) -> str:
    """A number for a table: integers as such, else four significant digits."""
    if value is None:
        return "–"
    if isinstance(value, int) and not isinstance(value, bool):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return "–"
        if value.is_integer() and abs(value) < 1e9:
            return str(int(value))
        return f"{value:.4g}"
    return str(value)


def _when(value: object) -> str:
    """A time as ``2024-05-01 08:00:00 UTC`` (an ISO text or a datetime), ``–`` for none."""
    if value is None or value == "":
        return "–"
    when = value if isinstance(value, datetime) else datetime.fromisoformat(str(value))
    if when.tzinfo is not None:
        when = when.astimezone(UTC)
    return when.strftime("%Y-%m-%d %H:%M:%S UTC")


def fmt_p(p: float | None) -> str:
    """A p-value as the paper prints it: ``<0.001`` below a thousandth."""
    if p is None or not math.isfinite(p):
        return "–"
    return "<0.001" if p < 0.001 else f"{p:.3f}"


def _mean_sd(s: dict[str, Any] | None) -> str:
    if s is None:
        return "–"
    return f"{_fmt(s['mean'])} ± {_fmt(s['sd'])}"


def _table(
    fig: Figure,
    x: float,
    top: float,
    header: list[str],
    rows: list[list[str]],
    *,
    linespacing: float = 2.5,
) -> float:
    """A table at ``(x, top)``: one multi-line text per column (header first), in a
    monospaced font, and rules between the rows. A text per cell, as a matplotlib ``Table``
    draws it, or one per row padded with spaces, would be most of the PDF's time. Returns
    the figure fraction where the table ends (its last rule)."""
    from matplotlib.collections import LineCollection

    # A 9 pt monospaced character, figure fraction: 0.6 em is DejaVu Sans Mono's advance;
    # the margin keeps columns apart where another monospaced font is found first.
    char = 0.65 * 9 / 72 / A4_LANDSCAPE[0]
    step = linespacing * 9 / 72 / A4_LANDSCAPE[1]  # the pitch of 9 pt lines
    em = 9 / 72 / A4_LANDSCAPE[1]  # the first line's middle is about this far below top
    left = x
    for column in zip(header, *rows, strict=True):
        fig.text(
            left,
            top,
            "\n".join(column),
            family="monospace",
            fontsize=9,
            va="top",
            linespacing=linespacing,
        )
        left += char * (max(len(c) for c in column) + 2)
    ys = [top - em - step * (k + 0.5) for k in range(len(rows) + 1)]
    fig.add_artist(
        LineCollection(
            [[(x, y), (left, y)] for y in ys],
            linewidths=[0.8] + [0.4] * len(rows),
            colors=["0.3"] + ["0.8"] * len(rows),
            transform=fig.transFigure,
        )
    )
    return ys[-1]


def _table_page(
    title: str, header: list[str], rows: list[list[str]], note: str = "", x: float = 0.05
) -> Figure:
    """A page with a title, a table (:func:`_table`) and a note at the foot."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=A4_LANDSCAPE, dpi=100)
    fig.text(0.05, 0.93, title, fontsize=15, weight="bold")
    _table(fig, x, 0.875, header, rows)
    if note:
        _note(fig, note)
    return fig


#: Characters of a foot note's line (8 pt, proportional): the page's width, with margins.
NOTE_CHARS = 170


def _note(fig: Figure, note: str) -> None:
    lines = textwrap.wrap(note, NOTE_CHARS, max_lines=3, placeholder=" …")
    fig.text(0.05, 0.03, "\n".join(lines), fontsize=8, color="0.35", va="bottom")


#: The title page's text blocks, monospaced so that their width and height are known before
#: drawing: points, line pitch (figure fraction) and characters a line.
FACT_PT = 8.5
FACT_PITCH = 1.5 * FACT_PT / 72 / A4_LANDSCAPE[1]
FACT_KEY_CHARS = 11
FACT_CHARS = 52
VERDICT_CHARS = 100


def _block(fig: Figure, x: float, y: float, lines: list[str], **style: Any) -> float:
    """``lines`` from ``(x, y)`` down, monospaced at :data:`FACT_PT`; the y below them."""
    if lines:
        fig.text(
            x,
            y,
            "\n".join(lines),
            family="monospace",
            fontsize=FACT_PT,
            va="top",
            linespacing=1.5,
            **style,
        )
    return y - len(lines) * FACT_PITCH


def _fact_lines(facts: list[tuple[str, str]], max_lines: int = 2) -> list[str]:
    """``key  value`` lines, values wrapped under themselves (at most ``max_lines`` each)."""
    out = []
    for key, value in facts:
        wrapped = textwrap.wrap(value, FACT_CHARS, max_lines=max_lines, placeholder=" …") or ["–"]
        out.append(f"{key:<{FACT_KEY_CHARS}}{wrapped[0]}")
        out.extend(" " * FACT_KEY_CHARS + rest for rest in wrapped[1:])
    return out


def _title_page(report: Mapping[str, Any]) -> Figure:
    """The first page: the verdict; who, what, on which part, when; the metrics; what is
    missing and why. Every block has a known size (monospaced, wrapped), so that nothing
    runs off the page whatever the names and reasons."""
    from matplotlib.figure import Figure

    job = report["job"]
    recipe = job["recipe"]
    tel = report["telemetry"]
    speed = (
        f"{_fmt(recipe['v_max_mm_per_s'])} mm/s"
        if recipe["v_max_mm_per_s"] is not None
        else f"the path in {_fmt(recipe['duration_s'])} s"
    )
    controller = labels.CONTROLLERS.get(recipe["controller"])
    workpiece = job["workpiece"]
    facts = [
        ("Job", f"{job['id']}, {job['state']}" + (f": {job['reason']}" if job["reason"] else "")),
        ("Operator", job["operator"] or "–"),
        ("Workpiece", "–" if workpiece is None else f"{workpiece['name']} (#{workpiece['id']})"),
        (
            "Path",
            f"{job['path_name'] or 'path'} (#{job['path_id']}), version {job['path_version']}",
        ),
        ("Recipe", f"{recipe['name']} (#{recipe['id']}), version {recipe['version']}"),
        ("", f"{_fmt(recipe['force_n'])} N at {speed}"),
        (
            "",
            f"P{recipe['abrasive_grit']}, {_fmt(recipe['air_pressure_bar'])} bar, "
            f"{_fmt(recipe['tool_speed_rpm'])} rpm",
        ),
        ("Controller", recipe["controller"] if controller is None else controller.text),
        ("Cell", job["cell"]),
        *([("MES order", job["mes_reference"])] if job["mes_reference"] else []),
        ("Started", _when(job["started_at"])),
        ("Finished", _when(job["finished_at"])),
        (
            "Telemetry",
            f"{tel['rows']} ticks over {_fmt(tel['duration_s'])} s, "
            + (
                "no polishing"
                if tel["polish_time_s"] is None
                else f"polishing {_fmt(tel['polish_time_s'])} s"
            ),
        ),
    ]
    fig = Figure(figsize=A4_LANDSCAPE, dpi=100)
    fig.text(0.05, 0.93, f"polishcell report: job {job['id']}", fontsize=15, weight="bold")
    verdict = report["verdict"]
    met = verdict["met"]
    colours = {True: ("#1a7f37", "#dafbe1"), False: ("#cf222e", "#ffebe9"), None: ("0.2", "0.92")}
    ink, paper = colours[met]
    lines = textwrap.wrap(verdict["summary"], VERDICT_CHARS, max_lines=2, placeholder=" …")
    # Bold sans, as the title: one font fewer to embed (each costs the PDF ~10 ms).
    fig.text(
        0.05,
        0.895,
        "\n".join(lines),
        fontsize=10,
        weight="bold",
        va="top",
        color=ink,
        bbox={"boxstyle": "round,pad=0.4", "facecolor": paper, "edgecolor": ink},
    )
    top = 0.895 - (len(lines) + 1.5) * 1.2 * 10 / 72 / A4_LANDSCAPE[1]
    y = _block(fig, 0.05, top, _fact_lines(facts))
    missing = report["missing"]
    if missing:
        fig.text(0.05, y - FACT_PITCH, "What is missing, and why:", weight="bold", va="top")
        y -= 2 * FACT_PITCH
        notes: list[str] = []
        for sentence in missing:
            notes.extend(
                textwrap.wrap(sentence, FACT_KEY_CHARS + FACT_CHARS, max_lines=5, placeholder=" …")
            )
        _block(fig, 0.05, y, notes, color="0.25")
    rows = [
        [labels.METRICS[name].text, _fmt(report["metrics"]["values"][name]), METRIC_UNITS[name]]
        for name in METRIC_NAMES
    ]
    _table(fig, 0.52, top, ["metric", "value", "unit"], rows, linespacing=2.0)
    _note(
        fig,
        "Metrics over the polish phase unless named otherwise; – : not defined for this run. "
        'Definitions: docs/reports.md, "Metrics". The verdict: the job ran its whole path and '
        "held the force (force error, RMS ≤ max(1 % of the set force, 0.2 N), overshoot ≤ 5 %, "
        "no time without contact).",
    )
    return fig


def _roughness_pages(rough: Mapping[str, Any]) -> list[Figure]:
    header = [
        "point",
        "metric",
        "before [µm]",
        "baseline [µm]",
        "after [µm]",
        "N",
        "d_z",
        "d_av",
        "p (adj.)",
        "vs baseline: d_z",
        "p (adj.)",
    ]
    rows = []
    for r in rough["table"]:
        ab = r["after_vs_before"]
        al = r["after_vs_baseline"]
        rows.append(
            [
                r["point"],
                r["metric"],
                _mean_sd(r["before"]),
                _mean_sd(r["baseline"]),
                _mean_sd(r["after"]),
                str(r["n"]),
                _fmt(ab["d_z"]),
                _fmt(ab["d_av"]),
                fmt_p(ab["p_adj"]),
                "–" if al is None else _fmt(al["d_z"]),
                "–" if al is None else fmt_p(al["p_adj"]),
            ]
        )
    family = {"table": "every test in the table", "comparison": "each comparison on its own"}
    st = labels.STATISTICS
    note = (
        f"Mean ± SD per stage; paired t-tests of after vs before and after vs baseline. "
        f"d_z: {st['d_z'].hint}. d_av: {st['d_av'].hint}. p (adj.): {st['p_adj'].hint}, "
        f"over {rough['tests']} tests (Holm family: {family[rough['holm_family']]})."
    )
    pages = []
    for start in range(0, max(len(rows), 1), TABLE_ROWS_PER_PAGE):
        pages.append(
            _table_page(
                "Surface roughness (as the paper's Table 6)",
                header,
                rows[start : start + TABLE_ROWS_PER_PAGE],
                note=note,
            )
        )
    return pages


def _ticks(values: FloatArray, n: int = 5) -> list[float]:
    """``n`` round ticks over the range of ``values`` (fewer ticks, fewer texts to lay out)."""
    from matplotlib.ticker import MaxNLocator

    lo, hi = float(np.min(values)), float(np.max(values))
    ticks = MaxNLocator(nbins=n - 1).tick_values(lo, hi)
    return [float(t) for t in ticks if lo - 1e-12 <= t <= hi + 1e-12]


def _removal_page(rem: Mapping[str, Any]) -> Figure:
    grid = rem["grid"]
    rows = [[labels.REMOVAL[key].text, _fmt(rem[key]), unit] for key, unit in REMOVAL_UNITS.items()]
    sources = {"given": "given with the maps", "polish_phase": "the polish phase"}
    rows.append(
        [labels.REMOVAL["time_source"].text, sources.get(rem["time_source"] or "", "–"), ""]
    )
    rows.append(
        [
            labels.REMOVAL["grid"].text,
            f"{grid['nx']} × {grid['ny']} nodes, {_fmt(grid['dx_mm'])} × {_fmt(grid['dy_mm'])}",
            "mm",
        ]
    )
    fig = _table_page(
        "Material removal (as the paper's Table 7, eqs. 34–36)",
        ["quantity", "value", "unit"],
        rows,
        note="Removed volume counts positive depths only (eq. 35); net = removed - added. "
        "MRR = removed volume / polishing time (eq. 36).",
    )
    depth = rem.get("_depth_mm")
    if depth is not None:
        ax = fig.add_axes((0.5, 0.15, 0.36, 0.65))
        x0, y0 = grid["x0_mm"], grid["y0_mm"]
        extent = (
            x0 - 0.5 * grid["dx_mm"],
            x0 + (grid["nx"] - 0.5) * grid["dx_mm"],
            y0 - 0.5 * grid["dy_mm"],
            y0 + (grid["ny"] - 0.5) * grid["dy_mm"],
        )
        # A map of a million nodes shows as well at 300 × 300 and embeds in a fraction.
        rows_step = max(math.ceil(depth.shape[0] / MAP_PIXELS), 1)
        cols_step = max(math.ceil(depth.shape[1] / MAP_PIXELS), 1)
        shown = depth[::rows_step, ::cols_step]
        image = ax.imshow(
            shown,
            origin="lower",
            extent=extent,
            cmap="magma",
            aspect="equal",
            interpolation="nearest",
        )
        ax.locator_params(nbins=5)
        bar = fig.add_axes((0.88, 0.15, 0.012, 0.65))
        fig.colorbar(image, cax=bar, label="removed depth ΔZ (mm)", ticks=_ticks(depth))
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_title("ΔZ = before - after", fontsize=10)
    return fig


def report_pdf(
    session: Session,
    engine: Engine,
    actor: User,
    job_id: int,
    *,
    nominal_period_s: float | None = None,
    holm_family: str = "table",
) -> bytes:
    """The report as PDF: a title page (job, recipe version, metrics), the force, position,
    speed and 3D path plots, the roughness table and the removal (with the depth map). 404 no
    job, 409 a job that never ran."""
    _check_family(holm_family)
    job = _job(session, actor, job_id)
    _has_run(job)
    cols = read_telemetry(engine, job.id)
    report = _report(
        session, engine, actor, job, nominal_period_s, holm_family, with_depth=True, cols=cols
    )
    series = _series(cols)
    title = _title(session, job)
    buf = io.BytesIO()
    with _RENDER_LOCK:
        import matplotlib
        from matplotlib.backends.backend_pdf import PdfPages

        metadata = {
            "Title": f"polishcell report: {title}",
            "Creator": "polishcell",
            "CreationDate": None,
        }
        # Light compression: a third of the time of the default level, 7 % larger.
        with (
            matplotlib.rc_context({"pdf.compression": 1}),
            PdfPages(buf, metadata=metadata) as pdf,
        ):
            pdf.savefig(_title_page(report))
            for name in PLOTS:
                pdf.savefig(_FIGURES[name](series, title))
            if report["roughness"] is not None:
                for page in _roughness_pages(report["roughness"]):
                    pdf.savefig(page)
            if report["removal"] is not None:
                pdf.savefig(_removal_page(report["removal"]))
    return buf.getvalue()
