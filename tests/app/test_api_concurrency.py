"""Many requests at once: no stall, no 500, every write counted, and last-use times throttled.

More requests than the connection pool holds used to stall the server: each request keeps its
connection between its threadpool steps, so the threads could all end up waiting for
connections held by requests waiting for threads (app/api/concurrency.py).
"""

from __future__ import annotations

import asyncio
from typing import Any

import httpx2
from fastapi.testclient import TestClient
from sqlalchemy import Engine, select

from app.api.concurrency import MAX_IN_FLIGHT
from app.config.settings import Settings
from app.db import POOL_OVERFLOW, POOL_SIZE, session_scope
from app.main import API_PREFIX, create_app
from app.models import ApiToken
from tests.app.api_helpers import bearer

CONCURRENT = 3 * (POOL_SIZE + POOL_OVERFLOW)


def _wp(i: int) -> dict[str, Any]:
    return {"x": float(i), "y": 0.0, "z": 0.0, "rx": 0.0, "ry": 3.14, "rz": 0.0}


def test_the_in_flight_cap_is_below_the_pool() -> None:
    assert MAX_IN_FLIGHT < POOL_SIZE


def test_more_requests_than_connections_all_succeed(settings: Settings, db: Engine) -> None:
    headers = bearer(db, "ada")
    app = create_app(settings)

    async def run() -> tuple[list[int], list[int], int]:
        transport = httpx2.ASGITransport(app=app)
        async with httpx2.AsyncClient(
            transport=transport, base_url="http://test", headers=headers, timeout=60
        ) as c:
            r = await c.post(f"{API_PREFIX}/paths", json={"name": "p", "waypoints": [_wp(0)]})
            assert r.status_code == 201, r.text
            url = f"{API_PREFIX}/paths/{r.json()['id']}"
            writes = [c.post(f"{url}/waypoints", json=_wp(i + 1)) for i in range(CONCURRENT)]
            reads = [c.get(url) for _ in range(CONCURRENT)]
            answers = await asyncio.gather(*writes, *reads)
            final = await c.get(url)
            statuses = [a.status_code for a in answers]
            return statuses[:CONCURRENT], statuses[CONCURRENT:], len(final.json()["waypoints"])

    try:
        writes, reads, n = asyncio.run(run())
    finally:
        app.state.engine.dispose()
    assert writes == [201] * CONCURRENT
    assert reads == [200] * CONCURRENT
    assert n == CONCURRENT + 1


def test_last_use_is_written_once_per_interval(client: TestClient, db: Engine) -> None:
    headers = bearer(db, "ada")
    assert client.get(f"{API_PREFIX}/auth/me", headers=headers).status_code == 200
    with session_scope(db) as s:
        first = s.scalars(select(ApiToken.last_used_at)).one()
    assert first is not None
    assert client.get(f"{API_PREFIX}/auth/me", headers=headers).status_code == 200
    with session_scope(db) as s:
        assert s.scalars(select(ApiToken.last_used_at)).one() == first
