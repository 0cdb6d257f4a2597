"""The stop gate (app/api/stop_gate.py): a stop that may stop is written before routing.

A stop whose credential is cached is written to the stop word by the gate, and its route
then answers and records that same write (one word, not two). A stop the gate cannot decide
(credential not cached) or would refuse (wrong CSRF, missing scope, a job not on the cell)
is left to the route, which answers as always and writes at most once.
"""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine

import app.api.cell as cell_api
import app.api.jobs as jobs_api
from app.api.credential_cache import invalidate_all
from app.api.stop_gate import POSTED_KEY
from app.db import session_scope
from app.main import API_PREFIX
from app.security import create_token, user_by_name
from app.services.cell import PostedStop
from tests.app.api_helpers import problem
from tests.app.test_cell_jobs import _ready_job
from tests.app.test_stop_path import holding  # noqa: F401  (the fixture)

CELL = f"{API_PREFIX}/cell"
JOBS = f"{API_PREFIX}/jobs"


class Seen:
    """What the routes found in the request's scope: the gate's write, or None."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.posted: list[PostedStop | None] = []
        for module in (cell_api, jobs_api):
            monkeypatch.setattr(module, "posted_stop", self._record)

    def _record(self, request: Any) -> PostedStop | None:
        found = request.scope.get(POSTED_KEY)
        self.posted.append(found)
        return found


def test_a_cached_stop_is_written_by_the_gate_once_and_recorded_by_its_route(
    holding: TestClient,  # noqa: F811
    db: Engine,
    h: dict[str, dict[str, str]],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    op = h["operator"]
    job_id = _ready_job(holding, db, op)
    assert holding.post(f"{JOBS}/{job_id}/start", headers=op).status_code == 200
    fake = holding.app.state.cell.supervisor  # type: ignore[attr-defined]
    seen = Seen(monkeypatch)
    invalidate_all()
    # Not cached: the route reads the credential and writes the word itself.
    r = holding.post(f"{CELL}/stop", headers=op)
    assert r.status_code == 200, r.text
    assert seen.posted == [None] and len(fake.stops) == 1
    # Cached now (that request put it): the gate writes, the route reuses that write.
    for action in ("stop", "abort"):
        r = holding.post(f"{JOBS}/{job_id}/{action}", headers=op)
        assert r.status_code == 202, r.text
        gated = seen.posted[-1]
        assert gated is not None
        assert (gated.kind, gated.job_id) == (action, job_id)
        assert fake.stops[-1][:3] == (gated.seq, action, job_id)
        assert r.json()["stop_seq"] == gated.seq
    r = holding.post(f"{CELL}/stop", headers=op)
    assert r.status_code == 200 and seen.posted[-1] is not None
    r = holding.post(f"{CELL}/abort", headers=op)  # the header's HALT
    gated = seen.posted[-1]
    assert r.status_code == 200 and gated is not None
    assert (gated.kind, gated.job_id) == ("abort", 0)
    assert fake.stops[-1][:3] == (gated.seq, "abort", 0)
    assert len(fake.stops) == 5  # one word per stop


def test_the_gate_writes_nothing_the_route_would_refuse(
    client: TestClient, db: Engine, h: dict[str, dict[str, str]], monkeypatch: pytest.MonkeyPatch
) -> None:
    from tests.app.conftest import PASSWORD

    fake = client.app.state.cell.supervisor  # type: ignore[attr-defined]
    seen = Seen(monkeypatch)
    # The token first: once stops are audited, their thread holds SQLite's writer a moment.
    with session_scope(db) as s:
        user = user_by_name(s, "ada")
        assert user is not None
        _row, secret = create_token(s, user, "watch", scopes=("cell:read",))
    watcher = {"Authorization": f"Bearer {secret}"}
    r = client.post(f"{API_PREFIX}/auth/login", json={"username": "ada", "password": PASSWORD})
    csrf = r.json()["csrf_token"]
    assert client.post(f"{CELL}/stop", headers={"X-CSRF-Token": csrf}).status_code == 200
    before = len(fake.stops)
    # The session is cached now; a wrong CSRF token is refused by the route, unwritten.
    problem(client.post(f"{CELL}/stop", headers={"X-CSRF-Token": "wrong"}), 403)
    client.cookies.clear()
    assert client.post(f"{CELL}/stop", headers=watcher).status_code == 200  # cached now
    n = len(fake.stops)
    assert n == before + 1
    # Cached, but the token lacks jobs:write; an engineer may not stop jobs; no such job here.
    assert "jobs:write" in problem(client.post(f"{JOBS}/1/stop", headers=watcher), 403)["detail"]
    client.post(f"{CELL}/stop", headers=h["engineer"])
    problem(client.post(f"{JOBS}/1/abort", headers=h["engineer"]), 403)
    problem(client.post(f"{JOBS}/999999/stop", headers=h["operator"]), 404)
    problem(client.post(f"{JOBS}/999999/stop", headers=h["operator"]), 404)
    assert len(fake.stops) == n + 1  # only the engineer's cell stop
    assert seen.posted[-1] is None or seen.posted[-1].job_id == 0


def test_an_open_live_feed_keeps_its_sessions_stop_on_the_gate(
    client: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An operator's page that sends nothing but holds the live feed: its STOP, long after the
    cache's TTL, still finds the session cached and is written by the gate. Without the feed
    the entry has expired and the route reads it first."""
    import time

    import app.api.credential_cache as credential_cache
    from tests.app.conftest import PASSWORD

    # Entries live 3 s; the feed reads every 0.2 s (a turn of its loop is at most ~1.2 s),
    # so it keeps the entry fresh with room for a loaded machine.
    monkeypatch.setattr(credential_cache, "TTL_S", 3.0)
    monkeypatch.setattr(cell_api, "WARM_S", 0.2)
    seen = Seen(monkeypatch)
    r = client.post(f"{API_PREFIX}/auth/login", json={"username": "ada", "password": PASSWORD})
    csrf = {"X-CSRF-Token": r.json()["csrf_token"]}
    assert client.post(f"{CELL}/stop", headers=csrf).status_code == 200
    time.sleep(3.5)  # past the TTL, nothing sent
    assert client.post(f"{CELL}/stop", headers=csrf).status_code == 200
    assert seen.posted[-1] is None  # expired: the route read it
    with client.websocket_connect(f"{CELL}/live") as ws:
        assert ws.receive_json()["type"] == "hello"
        time.sleep(7.0)  # past twice the TTL; only the feed reads
        assert client.post(f"{CELL}/stop", headers=csrf).status_code == 200
        assert seen.posted[-1] is not None  # the gate wrote it
