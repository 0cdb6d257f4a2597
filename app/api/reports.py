"""``/api/v1/reports``: what a finished job is judged by (roughness, material removal, exports).

Every role reads; operators, engineers and admins write (roughness data, height maps). The
numbers and the choices behind them (Holm family, polishing time, CSV layout) are in
:mod:`app.services.reports` and docs/reports.md.

- ``GET /reports/{id}``: the report as JSON, everything the page shows;
- ``PUT /reports/{id}/roughness``: replace the roughness data, JSON or ``text/csv``
  (``point,metric,stage,value``); ``GET`` it back with the statistics (the paper's Table 6);
- ``PUT /reports/{id}/height-maps`` (multipart: ``before``, ``after``, optional ``time_s``) and
  ``GET /reports/{id}/removal`` (the paper's Table 7);
- ``GET /reports/{id}/plots/{force|position|speed|path3d}.svg``, ``/report.pdf``,
  ``/report.csv``;
- ``GET /reports/compare?a=&b=``: two jobs' metrics side by side with differences.
"""

from __future__ import annotations

import email.message
from collections.abc import Mapping
from datetime import datetime
from typing import Annotated, Any, Literal

from fastapi import Body, Form, HTTPException, Query, Request, Response, UploadFile
from fastapi import Path as PathParam
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from app.api.cell import Runtime
from app.api.deps import CurrentUser, SessionDep, require_roles
from app.api.job_schemas import JobState, problem_response
from app.api.params import PathId
from app.api.routing import api_router
from app.services import reports as svc
from app.services.common import InvalidInputError
from app.services.jobs import MAX_ID

router = api_router(prefix="/reports", tags=["reports"])

READ = require_roles(*svc.READ_ROLES)
WRITE = require_roles(*svc.WRITE_ROLES)
CSV_MEDIA_TYPE = "text/csv"
SVG_MEDIA_TYPE = "image/svg+xml"
PDF_MEDIA_TYPE = "application/pdf"

HolmFamily = Annotated[
    Literal["table", "comparison"],
    Query(
        description="the Holm–Bonferroni family: every test in the table (default) or each "
        "comparison (after vs before, after vs baseline) on its own"
    ),
]
QueryJob = Annotated[int, Query(ge=1, le=MAX_ID, description="a job id")]
PlotName = Literal["force", "position", "speed", "path3d"]


# --- bodies -----------------------------------------------------------------------------------

Um = Annotated[float, Field(strict=True, ge=0, allow_inf_nan=False)]
Values = Annotated[list[Um], Field(min_length=2, max_length=svc.MAX_VALUES_PER_STAGE)]
Label = Annotated[
    str,
    Field(
        min_length=1,
        max_length=svc.MAX_LABEL_CHARS,
        pattern=r"^[^\x00-\x1f\x7f]*[^\x00-\x20\x7f][^\x00-\x1f\x7f]*$",
        examples=["MP1"],
    ),
]


class StageValues(BaseModel):
    """The sub-measurements of one metric at one point, µm; the ``k``-th value of each stage
    is the same location and scan (paired)."""

    model_config = ConfigDict(extra="forbid")

    before: Values = Field(description="before polishing, µm")
    baseline: Values | None = Field(None, description="after a baseline pass (optional), µm")
    after: Values = Field(description="after the polish under test, µm")


class MeasuringPoint(BaseModel):
    model_config = ConfigDict(extra="forbid")

    point: Label = Field(description="the measuring point's label, unique in the body")
    Ra: StageValues | None = Field(None, description="arithmetic mean roughness, µm")
    Rz: StageValues | None = Field(None, description="mean peak-to-valley height, µm")


_ROUGHNESS_EXAMPLE: dict[str, Any] = {
    "points": [
        {
            "point": "MP1",
            "Ra": {
                "before": [54.2, 61.0, 48.7],
                "baseline": [21.3, 19.8, 18.9],
                "after": [11.8, 12.9, 10.7],
            },
            "Rz": {"before": [108.0, 121.5, 99.2], "after": [24.1, 26.8, 23.0]},
        }
    ]
}
_ROUGHNESS_CSV_EXAMPLE = (
    "point,metric,stage,value\nMP1,Ra,before,54.2\nMP1,Ra,before,61.0\n"
    "MP1,Ra,after,11.8\nMP1,Ra,after,12.9\n"
)


class RoughnessPut(BaseModel):
    """A job's roughness data, replacing what it had: the measuring points in table order."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [_ROUGHNESS_EXAMPLE]})

    points: list[MeasuringPoint] = Field(min_length=1, max_length=svc.MAX_POINTS)


_ROUGHNESS_BODY = TypeAdapter(RoughnessPut)


def _inline(schema: dict[str, Any]) -> dict[str, Any]:
    """``schema`` with its ``$defs`` references written out (for a hand-made request body)."""
    defs = schema.pop("$defs", {})

    def resolve(node: Any) -> Any:
        if isinstance(node, dict):
            ref = node.get("$ref")
            if isinstance(ref, str) and ref.startswith("#/$defs/"):
                return resolve(dict(defs[ref.rsplit("/", 1)[1]]))
            return {k: resolve(v) for k, v in node.items()}
        if isinstance(node, list):
            return [resolve(v) for v in node]
        return node

    out: dict[str, Any] = resolve(schema)
    return out


_ROUGHNESS_OPENAPI: dict[str, Any] = {
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {
                "schema": _inline(RoughnessPut.model_json_schema()),
                "examples": {"paper": {"summary": "one point", "value": _ROUGHNESS_EXAMPLE}},
            },
            CSV_MEDIA_TYPE: {
                "schema": {"type": "string"},
                "example": _ROUGHNESS_CSV_EXAMPLE,
            },
        },
    }
}


class HeightMapsForm(BaseModel):
    """The upload, ``multipart/form-data``: two height maps (CSV ``x_mm,y_mm,z_mm``, one grid
    node a row, the same grid) and an optional polishing time."""

    model_config = ConfigDict(extra="forbid")

    before: UploadFile = Field(description="height map before polishing, CSV x_mm,y_mm,z_mm")
    after: UploadFile = Field(description="height map after polishing, on the same grid")
    time_s: Annotated[float, Field(gt=0, le=1e7, allow_inf_nan=False)] | None = Field(
        None,
        description="polishing time for the MRR, s; default the job's polish-phase duration",
        examples=[60.0],
    )


# --- answers ----------------------------------------------------------------------------------


class SummaryOut(BaseModel):
    mean: float | None
    sd: float | None
    n: int


class PairedOut(BaseModel):
    """A paired t-test of the differences ``earlier - later`` (a reduction is positive);
    non-finite values (``t`` of identical differences) are null."""

    n: int
    mean_difference: float | None
    sd_difference: float | None
    t: float | None
    df: int
    p: float | None
    #: Holm–Bonferroni-adjusted over the family the answer names.
    p_adj: float | None
    d_z: float | None
    d_av: float | None


class RoughnessRowOut(BaseModel):
    point: str
    metric: Literal["Ra", "Rz"]
    n: int
    before: SummaryOut
    baseline: SummaryOut | None
    after: SummaryOut
    after_vs_before: PairedOut
    after_vs_baseline: PairedOut | None


class StageValuesOut(BaseModel):
    before: list[float]
    baseline: list[float] | None
    after: list[float]


class MeasuringPointOut(BaseModel):
    point: str
    Ra: StageValuesOut | None
    Rz: StageValuesOut | None


_SUMMARY: dict[str, Any] = {"mean": 55.0, "sd": 30.0, "n": 27}
_PAIRED: dict[str, Any] = {
    "n": 27,
    "mean_difference": 43.0,
    "sd_difference": 24.0,
    "t": 9.31,
    "df": 26,
    "p": 8.6e-10,
    "p_adj": 1.7e-8,
    "d_z": 1.79,
    "d_av": 2.32,
}
_ROW_EXAMPLE: dict[str, Any] = {
    "point": "MP1",
    "metric": "Ra",
    "n": 27,
    "before": _SUMMARY,
    "baseline": {"mean": 20.0, "sd": 15.0, "n": 27},
    "after": {"mean": 12.0, "sd": 7.0, "n": 27},
    "after_vs_before": _PAIRED,
    "after_vs_baseline": {**_PAIRED, "mean_difference": 8.0, "d_z": 0.81, "d_av": 0.73},
}
_ROUGHNESS_OUT_EXAMPLE: dict[str, Any] = {
    "job_id": 12,
    "holm_family": "table",
    "tests": 2,
    "points": [
        {
            "point": "MP1",
            "Ra": {"before": [54.2, 61.0], "baseline": None, "after": [11.8, 12.9]},
            "Rz": None,
        }
    ],
    "table": [_ROW_EXAMPLE],
}


class RoughnessOut(BaseModel):
    """A job's roughness data and its statistics, as the paper's Table 6."""

    model_config = ConfigDict(json_schema_extra={"examples": [_ROUGHNESS_OUT_EXAMPLE]})

    job_id: int
    holm_family: Literal["table", "comparison"]
    #: The paired tests in the Holm family (or families), with a defined p.
    tests: int
    points: list[MeasuringPointOut]
    table: list[RoughnessRowOut]


class GridOut(BaseModel):
    x0_mm: float
    y0_mm: float
    dx_mm: float
    dy_mm: float
    nx: int
    ny: int


class MapFilesOut(BaseModel):
    before: str
    after: str


_REMOVAL_EXAMPLE: dict[str, Any] = {
    "job_id": 12,
    "grid": {"x0_mm": 0.0, "y0_mm": 0.0, "dx_mm": 0.5, "dy_mm": 0.5, "nx": 41, "ny": 41},
    "files": {"before": "p01-before.csv", "after": "p01-after.csv"},
    "area_mm2": 420.25,
    "removed_volume_mm3": 1.54,
    "added_volume_mm3": 0.02,
    "net_volume_mm3": 1.52,
    "removed_depth_mm": 0.00366,
    "mean_depth_mm": 0.00362,
    "max_depth_mm": 0.0121,
    "time_s": 60.0,
    "time_source": "given",
    "mrr_mm3_per_s": 0.0257,
}


class RemovalOut(BaseModel):
    """Material removed between the before and after maps (eqs. 34–36): the removed volume
    counts positive depths only, net = removed - added; MRR = removed / time."""

    model_config = ConfigDict(json_schema_extra={"examples": [_REMOVAL_EXAMPLE]})

    job_id: int
    grid: GridOut
    files: MapFilesOut
    area_mm2: float
    removed_volume_mm3: float
    added_volume_mm3: float
    net_volume_mm3: float
    #: removed_volume_mm3 / area_mm2: the clipped mean depth (Table 7's ΔZ per mm²).
    removed_depth_mm: float
    mean_depth_mm: float
    max_depth_mm: float
    time_s: float | None
    #: ``given`` with the maps, ``polish_phase`` from the telemetry, null: no time, no MRR.
    time_source: Literal["given", "polish_phase"] | None
    mrr_mm3_per_s: float | None


class RecipeOut(BaseModel):
    id: int
    name: str
    version: int
    version_id: int
    force_n: float
    v_max_mm_per_s: float | None
    duration_s: float | None
    controller: str
    abrasive_grit: int
    air_pressure_bar: float
    tool_speed_rpm: float
    force_ramp_s: float
    contact_threshold_n: float


class WorkpieceRef(BaseModel):
    id: int
    name: str


class ReportJob(BaseModel):
    id: int
    state: JobState
    phase: str | None
    reason: str | None
    path_id: int
    #: The path's name ("" if the path is gone).
    path_name: str = ""
    path_version: int
    #: The workpiece the path was taught on, if any.
    workpiece: WorkpieceRef | None = None
    cell: str
    mes_reference: str | None
    created_by: str | None
    #: Who started the job (else who created it).
    operator: str | None = None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    recipe: RecipeOut


class VerdictCheck(BaseModel):
    #: ``finished`` or a metric's name.
    name: str
    #: In words, with the unit.
    label: str
    value: float | None
    limit: float | None
    unit: str
    #: None: could not be measured.
    ok: bool | None
    #: The check in a sentence, as the page and the PDF show it.
    text: str


class Verdict(BaseModel):
    """Did the job meet its recipe (app.services.verdict): it ran its whole path and held
    the force. ``met`` is null while the job runs or if it never ran."""

    met: bool | None
    summary: str
    checks: list[VerdictCheck]


class ReportMetrics(BaseModel):
    #: False while the job runs (computed from what is committed so far) or if it never ran.
    final: bool
    #: By core.metrics.METRIC_NAMES (docs/reports.md, "Metrics"); null: not defined for this
    #: run.
    values: dict[str, float | None]
    units: dict[str, str]
    #: Why the metrics could not be computed, if they could not.
    error: str | None


class TelemetrySummary(BaseModel):
    rows: int
    duration_s: float | None
    #: Seconds in each phase the telemetry has (each tick lasts until the next).
    phases_s: dict[str, float]
    polish_time_s: float | None
    dropped: int | None
    chunks: int | None


class ReportLinks(BaseModel):
    plots: dict[str, str]
    pdf: str | None
    csv: str
    telemetry: str | None


_TIME = "2024-05-01T08:00:00Z"
_JOB_EXAMPLE: dict[str, Any] = {
    "id": 12,
    "state": "done",
    "phase": None,
    "reason": "finished",
    "path_id": 3,
    "path_name": "door panel, top",
    "path_version": 4,
    "workpiece": {"id": 1, "name": "door panel"},
    "cell": "sim",
    "mes_reference": None,
    "created_by": "ada",
    "operator": "ada",
    "created_at": _TIME,
    "started_at": _TIME,
    "finished_at": _TIME,
    "recipe": {
        "id": 2,
        "name": "P240 finish",
        "version": 1,
        "version_id": 7,
        "force_n": 10.0,
        "v_max_mm_per_s": 30.0,
        "duration_s": None,
        "controller": "polishcell",
        "abrasive_grit": 240,
        "air_pressure_bar": 4.0,
        "tool_speed_rpm": 6000.0,
        "force_ramp_s": 0.3,
        "contact_threshold_n": 2.0,
    },
}
_LINKS_EXAMPLE: dict[str, Any] = {
    "plots": {"force": "/api/v1/reports/12/plots/force.svg"},
    "pdf": "/api/v1/reports/12/report.pdf",
    "csv": "/api/v1/reports/12/report.csv",
    "telemetry": "/api/v1/jobs/12/telemetry",
}


class Report(BaseModel):
    """Everything a job's report page shows."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "job": _JOB_EXAMPLE,
                    "has_run": True,
                    "verdict": {
                        "met": False,
                        "summary": "Did not meet its recipe: force error, RMS 0.21 N above 0.2 N.",
                        "checks": [
                            {
                                "name": "force_rms_error_n",
                                "label": "force error, RMS (N)",
                                "value": 0.21,
                                "limit": 0.2,
                                "unit": "N",
                                "ok": False,
                                "text": "force error, RMS 0.21 N above 0.2 N",
                            }
                        ],
                    },
                    "missing": [],
                    "metrics": {
                        "final": True,
                        "values": {"force_rms_error_n": 0.21, "force_overshoot_pct": 1.4},
                        "units": {"force_rms_error_n": "N", "force_overshoot_pct": "%"},
                        "error": None,
                    },
                    "telemetry": {
                        "rows": 3120,
                        "duration_s": 6.24,
                        "phases_s": {"approach": 1.1, "polish": 2.4},
                        "polish_time_s": 2.4,
                        "dropped": 0,
                        "chunks": 32,
                    },
                    "roughness": None,
                    "removal": _REMOVAL_EXAMPLE,
                    "links": _LINKS_EXAMPLE,
                }
            ]
        }
    )

    job: ReportJob
    #: False for a draft, ready or cancelled job: no telemetry, plots or PDF.
    has_run: bool
    verdict: Verdict
    #: What the report cannot show for this job and why, in sentences (a failed or stopped
    #: job's metrics of phases it never reached, telemetry that was never stored).
    missing: list[str]
    metrics: ReportMetrics
    telemetry: TelemetrySummary
    roughness: RoughnessOut | None
    removal: RemovalOut | None
    links: ReportLinks


class CompareSide(BaseModel):
    job: ReportJob
    has_run: bool
    links: ReportLinks


class CompareRow(BaseModel):
    section: Literal["metrics", "telemetry", "removal", "roughness"]
    name: str
    unit: str
    a: float | None
    b: float | None
    #: b - a.
    difference: float | None
    #: (b - a) / |a| · 100; null where a is missing or 0.
    relative_pct: float | None


class Comparison(BaseModel):
    """Two jobs side by side: the metrics, the polish time, the removal and the roughness
    means of the points both have."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "a": {"job": _JOB_EXAMPLE, "has_run": True, "links": _LINKS_EXAMPLE},
                    "b": {"job": {**_JOB_EXAMPLE, "id": 13}, "has_run": True, "links": {}},
                    "rows": [
                        {
                            "section": "metrics",
                            "name": "force_rms_error_n",
                            "unit": "N",
                            "a": 0.21,
                            "b": 0.84,
                            "difference": 0.63,
                            "relative_pct": 300.0,
                        }
                    ],
                }
            ]
        }
    )

    a: CompareSide
    b: CompareSide
    rows: list[CompareRow]


# --- responses --------------------------------------------------------------------------------

_404 = problem_response("no such job", {"title": "Not Found", "status": 404, "detail": "no job 12"})
_409_NOT_RUN = problem_response(
    "the job has not run (draft, ready or cancelled): no telemetry to plot",
    {
        "title": "Conflict",
        "status": 409,
        "detail": "job 12 is ready: it has not run, so it has no telemetry",
    },
)
_409_WRITE = problem_response(
    "the job has not run and ended: its part cannot have been measured yet",
    {
        "title": "Conflict",
        "status": 409,
        "detail": "job 12 is running: roughness and height maps belong to a job that has run "
        "and ended (done, stopped, failed or interrupted)",
    },
)
_415 = problem_response(
    "the body is neither JSON nor CSV",
    {
        "title": "Unsupported Media Type",
        "status": 415,
        "detail": "send application/json or text/csv, not 'application/xml'",
    },
)


def _csv_422(example: str, loc: list[str | int]) -> dict[str, Any]:
    return problem_response(
        "invalid input: the field or CSV row named, nothing stored",
        {
            "title": "Unprocessable Content",
            "status": 422,
            "detail": example,
            "errors": [{"loc": loc, "msg": example, "type": "value_error"}],
        },
    )


def _nominal_period_s(runtime: Runtime) -> float:
    return 1.0 / float(runtime.cell.robot.rate_hz)


def _download(content: bytes | str, media_type: str, filename: str) -> Response:
    return Response(
        content,
        media_type=media_type,
        headers={"Content-Disposition": f'attachment; filename="{filename}"'},
    )


# --- routes: declared before /{job_id} so that "compare" is not taken for an id ---------------


@router.get("/compare", dependencies=[READ], responses={404: _404})
def compare_jobs(
    a: QueryJob,
    b: QueryJob,
    request: Request,
    runtime: Runtime,
    user: CurrentUser,
    session: SessionDep,
) -> Comparison:
    """Two jobs side by side: each metric (docs/reports.md, "Metrics"), the polish time, the
    removal and the roughness means both have, with ``difference = b - a`` and
    ``relative_pct``."""
    view = svc.compare(
        session,
        request.app.state.engine,
        user,
        a,
        b,
        nominal_period_s=_nominal_period_s(runtime),
    )
    return Comparison.model_validate(view)


@router.get("/{job_id}", dependencies=[READ], responses={404: _404})
def get_report(
    job_id: PathId,
    request: Request,
    runtime: Runtime,
    user: CurrentUser,
    session: SessionDep,
    holm_family: HolmFamily = "table",
) -> Report:
    """The report of a job: the job and recipe, whether it met the recipe, what is missing
    and why, the metrics (docs/reports.md, "Metrics"), a telemetry summary, the roughness
    table, the removal, and the links to the plots and exports."""
    data = svc.report_data(
        session,
        request.app.state.engine,
        user,
        job_id,
        nominal_period_s=_nominal_period_s(runtime),
        holm_family=holm_family,
    )
    return Report.model_validate(data)


@router.get("/{job_id}/roughness", dependencies=[READ], responses={404: _404})
def get_roughness(
    job_id: PathId, user: CurrentUser, session: SessionDep, holm_family: HolmFamily = "table"
) -> RoughnessOut:
    """The job's roughness data and statistics: mean ± SD per stage, paired t-tests of after
    vs before and vs baseline, Cohen's d_z and d_av, Holm-adjusted p (the paper's Table 6)."""
    return RoughnessOut.model_validate(svc.roughness_view(session, user, job_id, holm_family))


def _plain_message(err: Mapping[str, Any], labels: list[object]) -> str:
    """A refusal of the roughness JSON's schema in the words of :func:`svc.check_points`: where
    (:func:`svc.point_words`) and what, not pydantic's type names or the JSON path."""
    loc = tuple(err.get("loc", ()))
    kind = str(err.get("type", ""))
    ctx = err.get("ctx") or {}
    given = err.get("input")
    last = loc[-1] if loc else None
    on_stage = len(loc) == 4  # ("points", k, metric, stage)
    on_points = loc == ("points",)
    if kind == "missing":
        what = {
            "point": "needs a label",
            "points": "give the measuring points",
        }.get(str(last), "required: each metric needs before and after")
    elif kind == "too_short":
        what = (
            "give at least one measuring point"
            if on_points
            else f"needs at least {ctx.get('min_length')} sub-measurements for an SD, "
            f"got {ctx.get('actual_length')}"
        )
    elif kind == "too_long":
        unit = "measuring points" if on_points else "sub-measurements"
        what = f"at most {ctx.get('max_length')} {unit}, got {ctx.get('actual_length')}"
    elif kind in ("string_too_short", "string_pattern_mismatch"):
        what = "must not be blank or hold control characters"
    elif kind == "string_too_long":
        what = f"at most {ctx.get('max_length')} characters"
    elif kind == "greater_than_equal":
        what = f"must be ≥ 0 µm, got {given}"
    elif kind == "finite_number":
        what = "must be finite"
    elif kind in ("float_type", "float_parsing"):
        what = f"must be a number (µm), got {given!r}"
    elif kind == "list_type":
        what = "must be a list of measuring points" if on_points else "must be a list of numbers"
    elif kind == "extra_forbidden":
        what = (
            f"unknown stage, expected {', '.join(svc.STAGES)}"
            if on_stage
            else f"unknown metric, expected {' or '.join(svc.METRICS)}"
            if len(loc) == 3
            else "unknown field, expected points"
        )
    elif kind in ("model_type", "dict_type", "model_attributes_type"):
        what = "must be an object (in JSON: {…})"
    else:  # text where a list belongs and the like: pydantic's own sentence
        text = str(err.get("msg", "invalid"))
        what = text[:1].lower() + text[1:]
    return f"{svc.point_words(loc, labels)}: {what}"


def _labels(body: Any) -> list[object]:
    points = body.get("points") if isinstance(body, dict) else None
    if not isinstance(points, list):
        return []
    return [p.get("point") if isinstance(p, dict) else None for p in points]


def _content_type(request: Request) -> tuple[str, str]:
    message = email.message.Message()
    message["content-type"] = request.headers.get("content-type", "application/json")
    return message.get_content_maintype(), message.get_content_subtype()


@router.put(
    "/{job_id}/roughness",
    dependencies=[WRITE],
    openapi_extra=_ROUGHNESS_OPENAPI,
    responses={
        404: _404,
        409: _409_WRITE,
        415: _415,
        422: _csv_422(
            "Measuring point MP1, Ra, after: 26 values, but before has 27: paired stages "
            "need one value per sub-measurement each",
            ["body", "points", 0, "Ra", "after"],
        ),
    },
)
def put_roughness(
    job_id: PathId,
    request: Request,
    user: CurrentUser,
    session: SessionDep,
    body: Annotated[Any, Body(media_type="application/json")],
    holm_family: HolmFamily = "table",
) -> RoughnessOut:
    """Replace the job's roughness data: JSON (measuring points, per metric per stage the
    sub-measurements in µm) or ``text/csv`` with the header ``point,metric,stage,value``
    (docs/reports.md). Answers the stored data with its statistics; bad input is a 422 naming
    the field (``loc``) or CSV row, its message in words (the point's label, the metric and
    the stage), and stores nothing."""
    if isinstance(body, bytes):
        maintype, subtype = _content_type(request)
        if maintype != "text":
            raise HTTPException(
                415, f"send application/json or text/csv, not '{maintype}/{subtype}'"
            )
        try:
            text = body.decode("utf-8")
        except UnicodeDecodeError:
            raise InvalidInputError([(("body",), "CSV file: not UTF-8 text")]) from None
        view = svc.replace_roughness_csv(session, user, job_id, text, holm_family)
    else:
        try:
            parsed = _ROUGHNESS_BODY.validate_python(body)
        except ValidationError as e:
            # The report page shows the messages: in words, the loc for clients.
            labels = _labels(body)
            raise InvalidInputError(
                [
                    (("body", *err["loc"]), _plain_message(err, labels))
                    for err in e.errors(include_url=False)
                ]
            ) from None
        points = [
            (
                p.point,
                {
                    metric: {
                        stage: values
                        for stage, values in getattr(p, metric).model_dump().items()
                        if values is not None
                    }
                    for metric in ("Ra", "Rz")
                    if getattr(p, metric) is not None
                },
            )
            for p in parsed.points
        ]
        view = svc.replace_roughness(session, user, job_id, points, holm_family)
    return RoughnessOut.model_validate(view)


@router.put(
    "/{job_id}/height-maps",
    dependencies=[WRITE],
    responses={
        404: _404,
        409: _409_WRITE,
        422: _csv_422(
            "Height map after: row 17, column x_mm: 12.7 is 0.2 mm off the regular grid "
            "from 0 in steps of 0.5 mm",
            ["body", "after"],
        ),
    },
)
def put_height_maps(
    job_id: PathId,
    form: Annotated[HeightMapsForm, Form(media_type="multipart/form-data")],
    request: Request,
    user: CurrentUser,
    session: SessionDep,
) -> RemovalOut:
    """Store the job's before and after height maps (CSV ``x_mm,y_mm,z_mm`` on one grid) and
    answer the material removal; the MRR's time is ``time_s`` or, without it, the job's
    polish-phase duration from its telemetry."""
    texts: dict[str, str] = {}
    for name in ("before", "after"):
        upload: UploadFile = getattr(form, name)
        try:
            texts[name] = upload.file.read().decode("utf-8")
        except UnicodeDecodeError:
            raise InvalidInputError(
                [((name,), f"Height map {name}: not a UTF-8 text file")]
            ) from None
    view = svc.store_height_maps(
        session,
        request.app.state.engine,
        user,
        job_id,
        texts["before"],
        texts["after"],
        time_s=form.time_s,
        filenames=(form.before.filename or "", form.after.filename or ""),
    )
    return RemovalOut.model_validate(view)


@router.get(
    "/{job_id}/removal",
    dependencies=[READ],
    responses={
        404: problem_response(
            "no such job, or the job has no height maps",
            {
                "title": "Not Found",
                "status": 404,
                "detail": "job 12 has no height maps: upload before and after",
            },
        )
    },
)
def get_removal(
    job_id: PathId, request: Request, user: CurrentUser, session: SessionDep
) -> RemovalOut:
    """The material removed between the job's height maps: volumes, depths and the MRR
    (the paper's eqs. 34–36 and Table 7)."""
    view = svc.removal_view(session, request.app.state.engine, user, job_id)
    return RemovalOut.model_validate(view)


@router.get(
    "/{job_id}/plots/{plot}.svg",
    dependencies=[READ],
    response_class=Response,
    responses={
        200: {
            "description": "the plot (SVG; series decimated to at most 2500 samples)",
            "content": {SVG_MEDIA_TYPE: {"schema": {"type": "string"}}},
        },
        404: _404,
        409: _409_NOT_RUN,
    },
)
def get_plot(
    job_id: PathId,
    plot: Annotated[PlotName, PathParam(description="which plot")],
    request: Request,
    user: CurrentUser,
    session: SessionDep,
) -> Response:
    """A tracking plot of the job: ``force`` (measured and desired, phases shaded),
    ``position`` (deviation from the plan along the tool axis and laterally, mm), ``speed``
    (planned and actual TCP speed) or ``path3d`` (the TCP path coloured by |force error|)."""
    svg = svc.plot_svg(session, request.app.state.engine, user, job_id, plot)
    return Response(svg, media_type=SVG_MEDIA_TYPE, headers={"Cache-Control": "no-cache"})


@router.get(
    "/{job_id}/report.pdf",
    dependencies=[READ],
    response_class=Response,
    responses={
        200: {
            "description": "the report as PDF: title page with the metrics, the four plots, "
            "the roughness table and the removal",
            "content": {PDF_MEDIA_TYPE: {"schema": {"type": "string", "format": "binary"}}},
        },
        404: _404,
        409: _409_NOT_RUN,
    },
)
def get_report_pdf(
    job_id: PathId,
    request: Request,
    runtime: Runtime,
    user: CurrentUser,
    session: SessionDep,
    holm_family: HolmFamily = "table",
) -> Response:
    """The report as a PDF (matplotlib): the job, recipe version and metrics, the force,
    position, speed and 3D path plots, the roughness table and the material removal."""
    pdf = svc.report_pdf(
        session,
        request.app.state.engine,
        user,
        job_id,
        nominal_period_s=_nominal_period_s(runtime),
        holm_family=holm_family,
    )
    return _download(pdf, PDF_MEDIA_TYPE, f"job-{job_id}-report.pdf")


@router.get(
    "/{job_id}/report.csv",
    dependencies=[READ],
    response_class=Response,
    responses={
        200: {
            "description": "the report as one long table: section,point,metric,stage,quantity,"
            "value,unit (docs/reports.md)",
            "content": {CSV_MEDIA_TYPE: {"schema": {"type": "string"}}},
        },
        404: _404,
    },
)
def get_report_csv(
    job_id: PathId,
    request: Request,
    runtime: Runtime,
    user: CurrentUser,
    session: SessionDep,
    holm_family: HolmFamily = "table",
) -> Response:
    """The report as CSV, one long table (``section,point,metric,stage,quantity,value,unit``):
    the job, its metrics, the telemetry summary, the roughness table and the removal."""
    data = svc.report_data(
        session,
        request.app.state.engine,
        user,
        job_id,
        nominal_period_s=_nominal_period_s(runtime),
        holm_family=holm_family,
    )
    return _download(svc.report_csv(data), CSV_MEDIA_TYPE, f"job-{job_id}-report.csv")
