"""The operator's pages: workpieces, teaching paths, previewing and running jobs, recipes.

Each page is rendered here with the little it needs to exist (the object's name, who may
change it); its script fetches the rest from the JSON API and sends every change there, so
each change is checked and audited by the API like any client's. A page for an object that
does not exist is the 404 page. The one page built here in full is the comparison of two
recipe versions (``/recipes/{id}?a=1&b=2``): a read of two rows, a table.

The 3D view (``/scene/``) comes from elsewhere: a page shows its iframe only once the app
has one (``app.state.scene``).
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import HTTPException, Query, Request
from fastapi.responses import HTMLResponse, Response

from app import labels
from app.api.deps import SessionDep
from app.api.params import MAX_ID, PathId
from app.api.path_schemas import DEFAULT_FIT_TOLERANCE_MM
from app.api.recipe_schemas import VersionCreate
from app.api.routing import api_router
from app.models import JOB_STATES, RecipeVersion
from app.services import jobs as job_svc
from app.services import paths as path_svc
from app.services import recipe_fields
from app.services import recipes as recipe_svc
from app.services import workpieces as workpiece_svc
from app.services.common import NotFoundError
from app.services.recipe_templates import TEMPLATES
from core.control import DEFAULT_GAINS, GAIN_NAMES
from core.poses import MM_PER_M
from web.pages import ALL, TEACH_ROLES, PageContext, page, render

router = api_router(include_in_schema=False)

Anyone = Annotated[PageContext, page(*ALL)]


def _preview_instead(request: Request) -> tuple[str, str]:
    """Who may not teach a path may still preview it (read only). The id is the address's
    own text, not yet validated: anything but digits leads to the list."""
    path_id = str(request.path_params.get("path_id", ""))
    if not path_id.isdigit():
        return ("The paths", "/paths")
    return ("Preview this path instead (read only)", f"/paths/{path_id}/preview")


Teacher = Annotated[
    PageContext,
    page(
        *TEACH_ROLES,
        why="teaching moves the robot and changes the path",
        instead=_preview_instead,
    ),
]
VersionNumber = Annotated[int | None, Query(ge=1, le=MAX_ID)]

#: Who may change what (the API checks again; a page only hides what would be refused).
WORKPIECE_WRITERS = workpiece_svc.WRITE_ROLES
PATH_WRITERS = path_svc.WRITE_ROLES
JOB_WRITERS = job_svc.WRITE_ROLES
RECIPE_WRITERS = recipe_svc.WRITE_ROLES

#: The fields of a recipe version as the forms show them, in order, with their input kind:
#: ``number`` (finite float), ``integer``, ``controller`` (a select), ``gains`` (one input per
#: gain of the chosen controller), ``text``. The table of app.services.recipe_fields, as are
#: their words and units (app.labels.FIELDS).
VERSION_FIELDS: tuple[tuple[str, str], ...] = tuple((f.name, f.kind) for f in recipe_fields.FIELDS)


def version_fields() -> list[dict[str, str]]:
    """The form's fields with their words, unit and hint (what it does and its range)."""
    out = []
    for name, kind in VERSION_FIELDS:
        info = VersionCreate.model_fields[name]
        words = labels.FIELDS[name]
        out.append(
            {
                "name": name,
                "label": words.text[:1].upper() + words.text[1:],
                "unit": words.unit,
                "kind": kind,
                "hint": labels.field_hint(name),
                "required": "required" if info.is_required() else "",
            }
        )
    return out


def _controllers() -> list[tuple[str, str, list[tuple[str, str, float | None]]]]:
    """Each controller with its name in words and its gains in their order, each in words
    with its default (what an empty gain field means). A list, not a mapping: ``tojson``
    would sort a mapping's keys."""
    return [
        (
            name,
            labels.CONTROLLERS[name].text if name in labels.CONTROLLERS else name,
            [(gain, labels.gain_label(gain), DEFAULT_GAINS[name].get(gain)) for gain in gains],
        )
        for name, gains in GAIN_NAMES.items()
    ]


def _field_words() -> dict[str, Any]:
    """Field and gain names in words, for the messages a validation report shows, and the
    fields' order (a list: ``tojson`` sorts a mapping's keys), for a version's details."""
    return {
        "order": list(recipe_fields.NAMES),
        "fields": {name: words.caption for name, words in labels.FIELDS.items()},
        "gains": {name: words.caption for name, words in labels.GAINS.items()},
        "controllers": {name: words.text for name, words in labels.CONTROLLERS.items()},
    }


def _scene(request: Request) -> bool:
    return getattr(request.app.state, "scene", None) is not None


def _may(ctx: PageContext, roles: tuple[str, ...]) -> bool:
    return ctx.user.role in roles


def _not_found(exc: NotFoundError) -> HTTPException:
    return HTTPException(404, str(exc))


# --- workpieces -------------------------------------------------------------------------------


@router.get("/workpieces", response_class=HTMLResponse)
def workpieces_page(request: Request, ctx: Anyone) -> Response:
    return render(request, "workpieces.html", ctx, may_write=_may(ctx, WORKPIECE_WRITERS))


@router.get("/workpieces/{workpiece_id}", response_class=HTMLResponse)
def workpiece_page(
    workpiece_id: PathId, request: Request, ctx: Anyone, session: SessionDep
) -> Response:
    try:
        wp = workpiece_svc.get_workpiece(session, ctx.user, workpiece_id)
    except NotFoundError as exc:
        raise _not_found(exc) from None
    return render(
        request,
        "workpiece.html",
        ctx,
        workpiece={"id": wp.id, "name": wp.name},
        may_write=_may(ctx, WORKPIECE_WRITERS),
        may_teach=_may(ctx, PATH_WRITERS),
        scene=_scene(request),
    )


# --- paths ------------------------------------------------------------------------------------


@router.get("/paths", response_class=HTMLResponse)
def paths_page(request: Request, ctx: Anyone) -> Response:
    return render(request, "paths.html", ctx, may_teach=_may(ctx, PATH_WRITERS))


def _path(session: SessionDep, ctx: PageContext, path_id: int) -> dict[str, Any]:
    try:
        path = path_svc.get_path(session, ctx.user, path_id)
    except NotFoundError as exc:
        raise _not_found(exc) from None
    return {"id": path.id, "name": path.name, "workpiece_id": path.workpiece_id}


@router.get("/paths/{path_id}", response_class=HTMLResponse)
def teach_page(path_id: PathId, request: Request, ctx: Teacher, session: SessionDep) -> Response:
    cell = request.app.state.cell
    jog_max = cell.cell.limits.jog_max_speed_m_per_s * MM_PER_M
    return render(
        request,
        "teach.html",
        ctx,
        path=_path(session, ctx, path_id),
        jog_max=f"{jog_max:g}",
        jog_default=f"{min(20.0, jog_max):g}",
        scene=_scene(request),
    )


@router.get("/paths/{path_id}/preview", response_class=HTMLResponse)
def preview_page(
    path_id: PathId,
    request: Request,
    ctx: Anyone,
    session: SessionDep,
    recipe_version: Annotated[int | None, Query(ge=1, le=MAX_ID)] = None,
) -> Response:
    path = _path(session, ctx, path_id)
    # A link may name the recipe version to preview with (the recipe page's "preview").
    version = None if recipe_version is None else session.get(RecipeVersion, recipe_version)
    return render(
        request,
        "preview.html",
        ctx,
        path=path,
        recipe_id=version.recipe_id if version is not None else "",
        recipe_version=version.id if version is not None else "",
        may_run=_may(ctx, JOB_WRITERS),
        may_teach=_may(ctx, PATH_WRITERS),
        scene=_scene(request),
        fit_tolerance_mm=f"{DEFAULT_FIT_TOLERANCE_MM:g}",
    )


# --- jobs -------------------------------------------------------------------------------------


@router.get("/jobs", response_class=HTMLResponse)
def jobs_page(request: Request, ctx: Anyone) -> Response:
    return render(request, "jobs.html", ctx, states=list(JOB_STATES))


@router.get("/jobs/{job_id}", response_class=HTMLResponse)
def job_page(job_id: PathId, request: Request, ctx: Anyone, session: SessionDep) -> Response:
    try:
        job = job_svc.get_job(session, ctx.user, job_id)
    except NotFoundError as exc:
        raise _not_found(exc) from None
    return render(
        request,
        "job.html",
        ctx,
        job={"id": job.id, "path_id": job.path_id},
        may_run=_may(ctx, JOB_WRITERS),
        scene=_scene(request),
    )


# --- recipes ----------------------------------------------------------------------------------


@router.get("/recipes", response_class=HTMLResponse)
def recipes_page(request: Request, ctx: Anyone) -> Response:
    return render(
        request,
        "recipes.html",
        ctx,
        may_write=_may(ctx, RECIPE_WRITERS),
        fields=version_fields(),
        controllers=_controllers(),
        field_words=_field_words(),
        templates=TEMPLATES,
    )


def _flat(version: RecipeVersion) -> dict[str, tuple[str, Any]]:
    """A version's fields as the comparison lists them, in the form's order with its labels,
    one row per controller gain: name → (label, value)."""
    out: dict[str, tuple[str, Any]] = {}
    for name, _kind in VERSION_FIELDS:
        value = getattr(version, name)
        if name == "controller_gains":
            for gain, g in (value or {}).items():
                out[f"controller_gains.{gain}"] = (f"gain: {labels.gain_label(gain)}", g)
        else:
            out[name] = (labels.FIELDS[name].caption, value)
    return out


def _compare(
    session: SessionDep, ctx: PageContext, recipe_id: int, a: int, b: int
) -> dict[str, Any]:
    try:
        va = recipe_svc.get_version(session, ctx.user, recipe_id, a)
        vb = recipe_svc.get_version(session, ctx.user, recipe_id, b)
    except NotFoundError as exc:
        raise _not_found(exc) from None
    fa, fb = _flat(va), _flat(vb)
    rows = []
    for name in list(fa) + [n for n in fb if n not in fa]:
        label, value_a = fa.get(name, (fb[name][0], None))
        value_b = fb.get(name, (label, None))[1]
        differs = value_a != value_b
        rows.append({"field": name, "label": label, "a": value_a, "b": value_b, "differs": differs})
    differences = sum(1 for r in rows if r["differs"])
    return {"a": va.version, "b": vb.version, "rows": rows, "differences": differences}


@router.get("/recipes/{recipe_id}", response_class=HTMLResponse)
def recipe_page(
    recipe_id: PathId,
    request: Request,
    ctx: Anyone,
    session: SessionDep,
    a: VersionNumber = None,
    b: VersionNumber = None,
) -> Response:
    try:
        recipe = recipe_svc.get_recipe(session, ctx.user, recipe_id)
    except NotFoundError as exc:
        raise _not_found(exc) from None
    compare = None if a is None or b is None else _compare(session, ctx, recipe_id, a, b)
    return render(
        request,
        "recipe.html",
        ctx,
        recipe={"id": recipe.id, "name": recipe.name, "description": recipe.description},
        compare=compare,
        may_write=_may(ctx, RECIPE_WRITERS),
        fields=version_fields(),
        controllers=_controllers(),
        field_words=_field_words(),
    )
