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
- the material removal of the paper's Table 7 (:func:`app.formats.roughness_csv.removal_from_maps`).

Roughness
    A job's roughness data is replaced as a whole (:func:`replace_roughness`, from JSON, or
    :func:`replace_roughness_csv` from the ``point,metric,stage,value`` CSV of
    :mod:`app.formats.roughness_csv`), in the caller's transaction with one audit row
    (``report.roughness``). One row per sub-measurement (:class:`app.models.RoughnessMeasurement`).
    The statistics are computed when read, never stored. **Holm family:** by default
    (``holm_family="table"``) one family of every paired test the table shows (each point ×
    metric × comparison: after vs before and, where a baseline was measured, after vs
    baseline), so the family-wise error rate holds over everything a reader can pick from;
    ``"comparison"`` corrects each comparison separately over the points and metrics
    (docs/reports.md, "Which Holm family"). A non-finite statistic (``t = ±inf`` when every
    difference is the same, NaN when all are zero) is ``None`` in JSON.

Height maps and removal
    The before and after maps (CSV,
    :func:`app.formats.roughness_csv.parse_height_map_csv`) must share one grid; both are
    replaced together with one audit row (``report.height_maps``).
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

This module gathers; :mod:`app.render` draws. The plots (:func:`plot_svg`) and the PDF
(:func:`report_pdf`) check the job and read its telemetry here, then hand plain data to
:mod:`app.render.plots` (the same plots ``polishcell simulate`` writes as PNG) and
:mod:`app.render.pdf`; matplotlib is imported on their first use.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from sqlalchemy import Engine, delete, insert, select
from sqlalchemy.orm import Session

from app.formats.roughness_csv import (
    HeightMap,
    RoughnessCsvError,
    check_same_grid,
    parse_height_map_csv,
    parse_roughness_csv,
    removal_from_maps,
)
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
from app.render import CONTACT_PHASES, PLOTS
from app.render.text import fmt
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
from core.metrics import METRIC_NAMES, PHASES
from core.roughness import (
    MIN_SAMPLES,
    PairedResult,
    RoughnessRow,
    Summary,
    check_roughness_input,
    roughness_table,
)

FloatArray = npt.NDArray[np.float64]

__all__ = [
    "METRIC_UNITS",
    "PLOTS",
    "READ_ROLES",
    "WRITE_ROLES",
    "check_points",
    "compare",
    "finished_jobs",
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
HOLM_FAMILIES = ("table", "comparison")
METRICS = ("Ra", "Rz")
STAGES = ("before", "baseline", "after")

MAX_LABEL_CHARS = 64
MAX_POINTS = 100
MAX_VALUES_PER_STAGE = 1000
MAX_VALUES = 100_000
MAX_NODES = 1_000_000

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
    :func:`app.formats.roughness_csv.parse_roughness_csv`); a bad file is a 422 naming its row."""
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
            f"The path was not finished: {_ended(job)} after {fmt(phases['polish'])} s of "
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


# --- plots and PDF: the data here, the drawing in app.render ---------------------------------


def _title(session: Session, job: Job) -> str:
    version, recipe = _recipe(session, job)
    return f"job {job.id} ({recipe.name} v{version.version})"


def plot_svg(session: Session, engine: Engine, actor: User, job_id: int, name: str) -> bytes:
    """One plot of the job as SVG (:mod:`app.render.plots`): ``force`` (measured and desired
    force, phases shaded), ``position`` (deviation from the plan along the tool axis and
    laterally, mm), ``speed`` (planned and actual tangential TCP speed), ``path3d`` (the actual
    TCP path, coloured by ``|F measured - F desired|`` in contact). 404 no job, 409 a job that
    never ran."""
    if name not in PLOTS:
        raise InvalidInputError([(("path", "plot"), f"plot: one of {', '.join(PLOTS)}")])
    job = _job(session, actor, job_id)
    _has_run(job)
    from app.render import plots  # matplotlib on first use

    series = plots.series(read_telemetry(engine, job.id))
    return plots.svg(series, name, _title(session, job))


def report_pdf(
    session: Session,
    engine: Engine,
    actor: User,
    job_id: int,
    *,
    nominal_period_s: float | None = None,
    holm_family: str = "table",
) -> bytes:
    """The report as PDF (:mod:`app.render.pdf`): a title page (job, recipe version, metrics),
    the force, position, speed and 3D path plots, the roughness table and the removal (with
    the depth map). 404 no job, 409 a job that never ran."""
    _check_family(holm_family)
    job = _job(session, actor, job_id)
    _has_run(job)
    cols = read_telemetry(engine, job.id)
    report = _report(
        session, engine, actor, job, nominal_period_s, holm_family, with_depth=True, cols=cols
    )
    from app.render import pdf, plots  # matplotlib on first use

    return pdf.report_pdf(
        report, plots.series(cols), _title(session, job), removal_units=REMOVAL_UNITS
    )
