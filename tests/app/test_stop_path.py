"""A stop is never queued behind other work (issue 14 §1).

``POST /cell/stop``, ``/jobs/{id}/stop`` and ``/jobs/{id}/abort`` reach the worker (its stop
word: the fake supervisor records what is posted) while every request slot is taken and the
SQLite write lock is held by someone else; they answer without a database statement on the
request's way; the audit row follows once the database is free; and the rules (roles, token
scopes, the CSRF header of a browser session) are as strict as on every other route.
"""

from __future__ import annotations

import asyncio
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import httpx2
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine, event, select

from app.api.concurrency import MAX_IN_FLIGHT
from app.config.settings import Settings
from app.db import BUSY_TIMEOUT_MS, session_scope
from app.main import API_PREFIX, create_app
from app.models import AuditLog, Job
from app.security import create_token, user_by_name
from app.worker.commands import JobFinished, StartJob
from tests.app.api_helpers import bearer, problem
from tests.app.test_cell_jobs import _ready_job
from tests.fakes.worker import FakeSupervisor

CELL = f"{API_PREFIX}/cell"
JOBS = f"{API_PREFIX}/jobs"


class HoldingSupervisor(FakeSupervisor):
    """The idle fake, except that a started job keeps running until it is stopped."""

    def send(self, command: Any) -> None:
        if isinstance(command, StartJob):
            if not self._alive:
                super().send(command)
            self.sent.append(command)
            return
        super().send(command)


class WritesHeld:
    """Another process's writer holds the database: on SQLite its write lock (the first
    write request waits in BEGIN IMMEDIATE holding the app's writer turn, the others queue on
    the app's writer lock); on PostgreSQL an EXCLUSIVE lock on the audit table every change
    writes to (reads go on)."""

    def __init__(self, settings: Settings) -> None:
        url = settings.database_url
        self._sqlite: sqlite3.Connection | None = None
        self._pg: Any = None
        if url.startswith("sqlite:///"):
            self._sqlite = sqlite3.connect(url.removeprefix("sqlite:///"), isolation_level=None)
            self._sqlite.execute("BEGIN IMMEDIATE")
        else:
            from sqlalchemy import text
            from sqlalchemy.pool import NullPool

            from app.db import make_engine

            self._engine = make_engine(url, poolclass=NullPool)
            self._pg = self._engine.connect()
            self._pg.execute(text("LOCK TABLE audit_log IN EXCLUSIVE MODE"))
        self.held = True

    def release(self) -> None:
        if not self.held:
            return
        self.held = False
        if self._sqlite is not None:
            self._sqlite.execute("ROLLBACK")
            self._sqlite.close()
        else:
            self._pg.rollback()
            self._pg.close()
            self._engine.dispose()


def _audit(db: Engine, action: str) -> list[AuditLog]:
    with session_scope(db) as s:
        return list(s.scalars(select(AuditLog).where(AuditLog.action == action)).all())


def _wait(condition: Callable[[], Any], timeout_s: float, what: str) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def test_a_stop_answers_and_reaches_the_worker_while_writes_hold_every_slot(
    settings: Settings, db: Engine
) -> None:
    headers = bearer(db, "ada")
    app = create_app(settings, supervisor_factory=FakeSupervisor)
    runtime = app.state.cell
    runtime.start()
    fake = runtime.supervisor
    # The writes below wait for the holder, each in a request slot, and more requests than
    # there are slots wait outside.
    held = WritesHeld(settings)

    async def run() -> tuple[int, float, list[Any], int, list[int]]:
        transport = httpx2.ASGITransport(app=app)
        async with httpx2.AsyncClient(
            transport=transport, base_url="http://test", headers=headers, timeout=60
        ) as c:
            writes = [
                asyncio.create_task(c.post(f"{API_PREFIX}/paths", json={"name": f"p{i}"}))
                for i in range(MAX_IN_FLIGHT + 4)
            ]
            await asyncio.sleep(0.5)
            assert not any(t.done() for t in writes)
            t0 = time.monotonic()
            # Today's code queued this behind the writes (and they behind the blocker): wait
            # no longer than the blocker would let the first write wait.
            r = await asyncio.wait_for(c.post(f"{CELL}/stop"), timeout=4.0)
            answered_s = time.monotonic() - t0
            posted = list(fake.stops)
            rows_while_locked = len(_audit(db, "cell.stop"))
            assert not any(t.done() for t in writes)  # the writes were still waiting
            held.release()
            statuses = [(await t).status_code for t in writes]
            return r.status_code, answered_s, posted, rows_while_locked, statuses

    try:
        status, answered_s, posted, rows_while_locked, statuses = asyncio.run(run())
        assert status == 200
        assert answered_s < 1.0, answered_s
        # It reached the worker's stop word before the answer, as a stop of whatever moves.
        assert len(posted) == 1
        seq, kind, job_id, reason, arrival_ns = posted[0]
        assert (kind, job_id, reason) == ("stop", 0, "stopped by ada")
        assert 0 < time.monotonic_ns() - arrival_ns < 60e9
        # The audit row follows once the database is free, with the worker's answer.
        assert rows_while_locked == 0
        (row,) = _wait(lambda: _audit(db, "cell.stop"), 15.0, "the cell.stop audit row")
        assert row.after is not None
        assert row.after["stop_seq"] == seq and row.after["worker"]["applied"] is True
        assert row.actor_id is not None
        assert statuses == [201] * (MAX_IN_FLIGHT + 4)
    finally:
        held.release()
        runtime.close()
        app.state.engine.dispose()


@pytest.fixture
def holding(settings: Settings, db: Engine) -> Iterator[TestClient]:
    with TestClient(create_app(settings, supervisor_factory=HoldingSupervisor)) as c:
        yield c


class Statements:
    """The threads that ran a database statement, in this process, while recording."""

    def __init__(self) -> None:
        self.threads: list[str] = []
        self.on = False

    def __call__(self, *_: Any) -> None:
        if self.on:
            self.threads.append(threading.current_thread().name)


def test_job_stop_and_abort_answer_from_the_runtime_without_a_query(
    holding: TestClient, db: Engine, h: dict[str, dict[str, str]]
) -> None:
    op = h["operator"]
    job_id = _ready_job(holding, db, op)
    assert holding.post(f"{JOBS}/{job_id}/start", headers=op).status_code == 200
    runtime = holding.app.state.cell  # type: ignore[attr-defined]
    fake = runtime.supervisor
    assert holding.get(f"{JOBS}/{job_id}", headers=op).json()["state"] == "running"
    seen = Statements()
    event.listen(Engine, "before_cursor_execute", seen)
    try:
        for action in ("stop", "abort"):
            seen.on = True
            r = holding.post(f"{JOBS}/{job_id}/{action}", headers=op)
            seen.on = False
            assert r.status_code == 202, r.text
            body = r.json()
            assert (body["id"], body["state"], body["requested"]) == (job_id, "running", action)
            assert fake.stops[-1][:3] == (body["stop_seq"], action, job_id)
        # Nothing on the request's way queried the database: only the audit thread did.
        assert set(seen.threads) <= {"stop-audit"}, seen.threads
        # The error answers are read on the stop path's own threads.
        other = _ready_job(holding, db, op)
        seen.threads.clear()
        seen.on = True
        assert "no job" in problem(holding.post(f"{JOBS}/999999/stop", headers=op), 404)["detail"]
        detail = problem(holding.post(f"{JOBS}/{other}/abort", headers=op), 409)["detail"]
        assert "only a running job can stop" in detail
        seen.on = False
        assert set(seen.threads) <= {"stop-audit", "stop-read_0", "stop-read_1"}, seen.threads
        assert "stop-read_0" in seen.threads
    finally:
        event.remove(Engine, "before_cursor_execute", seen)
    assert len(fake.stops) == 2  # the refused ones posted nothing
    for action in ("stop", "abort"):
        (row,) = _wait(lambda a=action: _audit(db, f"job.{a}"), 15.0, f"job.{action} row")
        assert row.object_id == str(job_id) and row.after is not None
        assert row.after["requested"] == action and row.after["worker"]["applied"] is True


def test_the_stop_routes_keep_the_roles_scopes_and_csrf(
    client: TestClient, db: Engine, h: dict[str, dict[str, str]]
) -> None:
    from tests.app.conftest import PASSWORD

    problem(client.post(f"{CELL}/stop"), 401)
    problem(client.post(f"{CELL}/stop", headers={"Authorization": "Bearer nope"}), 401)
    r = client.post(f"{API_PREFIX}/auth/login", json={"username": "ada", "password": PASSWORD})
    assert r.status_code == 200, r.text
    csrf = r.json()["csrf_token"]
    # A browser session must send its CSRF token, on a stop as on any change.
    assert "X-CSRF-Token" in problem(client.post(f"{CELL}/stop"), 403)["detail"]
    assert client.post(f"{CELL}/stop", headers={"X-CSRF-Token": csrf}).status_code == 200
    problem(client.post(f"{JOBS}/1/stop", headers={"X-CSRF-Token": "wrong"}), 403)
    client.cookies.clear()

    def token(scopes: tuple[str, ...]) -> dict[str, str]:
        with session_scope(db) as s:
            user = user_by_name(s, "ada")
            assert user is not None
            _row, secret = create_token(s, user, f"t{len(scopes)}", scopes=scopes)
        return {"Authorization": f"Bearer {secret}"}

    reader = token(("jobs:read",))
    assert "cell:read" in problem(client.post(f"{CELL}/stop", headers=reader), 403)["detail"]
    watcher = token(("cell:read",))
    assert client.post(f"{CELL}/stop", headers=watcher).status_code == 200
    assert "jobs:write" in problem(client.post(f"{JOBS}/1/stop", headers=watcher), 403)["detail"]
    # An engineer may press the cell's stop but not stop a job (jobs are the operators').
    assert client.post(f"{CELL}/stop", headers=h["engineer"]).status_code == 200
    problem(client.post(f"{JOBS}/1/abort", headers=h["engineer"]), 403)


class EndingSupervisor(HoldingSupervisor):
    """The holding fake whose stops end the running job, as the worker's JobFinished would."""

    def post_stop(self, kind: str, job_id: int, reason: str, arrival_ns: int) -> Any:
        answer = super().post_stop(kind, job_id, reason, arrival_ns)
        started = [c for c in self.sent if isinstance(c, StartJob)]
        if started:
            why = "aborted" if kind == "abort" else reason
            self._events.put(JobFinished(started[-1].job_id, "stopped", why, time.monotonic()))
        return answer


def test_a_stopped_jobs_end_is_stored_after_a_lock_longer_than_the_busy_timeout(
    settings: Settings, db: Engine, h: dict[str, dict[str, str]]
) -> None:
    op = h["operator"]
    with TestClient(create_app(settings, supervisor_factory=EndingSupervisor)) as c:
        job_id = _ready_job(c, db, op)
        assert c.post(f"{JOBS}/{job_id}/start", headers=op).status_code == 200
        held = WritesHeld(settings)
        try:
            t0 = time.monotonic()
            r = c.post(f"{JOBS}/{job_id}/abort", headers=op)
            assert r.status_code == 202, r.text
            assert time.monotonic() - t0 < 1.0
            # Longer than SQLite's busy timeout (5 s): a write on the event pump gave up here
            # and the job stayed "running" for good.
            time.sleep(BUSY_TIMEOUT_MS / 1000 + 1.0)
            with session_scope(db) as s:
                job = s.get(Job, job_id)
                assert job is not None and job.state == "running"
        finally:
            held.release()

        def stored() -> bool:
            with session_scope(db) as s:
                job = s.get(Job, job_id)
                return job is not None and job.state == "stopped" and job.reason == "aborted"

        _wait(stored, 15.0, "the job's end")
        assert _wait(lambda: _audit(db, "job.abort"), 15.0, "the job.abort row")
        assert _wait(lambda: _audit(db, "job.stopped"), 15.0, "the job.stopped row")
