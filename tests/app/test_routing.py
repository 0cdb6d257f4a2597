"""The request's session is finished in the endpoint's own threadpool step (app.api.deps).

FastAPI would run the session's set-up, the user, the endpoint and the session's tear-down as
four threadpool steps; a step costs a thread switch and a GIL hand-off each way. These tests
count the steps a request takes and check that what it wrote is committed. A credential seen
a moment before costs no step (app.api.credential_cache).
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import anyio.to_thread
import fastapi.routing
import pytest
from fastapi import FastAPI
from fastapi.dependencies.models import Dependant
from fastapi.routing import APIRoute
from fastapi.testclient import TestClient
from sqlalchemy import Engine, event, func, select

from app.api.deps import get_session
from app.api.routing import Route
from app.db import session_scope
from app.main import API_PREFIX, create_app
from app.models import Waypoint
from tests.app.api_helpers import problem

PATHS = f"{API_PREFIX}/paths"
WP = {"x": 1.0, "y": 2.0, "z": 3.0, "rx": 0.0, "ry": 0.0, "rz": 0.1}


def _routes(app: FastAPI) -> Iterator[APIRoute]:
    for ctx in fastapi.routing.iter_route_contexts(app.routes):
        route = getattr(ctx, "original_route", ctx)
        if isinstance(route, APIRoute):
            yield route


def _uses_session(dependant: Dependant) -> bool:
    return any(d.call is get_session or _uses_session(d) for d in dependant.dependencies)


def test_every_route_with_a_session_is_a_finishing_route(settings: Any) -> None:
    app = create_app(settings)
    with_session = [r for r in _routes(app) if _uses_session(r.dependant)]
    assert len(with_session) > 50  # the walk found the API and the pages
    slow = [f"{sorted(r.methods)} {r.path}" for r in with_session if not isinstance(r, Route)]
    assert slow == []


@pytest.fixture
def steps(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """The names of the functions run in the threadpool, in order (a route's endpoint step
    is called "endpoint")."""
    seen: list[str] = []
    real = anyio.to_thread.run_sync

    async def counting(func: Any, *args: Any, **kwargs: Any) -> Any:
        target = getattr(func, "func", func)  # starlette wraps it in a partial
        name = getattr(target, "__qualname__", repr(target))
        seen.append("endpoint" if name.startswith("finishing.") else name)
        return await real(func, *args, **kwargs)

    monkeypatch.setattr(anyio.to_thread, "run_sync", counting)
    return seen


def test_a_new_credential_takes_a_step_of_its_own_then_none(
    client: TestClient, h: dict[str, dict[str, str]], steps: list[str]
) -> None:
    r = client.get(PATHS, headers=h["engineer"])
    assert r.status_code == 200
    r = client.get(PATHS, headers=h["engineer"])
    assert r.status_code == 200
    # the token's read, the endpoint; then the cached credential and the endpoint alone
    assert steps == ["read_credential", "endpoint", "endpoint"]


def test_a_read_takes_one_step(
    client: TestClient, h: dict[str, dict[str, str]], steps: list[str]
) -> None:
    r = client.post(PATHS, json={"name": "p", "waypoints": [WP] * 3}, headers=h["operator"])
    assert r.status_code == 201, r.text
    steps.clear()
    r = client.get(f"{PATHS}/{r.json()['id']}", headers=h["operator"])
    assert r.status_code == 200 and len(r.json()["waypoints"]) == 3
    # the endpoint with the session's commit; no user step (cached), no tear-down step
    assert steps == ["endpoint"]


def test_a_write_takes_one_step_and_is_committed(
    client: TestClient, h: dict[str, dict[str, str]], db: Engine, steps: list[str]
) -> None:
    r = client.post(PATHS, json={"name": "p"}, headers=h["operator"])
    path_id = r.json()["id"]
    steps.clear()
    r = client.post(f"{PATHS}/{path_id}/waypoints", json=WP, headers=h["operator"])
    assert r.status_code == 201, r.text
    assert steps == ["endpoint"]
    with session_scope(db) as s:
        n = s.scalar(select(func.count()).where(Waypoint.path_id == path_id))
    assert n == 1


def test_a_failed_request_rolls_back_in_a_step_of_its_own(
    client: TestClient, h: dict[str, dict[str, str]], db: Engine, steps: list[str]
) -> None:
    r = client.post(PATHS, json={"name": "p"}, headers=h["operator"])
    path_id, version = r.json()["id"], r.json()["version"]
    steps.clear()
    # a stale version: the service refuses after it has read the path
    r = client.patch(
        f"{PATHS}/{path_id}",
        json={"name": "renamed"},
        headers={**h["operator"], "If-Match": f'"{version + 7}"'},
    )
    problem(r, 409)
    assert steps == ["endpoint", "RequestDb.finish"]
    r = client.get(f"{PATHS}/{path_id}", headers=h["operator"])
    assert r.json()["name"] == "p"


def test_changing_one_waypoint_reads_its_path_once(
    client: TestClient, h: dict[str, dict[str, str]], db: Engine
) -> None:
    """The ETag's version comes from the path the service already read, not a second SELECT
    (the identity map holds a clean path only weakly)."""
    app_engine: Engine = client.app.state.engine  # type: ignore[attr-defined]
    r = client.post(PATHS, json={"name": "p", "waypoints": [WP]}, headers=h["operator"])
    url = f"{PATHS}/{r.json()['id']}/waypoints"
    statements: list[str] = []

    def seen(_conn: Any, _cursor: Any, statement: str, *_args: Any) -> None:
        statements.append(" ".join(statement.split()))

    event.listen(app_engine, "before_cursor_execute", seen)
    try:
        appended = client.post(url, json=WP, headers=h["operator"])
        changed = client.put(f"{url}/0", json=WP, headers=h["operator"])
    finally:
        event.remove(app_engine, "before_cursor_execute", seen)
    assert appended.status_code == 201 and changed.status_code == 200
    assert changed.headers["etag"] == f'"{int(appended.headers["etag"].strip(chr(34))) + 1}"'
    path_reads = [s for s in statements if s.startswith("SELECT paths.id")]
    assert len(path_reads) == 2, path_reads  # one for each request
