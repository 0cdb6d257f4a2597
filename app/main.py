"""The FastAPI application: :func:`create_app` builds it on one :class:`Settings`.

Health probes sit at the root (``/healthz``, ``/readyz``); resources under ``/api/v1``, one
router per resource in ``app/api/``. Every error is ``application/problem+json``.
"""

from __future__ import annotations

import gc
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Any

from fastapi import APIRouter, FastAPI
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.middleware.sessions import SessionMiddleware

from app import schema
from app.api import (
    audit,
    auth,
    cell,
    cell_limits,
    health,
    jobs,
    paths,
    planning,
    problems,
    recipes,
    reports,
    service_errors,
    sim_faults,
    users,
    workpieces,
)
from app.api.body_cache import BodyCache
from app.api.body_limit import BodyLimitMiddleware
from app.api.concurrency import MAX_IN_FLIGHT, ArrivalMiddleware, ConcurrencyLimitMiddleware
from app.api.credential_cache import CredentialCache
from app.api.deps import unmarked_routes
from app.api.stop_gate import StopGateMiddleware
from app.config.settings import Settings, get_settings
from app.db import make_engine
from app.services.cell import CellRuntime
from app.worker.process import WorkerSpec

API_PREFIX = "/api/v1"
SESSION_COOKIE = "polishcell_session"
SESSION_MAX_AGE_S = 12 * 3600  # one shift


def build_cell_runtime(
    settings: Settings, engine: Any, supervisor_factory: Callable[..., Any] | None = None
) -> CellRuntime:
    """The served cell from ``settings.cell_config`` (read now: a bad file stops start-up).

    ``supervisor_factory`` replaces the worker process (tests pass an in-process fake); with
    it the cell counts as having a worker whatever ``settings.worker`` says.
    """
    from app.config.cell import load_cell_config, resolve_cell_config

    path = resolve_cell_config(settings.cell_config or None)
    spec = load_cell_config(path)
    worker_spec = WorkerSpec(
        cell_config=str(path),
        database_url=settings.database_url,
        realtime_priority=settings.realtime_priority,
    )
    if supervisor_factory is None:
        return CellRuntime(engine, spec, worker_spec, settings.data_dir, run_worker=settings.worker)
    return CellRuntime(
        engine, spec, worker_spec, settings.data_dir, supervisor_factory=supervisor_factory
    )


def create_app(
    settings: Settings | None = None, *, supervisor_factory: Callable[..., Any] | None = None
) -> FastAPI:
    settings = settings or get_settings()
    engine = make_engine(settings.database_url)
    runtime = build_cell_runtime(settings, engine, supervisor_factory)

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        # Before the worker exists: a job left running by a previous service is interrupted.
        runtime.start()
        _freeze_once()
        try:
            yield
        finally:
            runtime.close()
            engine.dispose()

    app = FastAPI(title="polishcell", version="0.1.0", lifespan=lifespan)
    app.state.settings = settings
    app.state.engine = engine
    app.state.cell = runtime
    app.state.bodies = BodyCache()
    app.state.credentials = CredentialCache()
    # The 3D scene (viser on loopback), served through the app behind the session.
    from web.scene import install_scene

    install_scene(app, settings)
    app.state.migration_head = schema.migration_head()
    problems.install(app)
    service_errors.install(app)

    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.max_upload_bytes)
    app.add_middleware(
        ConcurrencyLimitMiddleware,
        max_in_flight=MAX_IN_FLIGHT,
        serialize_writes=engine.dialect.name == "sqlite",
    )
    # Inside the session (a cookie's session is decoded), outside all that routes or queues.
    app.add_middleware(StopGateMiddleware)
    # Signed (itsdangerous), HttpOnly, SameSite=Lax; Secure in production.
    app.add_middleware(
        SessionMiddleware,
        secret_key=settings.secret_key.get_secret_value(),
        session_cookie=SESSION_COOKIE,
        max_age=SESSION_MAX_AGE_S,
        same_site="lax",
        https_only=settings.environment == "production",
    )
    # Outermost: a stop's delay counts from here (app/api/concurrency.py).
    app.add_middleware(ArrivalMiddleware)

    app.include_router(health.router)
    api = APIRouter(prefix=API_PREFIX, responses=problems.PROBLEM_RESPONSES)
    api.include_router(auth.router)
    api.include_router(users.router)
    api.include_router(audit.router)
    api.include_router(paths.router)
    api.include_router(planning.router)
    api.include_router(workpieces.router)
    api.include_router(recipes.router)
    api.include_router(cell_limits.router)
    api.include_router(jobs.router)
    api.include_router(cell.router)
    api.include_router(sim_faults.router)
    api.include_router(reports.router)
    app.include_router(api)

    # The browser application (web/): its pages, and their static files from this machine.
    from web import admin_pages, cell_page, operator_pages, pages, report_pages

    app.include_router(pages.router)
    app.include_router(operator_pages.router)
    app.include_router(report_pages.router)
    app.include_router(cell_page.router)
    app.include_router(admin_pages.router)
    app.mount("/static", StaticFiles(directory=pages.STATIC_DIR), name="static")
    app.add_exception_handler(pages.LoginRequiredError, pages.login_redirect)
    app.add_exception_handler(StarletteHTTPException, pages.page_error)

    default_openapi = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            app.openapi_schema = problems.add_problem_schemas(default_openapi())
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]

    _check_markers(app)
    return app


_frozen = False


def _freeze_once() -> None:
    """Move everything alive now out of the collector's sight, once per process.

    What is imported and built at start-up lives as long as the process: frozen, it no longer
    makes each full collection a 100+ ms pause. Once only, because the freeze takes the app
    being started too: a process that builds many apps (the test suite) would otherwise leak
    each of them (~3 MB), their cycles out of the collector's reach for good.
    """
    global _frozen
    if not _frozen:
        gc.collect()
        gc.freeze()
        _frozen = True


#: Route fingerprints already checked: every app this process builds has the same routes
#: unless a router changed, and the walk costs ~0.1 s an app (the test suite builds thousands).
_MARKED: set[tuple[tuple[str, str, str], ...]] = set()


def _fingerprint(routes: Any, prefix: str = "") -> list[tuple[str, str, str]]:
    out: list[tuple[str, str, str]] = []
    for route in routes:
        inner = getattr(route, "router", None) or getattr(route, "original_router", None)
        sub = getattr(inner, "routes", None) if inner is not None else None
        if sub is not None:
            out += _fingerprint(sub, prefix + str(getattr(route, "prefix", "")))
        else:
            endpoint = getattr(route, "endpoint", None)
            name = f"{getattr(endpoint, '__module__', '')}.{getattr(endpoint, '__qualname__', '')}"
            methods = ",".join(sorted(getattr(route, "methods", None) or ()))
            out.append((prefix + str(getattr(route, "path", "")), methods, name))
    return out


def _check_markers(app: FastAPI) -> None:
    """Refuse to build an app with a route that declares no permission (see app.api.deps)."""
    key = tuple(_fingerprint(app.routes))
    if key in _MARKED:
        return
    missing = unmarked_routes(app)
    if missing:
        raise RuntimeError(f"routes without a permission marker: {', '.join(missing)}")
    _MARKED.add(key)
