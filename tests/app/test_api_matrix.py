"""Every API route × every role: admitted roles get past the permission check, others get 403.

The routes come from the app itself (nested routers resolved), so a new route is covered the
moment it exists. Path parameters are filled with 1 and bodies left empty: an admitted role may
then see 404 or 422, never 401 or 403; a refused role sees 403 before its input is looked at.
A token of each role holds every scope its role may hold (:data:`app.scopes.ROLE_SCOPES`), so
an admitted role refused for a missing scope shows a mismatch between the routes' roles and
the scope table.
"""

from __future__ import annotations

import re

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine

from app.api.deps import api_routes, route_permissions
from app.db import session_scope
from app.main import create_app
from app.models import ROLES
from app.scopes import SCOPES, route_scope
from app.security import create_token, create_user
from tests.app.conftest import PASSWORD


def _routes() -> list[tuple[str, str, tuple[str, ...]]]:
    """``(method, path, roles)`` of every role-guarded API route."""
    app = create_app()
    out = []
    for key, marks in route_permissions(app).items():
        methods, path = key.split(" ", 1)
        roles = next((m for m in marks if isinstance(m, tuple)), None)
        if roles is None:
            assert marks == ["public"], key
            continue
        for method in methods.split(","):
            if method != "HEAD":
                out.append((method, path, roles))
    return sorted(out)


ROUTES = _routes()


def test_the_matrix_covers_the_resources() -> None:
    resources = {path.split("/")[3] for _m, path, _r in ROUTES if path.startswith("/api/v1/")}
    assert {"paths", "users", "workpieces", "recipes", "limits", "jobs"} <= resources
    assert len(ROUTES) >= 30


def test_every_route_needs_a_known_scope() -> None:
    app = create_app()
    for path, methods, _dep in api_routes(app):
        if not path.startswith("/api/v1/"):
            continue
        for method in methods:
            scope = route_scope(path, method)
            assert scope is None or scope in SCOPES, (method, path, scope)


@pytest.fixture
def tokens(db: Engine) -> dict[str, dict[str, str]]:
    out = {}
    with session_scope(db) as s:
        for role in ROLES:
            user = create_user(s, f"matrix-{role}", role, PASSWORD)
            _row, token = create_token(s, user, "matrix")
            out[role] = {"Authorization": f"Bearer {token}"}
    return out


@pytest.mark.parametrize(
    ("method", "path", "roles"), ROUTES, ids=[f"{m} {p}" for m, p, _ in ROUTES]
)
def test_role_matrix(
    client: TestClient,
    tokens: dict[str, dict[str, str]],
    method: str,
    path: str,
    roles: tuple[str, ...],
) -> None:
    url = re.sub(r"\{[^}]+\}", "1", path)
    is_api = path.startswith("/api/")
    for role in ROLES:
        r = client.request(method, url, headers=tokens[role])
        assert r.status_code < 500, (role, r.status_code, r.text)
        if role in roles:
            assert r.status_code not in (401, 403), (role, r.status_code, r.text)
        else:
            assert r.status_code == 403, (role, r.status_code, r.text)
            assert "role" in (r.json()["detail"] if is_api else r.text)
    r = client.request(method, url, follow_redirects=False)
    if is_api:
        assert r.status_code == 401, r.text
    else:
        # A page sends the browser to the login page and back.
        assert r.status_code == 303 and r.headers["location"].startswith("/login?next="), r.text
