"""Bodies of the jobs router, with the examples the OpenAPI document shows.

Poses are millimetres and a rotation vector in radians, robot base frame; times are ISO 8601
with a timezone (UTC in answers).
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from app.api.problems import PROBLEM_JSON
from app.planning import DEFAULT_RATE_HZ
from app.services.jobs import MAX_ID, MAX_KEY_CHARS, MAX_REASON_CHARS, MAX_REFERENCE_CHARS

JobState = Literal[
    "draft", "ready", "running", "done", "stopped", "failed", "interrupted", "cancelled"
]
Id = Annotated[int, Field(strict=True, ge=1, le=MAX_ID)]
Cell = Annotated[str, Field(pattern=r"^[A-Za-z0-9_.\-]{1,64}$", examples=["sim"])]
#: No control characters (PostgreSQL's text refuses NUL), not blank.
MES_REFERENCE_PATTERN = r"^[^\x00-\x1f\x7f]*[^\x00-\x20\x7f][^\x00-\x1f\x7f]*$"
MesReference = Annotated[
    str,
    Field(
        min_length=1,
        max_length=MAX_REFERENCE_CHARS,
        pattern=MES_REFERENCE_PATTERN,
        examples=["WO-4711/10"],
    ),
]
#: What an ``Idempotency-Key`` header may be: 1–255 printable ASCII characters.
IDEMPOTENCY_KEY_PATTERN = r"^[\x20-\x7e]+$"
IDEMPOTENCY_KEY_MAX = MAX_KEY_CHARS

_TIME = "2024-05-01T08:00:00Z"


class JobPlanOptions(BaseModel):
    """How the job's path is planned; speed and ramps come from the recipe version."""

    model_config = ConfigDict(extra="forbid", strict=True)

    fit: Literal["interpolate", "approximate", "composite"] = "interpolate"
    degree: Annotated[int, Field(ge=1)] | None = None
    timing: Literal["accurate", "quintic"] = "accurate"
    spin: Literal["fixed", "free"] = "fixed"
    rate_hz: Annotated[float, Field(allow_inf_nan=False, gt=0, le=10_000)] = DEFAULT_RATE_HZ


class JobCreate(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {"path_id": 3, "recipe_version_id": 7},
                {
                    "path_id": 3,
                    "recipe_version_id": 7,
                    "mes_reference": "WO-4711/10",
                    "cell": "cell-1",
                    "plan": {"fit": "approximate", "degree": 5, "rate_hz": 500.0},
                },
            ]
        },
    )

    path_id: Id
    recipe_version_id: Id
    #: The MES's own reference (work order, operation); listed with ``?mes_reference=``.
    mes_reference: MesReference | None = None
    #: The cell that is to run it; default: the cell this service runs.
    cell: Cell | None = None
    plan: JobPlanOptions = JobPlanOptions()


class JobCancel(BaseModel):
    model_config = ConfigDict(
        extra="forbid", json_schema_extra={"examples": [{"reason": "wrong part on the fixture"}]}
    )

    #: Free text (newlines allowed, NUL not), not blank.
    reason: (
        Annotated[
            str, Field(min_length=1, max_length=MAX_REASON_CHARS, pattern=r"^[^\x00]*\S[^\x00]*$")
        ]
        | None
    ) = None


class JobPlanOptionsOut(BaseModel):
    fit: str
    degree: int | None
    timing: str
    spin: str
    rate_hz: float


class PlanWarningOut(BaseModel):
    code: str
    message: str
    value: float | None


class JobPlanSummary(BaseModel):
    """The plan as validated when the job was created."""

    length_mm: float | None
    duration_s: float | None
    samples: int
    fit_max_deviation_mm: float | None
    warnings: list[PlanWarningOut]


class JobTransitionOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    from_state: JobState | None
    to_state: JobState
    reason: str | None
    at: datetime


_EXAMPLE: dict[str, Any] = {
    "id": 12,
    "state": "draft",
    "phase": None,
    "reason": "created by line",
    "path_id": 3,
    "path_name": "door panel, top",
    "path_version": 4,
    "recipe_id": 2,
    "recipe_name": "P240 finish",
    "recipe_version_id": 7,
    "recipe_version": 3,
    "mes_reference": "WO-4711/10",
    "cell": "sim",
    "created_by": "line",
    "created_at": _TIME,
    "started_at": None,
    "finished_at": None,
    "plan_options": {
        "fit": "interpolate",
        "degree": None,
        "timing": "accurate",
        "spin": "fixed",
        "rate_hz": 500.0,
    },
    "plan_summary": {
        "length_mm": 1681.9,
        "duration_s": 34.6,
        "samples": 17320,
        "fit_max_deviation_mm": 0.0,
        "warnings": [
            {
                "code": "tight_curvature",
                "message": "radius of curvature 4.2 mm at s = 812 mm",
                "value": 0.0042,
            }
        ],
    },
    "metrics": None,
    "transitions": [
        {"from_state": None, "to_state": "draft", "reason": "created by line", "at": _TIME}
    ],
}


class JobPublic(BaseModel):
    """A job as listed: everything but the waypoints snapshot."""

    model_config = ConfigDict(json_schema_extra={"examples": [_EXAMPLE]})

    id: int
    state: JobState
    #: While running: approach, contact, ramp, polish or retract.
    phase: str | None
    #: The reason of the latest transition.
    reason: str | None
    path_id: int
    #: The path's name, as people know it ("" if the path is gone).
    path_name: str = ""
    #: The path's version the job was created from (and runs).
    path_version: int
    recipe_id: int
    #: The recipe's name.
    recipe_name: str = ""
    recipe_version_id: int
    #: The recipe version's number within its recipe.
    recipe_version: int
    mes_reference: str | None
    cell: str
    #: The creator's username (None if the user is gone).
    created_by: str | None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    plan_options: JobPlanOptionsOut
    plan_summary: JobPlanSummary | None
    metrics: dict[str, Any] | None
    transitions: list[JobTransitionOut]


class JobDetail(JobPublic):
    """A job with the snapshot of its path."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    **_EXAMPLE,
                    "waypoints": [
                        [-761.58, 273.71, 201.17, 1.685, -1.6046, 0.6381],
                        [-751.25, 167.53, 260.11, 1.8299, -1.8496, 0.2826],
                    ],
                }
            ]
        }
    )

    #: ``[[x, y, z, rx, ry, rz], ...]`` in mm and rad, base frame, as the path was.
    waypoints: list[list[float]]


def problem_response(description: str, example: dict[str, Any]) -> dict[str, Any]:
    """An OpenAPI ``responses`` entry for one route's problem answer, with its example.

    The schema is the shared ``Problem`` (:mod:`app.api.problems` registers it); the router
    level documents the generic answers, this one says what the status means here.
    """
    return {
        "description": description,
        "content": {
            PROBLEM_JSON: {
                "schema": {"$ref": "#/components/schemas/Problem"},
                "example": {"type": "about:blank", **example},
            }
        },
    }


class JobMetrics(BaseModel):
    """A job's metrics (names of :data:`core.metrics.METRIC_NAMES`; null: not defined for this
    run, e.g. no polish phase) and its telemetry counts."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "job_id": 12,
                    "state": "done",
                    "final": True,
                    "metrics": {"force_rms_error_n": 0.21, "force_overshoot_pct": 1.4},
                    "telemetry": {"rows": 9120, "chunks": 46, "dropped": 0, "errors": []},
                }
            ]
        }
    )

    job_id: int
    state: JobState
    #: False while the job runs: computed from the telemetry committed so far.
    final: bool
    metrics: dict[str, float | None]
    telemetry: dict[str, Any]
