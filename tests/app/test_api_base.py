"""The app's base: problem+json errors, health probes and the permission of every route."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from fastapi import APIRouter, FastAPI
from fastapi.testclient import TestClient

from app.api import users
from app.api.deps import api_routes, public, require_roles, route_permissions, unmarked_routes
from app.config.settings import Settings
from app.main import API_PREFIX, create_app
from tests.app.api_helpers import problem as _problem


def test_healthz(client: TestClient) -> None:
    r = client.get("/healthz")
    assert r.status_code == 200
    assert r.json() == {"status": "ok"}


def test_readyz_on_a_migrated_database(client: TestClient) -> None:
    r = client.get("/readyz")
    assert r.status_code == 200
    assert r.json()["status"] == "ready"


def test_readyz_is_503_on_an_unmigrated_database(settings: Settings) -> None:
    with TestClient(create_app(settings)) as c:
        body = _problem(c.get("/readyz"), 503)
        assert "revision base" in body["detail"]
        assert c.get("/healthz").status_code == 200


def test_unknown_path_is_a_404_problem(client: TestClient) -> None:
    body = _problem(client.get(f"{API_PREFIX}/nothing-here"), 404)
    assert body["title"] == "Not Found"
    assert body["type"] == "about:blank"


def test_wrong_method_is_a_405_problem(client: TestClient) -> None:
    _problem(client.delete("/healthz"), 405)


def test_validation_error_is_a_422_problem_with_field_paths(client: TestClient) -> None:
    body = _problem(client.post(f"{API_PREFIX}/auth/login", json={"username": ""}), 422)
    locs = {tuple(e["loc"]) for e in body["errors"]}
    assert locs == {("body", "username"), ("body", "password")}
    assert all(set(e) == {"loc", "msg", "type"} for e in body["errors"])
    assert "body.username" in body["detail"]


def test_malformed_json_is_a_422_problem(client: TestClient) -> None:
    r = client.post(
        f"{API_PREFIX}/auth/login",
        content=b"{not json",
        headers={"content-type": "application/json"},
    )
    _problem(r, 422)


def test_unauthenticated_is_a_401_problem(client: TestClient) -> None:
    r = client.get(f"{API_PREFIX}/auth/me")
    _problem(r, 401)
    assert r.headers["www-authenticate"] == "Bearer"


def test_wrong_role_is_a_403_problem(client: TestClient) -> None:
    from tests.app.conftest import PASSWORD

    client.post(f"{API_PREFIX}/auth/login", json={"username": "ada", "password": PASSWORD})
    body = _problem(client.get(f"{API_PREFIX}/users"), 403)
    assert "operator" in body["detail"]


def test_oversized_body_is_a_413_problem(db: Any, settings: Settings) -> None:
    small = settings.model_copy(update={"max_upload_bytes": 40})
    login = f"{API_PREFIX}/auth/login"
    with TestClient(create_app(small)) as c:
        _problem(c.post(login, json={"username": "ada", "password": "x" * 40}), 413)

        def chunks() -> Iterator[bytes]:  # no Content-Length: counted as it streams
            yield b'{"username": "ada", '
            yield b'"password": "' + b"x" * 40 + b'"}'

        r = c.post(login, content=chunks(), headers={"content-type": "application/json"})
        assert "content-length" not in r.request.headers
        _problem(r, 413)
        # Under the limit it is an ordinary request.
        assert c.post(login, json={"username": "ada", "password": "x"}).status_code == 401


def test_an_unhandled_error_is_a_500_problem(
    settings: Settings, db: Any, caplog: pytest.LogCaptureFixture
) -> None:
    app = create_app(settings)

    @app.get("/boom", dependencies=[public()])
    def boom() -> None:
        raise RuntimeError("kaboom")

    with TestClient(app, raise_server_exceptions=False) as c:
        body = _problem(c.get("/boom"), 500)
    assert "kaboom" not in body["detail"]
    assert any("unhandled error" in r.message for r in caplog.records)


# --- every route declares its permission ---------------------------------------------------------


def test_every_api_route_declares_its_permission(client: TestClient) -> None:
    """Walks the served routes: any route without public() or require_roles(...) fails."""
    app = client.app
    assert isinstance(app, FastAPI)
    paths = {path for path, _methods, _dependant in api_routes(app)}
    assert {"/healthz", "/readyz", f"{API_PREFIX}/auth/login", f"{API_PREFIX}/users"} <= paths
    missing = [route for route, marks in route_permissions(app).items() if not marks]
    assert missing == [], f"routes without public() or require_roles(...): {missing}"


def test_the_route_walk_finds_an_unmarked_route(settings: Settings) -> None:
    app = create_app(settings)
    router = APIRouter(prefix="/inner")

    @router.get("/naked")
    def naked() -> None:
        return None

    @router.get("/dressed", dependencies=[public()])
    def dressed() -> None:
        return None

    app.include_router(router, prefix="/outer")
    assert unmarked_routes(app) == ["GET /outer/inner/naked"]


def test_create_app_refuses_an_unmarked_route(settings: Settings) -> None:
    @users.router.get("/naked-for-this-test")
    def naked() -> None:
        return None

    try:
        with pytest.raises(RuntimeError, match="naked-for-this-test"):
            create_app(settings)
    finally:
        users.router.routes.pop()


def test_a_router_level_marker_counts(settings: Settings) -> None:
    app = create_app(settings)
    router = APIRouter(dependencies=[require_roles("engineer")])

    @router.get("/by-router")
    def by_router() -> None:
        return None

    app.include_router(router)
    assert route_permissions(app)["GET /by-router"] == [("engineer",)]


def test_health_and_login_are_public_and_users_is_admin(client: TestClient) -> None:
    app = client.app
    assert isinstance(app, FastAPI)
    perms = route_permissions(app)
    assert perms["GET /healthz"] == ["public"]
    assert perms["GET /readyz"] == ["public"]
    assert perms[f"POST {API_PREFIX}/auth/login"] == ["public"]
    assert perms[f"GET {API_PREFIX}/users"] == [("admin",)]
    assert perms[f"GET {API_PREFIX}/auth/me"] == [("operator", "engineer", "admin", "mes")]
