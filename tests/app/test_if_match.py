"""Replacing a path's waypoints (JSON or CSV) and editing a recipe version need ``If-Match``:
without it 428, with a stale one 412, and nothing changes. Two clients that read the same
ETag and both write: the first wins, the second is refused instead of silently undoing it."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest
from fastapi.testclient import TestClient
from httpx2 import Response
from sqlalchemy import Engine, func, select

from app.db import session_scope
from app.main import API_PREFIX
from app.models import AuditLog, RecipeVersion, Waypoint
from tests.app.api_helpers import problem
from tests.app.test_api_recipes import VERSION

PATHS = f"{API_PREFIX}/paths"
RECIPES = f"{API_PREFIX}/recipes"
Headers = dict[str, dict[str, str]]
CSV = {"content-type": "text/csv"}


def _wp(x: float) -> dict[str, float]:
    return {"x": x, "y": 0.0, "z": 0.0, "rx": 0.0, "ry": 0.0, "rz": 0.0}


def _csv(x: float) -> bytes:
    return f"x,y,z,rx,ry,rz\n{x},0,0,0,0,0\n{x + 1},0,0,0,0,0\n".encode()


def _audit_rows(db: Engine) -> int:
    with session_scope(db) as s:
        return int(s.scalar(select(func.count()).select_from(AuditLog)) or 0)


def _xs(db: Engine, path_id: int) -> list[float]:
    with session_scope(db) as s:
        return list(
            s.scalars(
                select(Waypoint.x).where(Waypoint.path_id == path_id).order_by(Waypoint.index)
            )
        )


Write = Callable[[TestClient, int, float, dict[str, str]], Response]


def _put_json(client: TestClient, pid: int, x: float, headers: dict[str, str]) -> Response:
    return client.put(f"{PATHS}/{pid}/waypoints", json=[_wp(x), _wp(x + 1)], headers=headers)


def _put_csv(client: TestClient, pid: int, x: float, headers: dict[str, str]) -> Response:
    return client.put(f"{PATHS}/{pid}/waypoints.csv", content=_csv(x), headers={**headers, **CSV})


@pytest.mark.parametrize("write", [_put_json, _put_csv], ids=["json", "csv"])
def test_two_clients_replacing_waypoints_from_one_etag(
    client: TestClient, db: Engine, h: Headers, write: Write
) -> None:
    op = h["operator"]
    r = client.post(PATHS, json={"name": "p", "waypoints": [_wp(0), _wp(1)]}, headers=op)
    pid = r.json()["id"]
    etag = client.get(f"{PATHS}/{pid}", headers=op).headers["ETag"]
    first = write(client, pid, 10.0, {**op, "If-Match": etag})
    assert first.status_code == 200, first.text
    assert first.headers["ETag"] != etag
    rows = _audit_rows(db)
    # The second client read the same ETag: its change would undo the first's.
    body = problem(write(client, pid, 20.0, {**op, "If-Match": etag}), 412)
    assert "reload" in body["detail"]
    # A client that sends no version at all is told to.
    body = problem(write(client, pid, 30.0, op), 428)
    assert "If-Match" in body["detail"]
    assert _xs(db, pid) == [10.0, 11.0]
    assert _audit_rows(db) == rows
    # With the current ETag it goes through.
    again = write(client, pid, 40.0, {**op, "If-Match": first.headers["ETag"]})
    assert again.status_code == 200, again.text
    assert _xs(db, pid) == [40.0, 41.0]


def test_unknown_path_is_404_before_a_missing_if_match(client: TestClient, h: Headers) -> None:
    problem(_put_json(client, 99999, 0.0, h["operator"]), 404)
    problem(_put_csv(client, 99999, 0.0, h["operator"]), 404)


def _version_row(db: Engine, rid: int) -> dict[str, Any]:
    with session_scope(db) as s:
        v = s.scalars(select(RecipeVersion).where(RecipeVersion.recipe_id == rid)).one()
        return {"force_n": v.force_n, "notes": v.notes}


def test_two_clients_editing_a_recipe_version_from_one_etag(
    client: TestClient, db: Engine, h: Headers
) -> None:
    eng = h["engineer"]
    r = client.post(RECIPES, json={"name": "race", "version": VERSION}, headers=eng)
    assert r.status_code == 201, r.text
    url = f"{RECIPES}/{r.json()['id']}/versions/1"
    rid = r.json()["id"]
    got = client.get(url, headers=h["admin"])
    etag = got.headers["ETag"]
    assert etag.startswith('"') and len(etag) == 18
    assert client.get(url, headers=eng).headers["ETag"] == etag  # the same for every reader
    first = client.patch(url, json={"force_n": 12.0}, headers={**eng, "If-Match": etag})
    assert first.status_code == 200, first.text
    assert first.headers["ETag"] not in (etag, None)
    assert first.headers["ETag"] == client.get(url, headers=eng).headers["ETag"]
    rows = _audit_rows(db)
    body = problem(
        client.patch(url, json={"notes": "mine"}, headers={**h["admin"], "If-Match": etag}), 412
    )
    assert "reload" in body["detail"]
    body = problem(client.patch(url, json={"notes": "mine"}, headers=h["admin"]), 428)
    assert "If-Match" in body["detail"]
    assert _version_row(db, rid) == {"force_n": 12.0, "notes": VERSION["notes"]}
    assert _audit_rows(db) == rows
    # Weak or bare forms of the same tag are accepted; a malformed one is a 422 naming it.
    tag = first.headers["ETag"].strip('"')
    for sent in (f"W/{first.headers['ETag']}", tag):
        current = client.get(url, headers=eng).headers["ETag"].strip('"')
        r = client.patch(
            url,
            json={"notes": f"via {sent}"},
            headers={**eng, "If-Match": sent.replace(tag, current)},
        )
        assert r.status_code == 200, r.text
    body = problem(client.patch(url, json={"notes": "x"}, headers={**eng, "If-Match": "*"}), 422)
    assert body["errors"][0]["loc"] == ["header", "If-Match"]


def test_an_unchanged_version_keeps_its_etag(client: TestClient, h: Headers) -> None:
    eng = h["engineer"]
    r = client.post(RECIPES, json={"name": "same", "version": VERSION}, headers=eng)
    url = f"{RECIPES}/{r.json()['id']}/versions/1"
    created = client.post(f"{RECIPES}/{r.json()['id']}/versions", json=VERSION, headers=eng)
    assert created.status_code == 201
    assert created.headers["ETag"] == client.get(f"{url[:-1]}2", headers=eng).headers["ETag"]
    etag = client.get(url, headers=eng).headers["ETag"]
    # 12 and 12.0 are one value: the digest does not depend on how a client wrote it.
    r = client.patch(url, json={"force_n": VERSION["force_n"]}, headers={**eng, "If-Match": etag})
    assert r.status_code == 200 and r.headers["ETag"] == etag
