"""``/api/v1/recipes``: process recipes, their versions, and the validation report.

Operators, engineers, admins and the MES read and validate (a validation stores nothing and
audits nothing); engineers and admins create and change. A version used by a job is locked:
changing it is a 409 problem, a new version is the way to change it. A version that breaks a
hard check (a non-positive force, a force above the cell limit, gains its controller refuses,
…) is not stored: a 422 problem naming the field. The soft checks — feasibility on a path,
stability behind the cell's servo — come as a report from the ``validate`` routes.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Body, Header, HTTPException, Request, Response

from app.api.deps import CurrentUser, SessionDep, require_roles
from app.api.pagination import Limit, Offset, Page
from app.api.recipe_schemas import (
    PlanPublic,
    RecipeCreate,
    RecipeCreated,
    RecipePublic,
    RecipeSummary,
    RecipeUpdate,
    ReportError,
    ReportWarning,
    StabilityPublic,
    ValidateParams,
    ValidateUnsaved,
    ValidationReport,
    VersionCreate,
    VersionPublic,
    VersionSummary,
    VersionUpdate,
)
from app.api.routing import api_router
from app.api.versioning import PRECONDITION_FAILED, if_match_tag, precondition_failed
from app.models import Recipe, RecipeVersion
from app.services import recipes as svc

router = api_router(prefix="/recipes", tags=["recipes"])

READ = require_roles(*svc.READ_ROLES)
WRITE = require_roles(*svc.WRITE_ROLES)
# Validating changes nothing: a POST for its body, but a read for token scopes.
VALIDATE = require_roles(*svc.READ_ROLES, scope="recipes:read")

_NOT_FOUND: dict[int | str, dict[str, Any]] = {404: {"description": "no such recipe or version"}}
_LOCKED: dict[int | str, dict[str, Any]] = {
    409: {"description": "the version was used by a job and is immutable: create a new version"}
}
_NAME_TAKEN: dict[int | str, dict[str, Any]] = {
    409: {"description": "another recipe has that name"}
}
IfMatch = Annotated[
    str | None,
    Header(alias="If-Match", description="the version's ETag (GET /recipes/{id}/versions/{n})"),
]


def _data(body: VersionCreate) -> svc.VersionData:
    return svc.VersionData(**body.model_dump(include=set(svc.VERSION_FIELDS)))


def _recipe(recipe: Recipe) -> RecipePublic:
    versions = [VersionSummary.model_validate(v) for v in recipe.versions]
    return RecipePublic(
        id=recipe.id,
        name=recipe.name,
        description=recipe.description,
        created_at=recipe.created_at,
        latest_version=max((v.version for v in versions), default=0),
        versions=versions,
    )


def _version(version: RecipeVersion, response: Response | None = None) -> VersionPublic:
    """The version's body; with ``response``, its ETag too (what a PATCH sends back)."""
    if response is not None:
        response.headers["ETag"] = f'"{svc.version_etag(version)}"'
    return VersionPublic.model_validate(version)


def _check_path_scope(request: Request, path_id: int | None) -> None:
    """Planning on a path reads the path: a token needs ``paths:read`` for that too."""
    if path_id is None or getattr(request.state, "auth", None) != "token":
        return
    if "paths:read" not in getattr(request.state, "token_scopes", ()):
        raise HTTPException(403, "this API token lacks the scope 'paths:read' (for path_id)")


def _field(loc: tuple[str | int, ...] | None) -> str | None:
    return None if loc is None else ".".join(str(part) for part in loc)


def _report(report: svc.Report) -> ValidationReport:
    s = report.stability
    stability = None
    if s is not None:
        finite = s.ke_limit_n_per_m != float("inf")
        stability = StabilityPublic(
            model=s.model,
            stable=s.stable,
            ke_min_n_per_m=s.ke_min_n_per_m,
            ke_max_n_per_m=s.ke_max_n_per_m,
            ke_limit_n_per_m=s.ke_limit_n_per_m if finite else None,
            ke_margin=s.ke_margin if finite else None,
            damping_ratio=s.damping_ratio,
            spectral_radius=s.spectral_radius,
            worst_case=s.worst_case,
            messages=list(s.messages),
        )
    p = report.plan
    plan = None
    if p is not None:
        plan = PlanPublic(
            points=p.points,
            length_mm=p.length_mm,
            duration_s=p.duration_s,
            samples=p.samples,
            peak_speed_mm_per_s=p.peak_speed_mm_per_s,
            warnings=[
                ReportWarning(field=_field(w.loc), code=w.code, message=w.message)
                for w in p.warnings
            ],
        )
    return ValidationReport(
        ok=report.ok,
        errors=[ReportError(field=_field(e.loc) or "", message=e.message) for e in report.errors],
        warnings=[
            ReportWarning(field=_field(w.loc), code=w.code, message=w.message)
            for w in report.warnings
        ],
        stability=stability,
        plan=plan,
    )


# --- recipes ----------------------------------------------------------------------------------


@router.post("", status_code=201, dependencies=[WRITE], responses=_NAME_TAKEN)
def create_recipe(
    body: RecipeCreate, request: Request, user: CurrentUser, session: SessionDep, response: Response
) -> RecipeCreated:
    """A new recipe and its version 1."""
    recipe, version = svc.create_recipe(
        session, user, body.name, _data(body.version), description=body.description
    )
    response.headers["Location"] = f"{request.url.path}/{recipe.id}"
    return RecipeCreated(**_recipe(recipe).model_dump(), version=_version(version))


@router.get("", dependencies=[READ])
def list_recipes(
    user: CurrentUser, session: SessionDep, limit: Limit = 50, offset: Offset = 0
) -> Page[RecipeSummary]:
    """One page of recipes (oldest first), each with its latest version number."""
    rows, total = svc.list_recipes(session, user, limit=limit, offset=offset)
    return Page[RecipeSummary](
        items=[
            RecipeSummary(
                id=r.id,
                name=r.name,
                description=r.description,
                created_at=r.created_at,
                latest_version=latest,
            )
            for r, latest in rows
        ],
        total=total,
        limit=limit,
        offset=offset,
    )


@router.post("/validate", dependencies=[VALIDATE])
def validate_unsaved(
    body: ValidateUnsaved, request: Request, user: CurrentUser, session: SessionDep
) -> ValidationReport:
    """Check an unsaved version (and plan it on ``path_id`` if given). Stores nothing."""
    _check_path_scope(request, body.path_id)
    report = svc.validate_data(session, user, _data(body), path_id=body.path_id)
    return _report(report)


@router.get("/{recipe_id}", dependencies=[READ], responses=_NOT_FOUND)
def get_recipe(recipe_id: int, user: CurrentUser, session: SessionDep) -> RecipePublic:
    """A recipe with a summary of every version."""
    return _recipe(svc.get_recipe(session, user, recipe_id))


@router.patch("/{recipe_id}", dependencies=[WRITE], responses={**_NOT_FOUND, **_NAME_TAKEN})
def update_recipe(
    recipe_id: int, body: RecipeUpdate, user: CurrentUser, session: SessionDep
) -> RecipePublic:
    """Rename the recipe or change its description (the versions are not touched)."""
    recipe = svc.update_recipe(
        session, user, recipe_id, name=body.name, description=body.description
    )
    return _recipe(recipe)


# --- versions ---------------------------------------------------------------------------------


@router.get("/{recipe_id}/versions", dependencies=[READ], responses=_NOT_FOUND)
def list_versions(
    recipe_id: int, user: CurrentUser, session: SessionDep, limit: Limit = 50, offset: Offset = 0
) -> Page[VersionPublic]:
    """One page of the recipe's versions, full fields."""
    rows, total = svc.list_versions(session, user, recipe_id, limit=limit, offset=offset)
    return Page[VersionPublic](
        items=[_version(v) for v in rows], total=total, limit=limit, offset=offset
    )


@router.post("/{recipe_id}/versions", status_code=201, dependencies=[WRITE], responses=_NOT_FOUND)
def add_version(
    recipe_id: int,
    body: VersionCreate,
    request: Request,
    user: CurrentUser,
    session: SessionDep,
    response: Response,
) -> VersionPublic:
    """Version n + 1 of the recipe, every field given (nothing is copied from version n)."""
    version = svc.add_version(session, user, recipe_id, _data(body))
    response.headers["Location"] = f"{request.url.path}/{version.version}"
    return _version(version, response)


@router.get("/{recipe_id}/versions/{number}", dependencies=[READ], responses=_NOT_FOUND)
def get_version(
    recipe_id: int, number: int, user: CurrentUser, session: SessionDep, response: Response
) -> VersionPublic:
    """One version of a recipe; the ETag is a digest of its fields (send it as If-Match to
    change it)."""
    return _version(svc.get_version(session, user, recipe_id, number), response)


@router.patch(
    "/{recipe_id}/versions/{number}",
    dependencies=[WRITE],
    responses={**_NOT_FOUND, **_LOCKED, **PRECONDITION_FAILED},
)
def update_version(
    recipe_id: int,
    number: int,
    body: VersionUpdate,
    user: CurrentUser,
    session: SessionDep,
    response: Response,
    if_match: IfMatch = None,
) -> VersionPublic:
    """Change fields of a version no job has used yet; needs the version's ETag as If-Match
    (428 without, 412 when someone changed it since)."""
    expected = if_match_tag(if_match, "recipe version", svc.ETAG_PATTERN)
    changes = body.model_dump(exclude_unset=True)
    with precondition_failed():
        version = svc.update_version(
            session, user, recipe_id, number, changes, expected_etag=expected
        )
    return _version(version, response)


@router.post(
    "/{recipe_id}/versions/{number}/validate", dependencies=[VALIDATE], responses=_NOT_FOUND
)
def validate_version(
    recipe_id: int,
    number: int,
    request: Request,
    user: CurrentUser,
    session: SessionDep,
    body: Annotated[ValidateParams | None, Body()] = None,
) -> ValidationReport:
    """Check a stored version against the limits as they are now (and plan it on
    ``path_id`` if given). Stores nothing."""
    path_id = None if body is None else body.path_id
    _check_path_scope(request, path_id)
    return _report(svc.validate_version(session, user, recipe_id, number, path_id=path_id))
