"""The report pages: a job's metrics, plots, roughness and material removal; two jobs compared.

- ``/reports``: the jobs that ran and ended, newest first, with two radio columns to pick the
  pair to compare;
- ``/reports/{job_id}``: the report (metrics and telemetry summary rendered here; the plots as
  ``<img>`` of ``/api/v1/reports/{id}/plots/*.svg``; roughness entry and statistics, height-map
  upload and removal by ``web/static/js/report.js`` from the report's JSON embedded in the
  page, and through the API afterwards);
- ``/reports/compare?a=&b=``: two jobs' metrics side by side with differences, and their force
  plots (without both ids: a form to choose them).

Every role may look; the API behind the page decides who may write (operators, engineers,
admins), and the page shows the editors only to them.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any

from fastapi import HTTPException, Query, Request
from fastapi import Path as PathParam
from fastapi.responses import HTMLResponse, Response

from app import labels
from app.api.deps import SessionDep
from app.api.reports import Comparison, Report
from app.api.routing import api_router
from app.services import reports as svc
from app.services.common import NotFoundError
from app.services.jobs import MAX_ID
from web.pages import Viewer, render

router = api_router(include_in_schema=False)

PAGE_SIZE = 50
#: The plots as their ``alt`` and a failure message name them.
PLOT_NAMES = {
    "force": "force plot",
    "speed": "speed plot",
    "position": "path deviation plot",
    "path3d": "3D path, coloured by force error",
}
JobId = Annotated[int, PathParam(ge=1, le=MAX_ID)]
OptionalJob = Annotated[int | None, Query(ge=1, le=MAX_ID)]


def _nominal_period_s(request: Request) -> float:
    return 1.0 / float(request.app.state.cell.cell.robot.rate_hz)


def _number(value: float | None, digits: int = 4) -> str:
    """A value for a table cell: ``–`` for none, else ``digits`` significant digits."""
    if value is None:
        return "–"
    if (float(value).is_integer() or abs(value) >= 10**digits) and abs(value) < 1e15:
        return str(round(value))
    return f"{value:.{digits}g}"


def _when(iso: str | None) -> str:
    """An ISO 8601 time from the JSON as ``2024-05-01 08:00:00 UTC``."""
    if not iso:
        return "–"
    return datetime.fromisoformat(iso).strftime("%Y-%m-%d %H:%M:%S UTC")


@router.get("/reports", response_class=HTMLResponse)
def reports_page(
    request: Request,
    ctx: Viewer,
    session: SessionDep,
    offset: Annotated[int, Query(ge=0, le=1_000_000)] = 0,
) -> Response:
    views, total = svc.finished_jobs(session, ctx.user, limit=PAGE_SIZE, offset=offset)
    rows: list[dict[str, Any]] = []
    for view in views:
        job = view.job
        metrics = job.metrics or {}
        rows.append(
            {
                "id": job.id,
                "state": job.state,
                "reason": job.reason,
                "recipe_id": view.recipe_id,
                "recipe_name": view.recipe_name,
                "recipe_version": view.recipe_version,
                "path_id": job.path_id,
                "path_name": view.path_name,
                "started_at": job.started_at,
                "finished_at": job.finished_at,
                "force_rms": _number(metrics.get("force_rms_error_n")),
                "path_rms": _number(metrics.get("path_rms_error_mm")),
            }
        )
    return render(
        request,
        "reports.html",
        ctx,
        rows=rows,
        words=labels.METRICS,
        total=total,
        offset=offset,
        page_size=PAGE_SIZE,
    )


@router.get("/reports/compare", response_class=HTMLResponse)
def compare_page(
    request: Request,
    ctx: Viewer,
    session: SessionDep,
    a: OptionalJob = None,
    b: OptionalJob = None,
) -> Response:
    if a is None or b is None:
        return render(request, "report_compare.html", ctx, comparison=None, a=a, b=b)
    try:
        data = svc.compare(
            session,
            request.app.state.engine,
            ctx.user,
            a,
            b,
            nominal_period_s=_nominal_period_s(request),
        )
    except NotFoundError as e:
        raise HTTPException(404, str(e)) from None
    comparison = Comparison.model_validate(data).model_dump(mode="json")
    for row in comparison["rows"]:
        row["label"] = labels.caption(row["name"]).removesuffix(f" ({row['unit']})")
        for key in ("a", "b", "difference"):
            row[f"{key}_text"] = _number(row[key])
        pct = row["relative_pct"]
        row["relative_text"] = "–" if pct is None else f"{pct:+.1f} %"
    return render(request, "report_compare.html", ctx, comparison=comparison, a=a, b=b)


@router.get("/reports/{job_id}", response_class=HTMLResponse)
def report_page(request: Request, job_id: JobId, ctx: Viewer, session: SessionDep) -> Response:
    try:
        data = svc.report_data(
            session,
            request.app.state.engine,
            ctx.user,
            job_id,
            nominal_period_s=_nominal_period_s(request),
        )
    except NotFoundError as e:
        raise HTTPException(404, str(e)) from None
    report = Report.model_validate(data).model_dump(mode="json")
    metrics = [
        {
            "name": name,
            "label": labels.METRICS[name].text,
            "hint": labels.METRICS[name].hint,
            "value": _number(report["metrics"]["values"][name]),
            "unit": report["metrics"]["units"][name],
        }
        for name in report["metrics"]["values"]
    ]
    phases = [
        {"name": name, "seconds": _number(seconds, 3)}
        for name, seconds in report["telemetry"]["phases_s"].items()
    ]
    controller = labels.CONTROLLERS.get(report["job"]["recipe"]["controller"])
    return render(
        request,
        "report.html",
        ctx,
        report=report,
        metrics=metrics,
        phases=phases,
        controller=report["job"]["recipe"]["controller"] if controller is None else controller.text,
        words={name: {"text": w.text, "hint": w.hint} for name, w in labels.STATISTICS.items()},
        plots=("force", "speed", "position", "path3d"),
        plot_names=PLOT_NAMES,
        can_write=ctx.user.role in svc.WRITE_ROLES,
        fmt=_number,
        when=_when,
    )
