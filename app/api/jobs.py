"""``/api/v1/jobs``: create jobs (idempotently for the MES), list, read, release and cancel them.

Operators, engineers, admins and the MES read; operators, admins and the MES create, release
and cancel, start, stop and abort. Every change is audited in its own transaction
(:mod:`app.services.jobs`).

``POST /jobs`` with an ``Idempotency-Key`` header may be retried: the same key with the same
body from the same user answers the job created first (200, ``Idempotent-Replayed: true``);
the key with another body, or from another user, is a 409 problem.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Body, Header, Query, Request, Response
from fastapi.responses import StreamingResponse
from pydantic import AwareDatetime

from app.api.cell import Runtime
from app.api.deps import (
    CurrentUser,
    SessionDep,
    StopUser,
    request_arrival_ns,
    require_roles,
    require_stop_roles,
)
from app.api.job_schemas import (
    IDEMPOTENCY_KEY_MAX,
    IDEMPOTENCY_KEY_PATTERN,
    Cell,
    JobCancel,
    JobCreate,
    JobDetail,
    JobMetrics,
    JobPlanOptionsOut,
    JobPlanSummary,
    JobPublic,
    JobState,
    JobTransitionOut,
    MesReference,
    problem_response,
)
from app.api.pagination import Limit, Offset, Page
from app.api.params import PathId
from app.api.routing import api_router
from app.api.stop_gate import posted_stop
from app.api.stop_schemas import JobStopAccepted
from app.models import Job, User
from app.services import job_results as results
from app.services import jobs as svc
from app.services.cell import CellRuntime

router = api_router(prefix="/jobs", tags=["jobs"])

READ = require_roles(*svc.READ_ROLES)
WRITE = require_roles(*svc.WRITE_ROLES)
#: WRITE for the stop routes: the same roles and scope, on the stop path (app/api/deps.py).
STOP = require_stop_roles(*svc.WRITE_ROLES)
REPLAYED_HEADER = "Idempotent-Replayed"

IdempotencyKey = Annotated[
    str | None,
    Header(
        alias="Idempotency-Key",
        min_length=1,
        max_length=IDEMPOTENCY_KEY_MAX,
        pattern=IDEMPOTENCY_KEY_PATTERN,
        description="1–255 printable ASCII characters; a retry with the same key and body "
        "answers the job created first",
        examples=["mes-7f3c2a9e-0001"],
    ),
]
QueryId = Annotated[int | None, Query(ge=1, le=svc.MAX_ID)]

_LOCATION = {"description": "the job's URL", "schema": {"type": "string"}}
_404 = problem_response("no such job", {"title": "Not Found", "status": 404, "detail": "no job 12"})
_409_STATE = problem_response(
    "the job is in a state that does not allow this",
    {
        "title": "Conflict",
        "status": 409,
        "detail": "job 12 is running: only a draft or ready job can be cancelled",
    },
)


def _public(view: svc.JobView) -> dict[str, Any]:
    job = view.job
    return {
        "id": job.id,
        "state": job.state,
        "phase": job.phase,
        "reason": job.reason,
        "path_id": job.path_id,
        "path_name": view.path_name,
        "path_version": job.path_version,
        "recipe_id": view.recipe_id,
        "recipe_name": view.recipe_name,
        "recipe_version_id": job.recipe_version_id,
        "recipe_version": view.recipe_version,
        "mes_reference": job.mes_reference,
        "cell": job.cell,
        "created_by": view.created_by,
        "created_at": job.created_at,
        "started_at": job.started_at,
        "finished_at": job.finished_at,
        "plan_options": JobPlanOptionsOut.model_validate(job.plan_options),
        "plan_summary": None
        if job.plan_summary is None
        else JobPlanSummary.model_validate(job.plan_summary),
        "metrics": job.metrics,
        "transitions": [JobTransitionOut.model_validate(t) for t in job.transitions],
    }


def _detail(session: SessionDep, job: Job) -> JobDetail:
    (view,) = svc.views(session, [job])
    return JobDetail(**_public(view), waypoints=svc.waypoints_of(job))


@router.post(
    "",
    status_code=201,
    dependencies=[WRITE],
    response_model=JobDetail,
    responses={
        201: {"description": "the new draft job", "headers": {"Location": _LOCATION}},
        200: {
            "description": f"a replay: the job this key created first (``{REPLAYED_HEADER}: "
            "true``)",
            "model": JobDetail,
            "headers": {
                "Location": _LOCATION,
                REPLAYED_HEADER: {"schema": {"type": "string", "enum": ["true"]}},
            },
        },
        409: problem_response(
            "the Idempotency-Key was used for a different request",
            {
                "title": "Conflict",
                "status": 409,
                "detail": "Idempotency-Key 'mes-7f3c2a9e-0001' was used for a different "
                "request: send a new key for a new job",
            },
        ),
        422: problem_response(
            "invalid body or header, an unknown or unrunnable path or recipe version, or a "
            "path the planner refuses",
            {
                "title": "Unprocessable Content",
                "status": 422,
                "detail": "recipe_version_id: recipe version 7 may not run: force_n: 120 N is "
                "above the cell's limit of 100 N",
                "errors": [
                    {
                        "loc": ["body", "recipe_version_id", "force_n"],
                        "msg": "recipe_version_id: recipe version 7 may not run: force_n: "
                        "120 N is above the cell's limit of 100 N",
                        "type": "value_error",
                    }
                ],
            },
        ),
    },
)
def create_job(
    body: JobCreate,
    request: Request,
    runtime: Runtime,
    response: Response,
    user: CurrentUser,
    session: SessionDep,
    idempotency_key: IdempotencyKey = None,
) -> JobDetail:
    """Create a ``draft`` job: snapshot the path, plan it with the recipe version, lock that.

    201 with ``Location``; a replayed ``Idempotency-Key`` is 200 with the first job.
    """
    req = svc.JobRequest(
        path_id=body.path_id,
        recipe_version_id=body.recipe_version_id,
        mes_reference=body.mes_reference,
        cell=body.cell if body.cell is not None else runtime.name,
        plan=svc.PlanOptions(**body.plan.model_dump()),
    )
    job, replayed = svc.create_job(session, user, req, idempotency_key=idempotency_key)
    if replayed:
        response.status_code = 200
        response.headers[REPLAYED_HEADER] = "true"
    response.headers["Location"] = f"{request.url.path}/{job.id}"
    return _detail(session, job)


@router.get("", dependencies=[READ])
def list_jobs(
    user: CurrentUser,
    session: SessionDep,
    state: Annotated[
        list[JobState] | None, Query(description="repeat for several states (any of them)")
    ] = None,
    path_id: QueryId = None,
    recipe_version_id: QueryId = None,
    recipe_id: QueryId = None,
    mes_reference: Annotated[MesReference | None, Query()] = None,
    cell: Annotated[Cell | None, Query()] = None,
    created_after: Annotated[
        AwareDatetime | None,
        Query(description="created at or after this time (ISO 8601 with a timezone)"),
    ] = None,
    created_before: Annotated[
        AwareDatetime | None,
        Query(description="created before this time (ISO 8601 with a timezone)"),
    ] = None,
    limit: Limit = 50,
    offset: Offset = 0,
) -> Page[JobPublic]:
    """Jobs, newest first; filters combine (all must hold). No waypoints here."""
    filters = svc.JobFilter(
        states=tuple(dict.fromkeys(state or ())),
        path_id=path_id,
        recipe_version_id=recipe_version_id,
        recipe_id=recipe_id,
        mes_reference=mes_reference,
        cell=cell,
        created_after=created_after,
        created_before=created_before,
    )
    rows, total = svc.list_jobs(session, user, filters, limit=limit, offset=offset)
    return Page[JobPublic](
        items=[JobPublic(**_public(v)) for v in svc.views(session, rows)],
        total=total,
        limit=limit,
        offset=offset,
    )


@router.get("/{job_id}", dependencies=[READ], responses={404: _404})
def get_job(job_id: int, user: CurrentUser, session: SessionDep) -> JobDetail:
    """A job with its transitions and the snapshot of its path's waypoints."""
    return _detail(session, svc.get_job(session, user, job_id))


@router.post(
    "/{job_id}/release",
    dependencies=[WRITE],
    responses={
        404: _404,
        409: problem_response(
            "the job is not a draft, or its recipe version no longer passes the cell's limits",
            {
                "title": "Conflict",
                "status": 409,
                "detail": "job 12 is ready: only a draft job can be released",
            },
        ),
    },
)
def release_job(job_id: int, user: CurrentUser, session: SessionDep) -> JobDetail:
    """``draft`` → ``ready``, re-checking the recipe version against the current limits."""
    return _detail(session, svc.release_job(session, user, job_id))


@router.post(
    "/{job_id}/cancel",
    dependencies=[WRITE],
    responses={404: _404, 409: _409_STATE},
)
def cancel_job(
    job_id: int,
    user: CurrentUser,
    session: SessionDep,
    body: Annotated[JobCancel | None, Body()] = None,
) -> JobDetail:
    """``draft`` or ``ready`` → ``cancelled``, with an optional reason."""
    reason = None if body is None else body.reason
    return _detail(session, svc.cancel_job(session, user, job_id, reason))


# --- running ----------------------------------------------------------------------------------

_409_RUN = problem_response(
    "the job is not ready (or not running), is for another cell, or the cell is busy",
    {
        "title": "Conflict",
        "status": 409,
        "detail": "cell 'sim' is running job 11: one job at a time",
    },
)
_503 = problem_response(
    "the cell's worker is not running (it restarts by itself)",
    {
        "title": "Service Unavailable",
        "status": 503,
        "detail": "cannot start a job: the cell's worker is restarting",
    },
)


@router.post(
    "/{job_id}/start", dependencies=[WRITE], responses={404: _404, 409: _409_RUN, 503: _503}
)
def start_job(job_id: int, runtime: Runtime, user: CurrentUser, session: SessionDep) -> JobDetail:
    """``ready`` → ``running``: plan the job's snapshot at the cell's rate and run it.

    One running job per cell (409 otherwise). Follow it on ``GET /jobs/{id}`` or the
    ``/cell/live`` websocket; it ends ``done``, ``stopped`` or ``failed`` with a reason.
    """
    return _detail(session, runtime.start_job(session, user, job_id))


async def _stop(request: Request, user: User, job_id: int, abort: bool) -> JobStopAccepted:
    runtime: CellRuntime = request.app.state.cell
    accepted = await runtime.stop_job_now(
        user,
        job_id,
        abort=abort,
        arrival_ns=request_arrival_ns(request),
        touches=getattr(request.state, "touches", None),
        early=posted_stop(request),
    )
    return JobStopAccepted.model_validate(accepted)


@router.post(
    "/{job_id}/stop",
    status_code=202,
    dependencies=[STOP],
    responses={404: _404, 409: _409_RUN, 503: _503},
)
async def stop_job(job_id: PathId, request: Request, user: StopUser) -> JobStopAccepted:
    """Ask a running job to stop gently: the force ramps down, the tool retracts, the job
    ends ``stopped``. 202: sent to the worker, before any database work (docs/api.md
    "Stops"); the job is still running when this answers and its end follows."""
    return await _stop(request, user, job_id, abort=False)


@router.post(
    "/{job_id}/abort",
    status_code=202,
    dependencies=[STOP],
    responses={404: _404, 409: _409_RUN, 503: _503},
)
async def abort_job(job_id: PathId, request: Request, user: StopUser) -> JobStopAccepted:
    """Stop the robot now (no ramp-down, no retract); the job ends ``stopped`` ("aborted").
    202 as for a stop."""
    return await _stop(request, user, job_id, abort=True)


_409_NOT_RUN = problem_response(
    "the job has not run",
    {"title": "Conflict", "status": 409, "detail": "job 12 is draft: it has not run"},
)


@router.get(
    "/{job_id}/telemetry",
    dependencies=[READ],
    response_class=StreamingResponse,
    responses={
        200: {
            "description": "one row per control tick (mm, rad, N, N·m, s); see docs/api.md",
            "content": {"text/csv": {"schema": {"type": "string"}}},
        },
        404: _404,
        409: _409_NOT_RUN,
    },
)
def job_telemetry(
    job_id: int, request: Request, user: CurrentUser, session: SessionDep
) -> StreamingResponse:
    """The job's telemetry as CSV, as far as it was committed (a crash loses ≤ 0.2 s)."""
    job, pieces = results.telemetry_csv(session, request.app.state.engine, user, job_id)
    return StreamingResponse(
        pieces,
        media_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="job-{job.id}-telemetry.csv"'},
    )


@router.get("/{job_id}/metrics", dependencies=[READ], responses={404: _404, 409: _409_NOT_RUN})
def job_metrics(
    job_id: int, request: Request, runtime: Runtime, user: CurrentUser, session: SessionDep
) -> JobMetrics:
    """The job's metrics (docs/reports.md, "Metrics": force RMS error, overshoot, path
    deviation, contact loss, loop statistics…); ``final`` is false while it runs (computed
    from what is committed)."""
    view = results.job_metrics_view(
        session, request.app.state.engine, user, job_id, 1.0 / runtime.cell.robot.rate_hz
    )
    return JobMetrics.model_validate(view)
