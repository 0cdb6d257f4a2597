"""``/api/v1/paths/{id}/plan`` and ``…/trajectory.csv``: plan a taught path.

Reading roles may plan (nothing is stored, nothing audited). The endpoints are synchronous:
FastAPI runs them in its threadpool, so the CPU work does not block the event loop. A path the
planner refuses is a 422 problem naming the field (``v_max_mm_per_s``, ``waypoints``, …).
The plan itself is a summary (:func:`core.planner.plan_summary`): the same numbers and warnings
as the sampled trajectory, in about half its time, since no pose is evaluated; the CSV samples
every pose, a window at a time, and streams them.
"""

from __future__ import annotations

import math
from typing import Annotated

from fastapi import Query, Request
from fastapi.responses import StreamingResponse

from app.api.deps import CurrentUser, SessionDep, require_roles
from app.api.params import PathId
from app.api.path_schemas import (
    PlanParams,
    PlanQuery,
    PlanSummary,
    PlanWarningPublic,
    StabilitySummary,
)
from app.api.routing import api_router
from app.config.settings import Settings
from app.formats.pose_csv import iter_trajectory_csv
from app.models import RecipeVersion
from app.services import paths as svc
from app.services import recipes
from core.poses import MM_PER_M

router = api_router(prefix="/paths", tags=["planning"])

# Planning changes nothing: a POST for its body, but a read for token scopes.
READ = require_roles(*svc.READ_ROLES, scope="paths:read")
CSV_MEDIA_TYPE = "text/csv"


@router.post("/{path_id}/plan", dependencies=[READ])
def plan(path_id: PathId, body: PlanParams, user: CurrentUser, session: SessionDep) -> PlanSummary:
    """Plan the path: length, duration, samples, fit deviation and warnings; with a recipe
    version also its stability check, and whatever would stop a job running it as warnings."""
    traj = svc.summarize(session, user, path_id, **body.model_dump())
    recipe_warnings: list[PlanWarningPublic] = []
    stability = None
    if body.recipe_version_id is not None:
        version = session.get(RecipeVersion, body.recipe_version_id)
        assert version is not None  # svc.summarize refused an unknown one
        report = recipes.version_report(session, version)
        s = report.stability
        if s is not None:
            stability = StabilitySummary(
                stable=s.stable,
                ke_min_n_per_m=s.ke_min_n_per_m,
                ke_max_n_per_m=s.ke_max_n_per_m,
                ke_limit_n_per_m=_finite_or_none(s.ke_limit_n_per_m),
                ke_margin=_finite_or_none(s.ke_margin),
                damping_ratio=s.damping_ratio,
            )
        for finding in report.errors:
            unstable = "unstable" in finding.message
            recipe_warnings.append(
                PlanWarningPublic(
                    code="unstable" if unstable else "recipe_not_runnable",
                    message=finding.message,
                    value=_finite_or_none(s.ke_limit_n_per_m) if unstable and s else None,
                )
            )
        # A path-free notice only where it applies to this path (issue 19).
        notices = recipes.path_notices(
            report.warnings, recipes.data_of(version), traj.length_m * MM_PER_M
        )
        recipe_warnings.extend(
            PlanWarningPublic(code=n.code, message=n.message, value=None) for n in notices
        )
    return PlanSummary(
        points=traj.path.knots_s_m.shape[0],
        length_mm=traj.length_m * MM_PER_M,
        duration_s=traj.duration_s,
        samples=traj.n_samples,
        fit_max_deviation_mm=traj.fit_max_deviation_m * MM_PER_M,
        peak_angular_speed_rad_per_s=traj.peak_angular_speed_rad_per_s,
        warnings=[
            PlanWarningPublic(code=w.code, message=w.message, value=_finite_or_none(w.value))
            for w in traj.warnings
        ]
        + recipe_warnings,
        stability=stability,
    )


def _finite_or_none(value: float) -> float | None:
    # JSON has no infinity: "no limit found" is null.
    return value if math.isfinite(value) else None


@router.get(
    "/{path_id}/trajectory.csv",
    dependencies=[READ],
    response_class=StreamingResponse,
    responses={200: {"content": {CSV_MEDIA_TYPE: {}}}},
)
def trajectory_csv(
    path_id: PathId,
    params: Annotated[PlanQuery, Query()],
    request: Request,
    user: CurrentUser,
    session: SessionDep,
) -> StreamingResponse:
    """The sampled trajectory, columns ``t,x,y,z,rx,ry,rz,qw,qx,qy,qz,s,v`` (s, mm, rad).

    At most ``POLISHCELL_MAX_TRAJECTORY_SAMPLES`` samples (a 422 naming ``rate_hz`` and what
    set the duration, before any is computed); sampled and sent a window at a time, so the
    service's memory does not grow with the file. The bytes are those `polishcell plan` writes.
    """
    settings: Settings = request.app.state.settings
    motion = svc.plan_unsampled(
        session,
        user,
        path_id,
        max_samples=settings.max_trajectory_samples,
        **params.model_dump(),
    )
    return StreamingResponse(iter_trajectory_csv(motion), media_type=CSV_MEDIA_TYPE)
