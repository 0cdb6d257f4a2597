"""A path's body is served from app.api.body_cache until anything it is made of changes."""

from __future__ import annotations

from typing import Any

import pytest
import trimesh
from fastapi.testclient import TestClient
from sqlalchemy import Engine, update

from app.api.body_cache import BodyCache
from app.api.path_schemas import PathPublic
from app.db import session_scope
from app.main import API_PREFIX
from app.models import TaughtPath
from app.security import user_by_name
from app.services import paths as svc

PATHS = f"{API_PREFIX}/paths"


def _wp(x: float) -> dict[str, float]:
    return {"x": x, "y": 1.0, "z": 2.0, "rx": 0.0, "ry": 0.0, "rz": 0.1}


def test_the_cache_drops_the_least_recently_used_past_its_size() -> None:
    cache = BodyCache(max_bytes=10)
    cache.put("a", b"1234")
    cache.put("b", b"5678")
    assert cache.get("a") == b"1234"  # a is now the most recent
    cache.put("c", b"9abc")
    assert cache.get("b") is None and cache.get("a") == b"1234" and cache.get("c") == b"9abc"
    assert cache.size_bytes == 8 and len(cache) == 2
    cache.put("huge", b"x" * 11)  # larger than the whole cache: not kept, nothing dropped
    assert cache.get("huge") is None and len(cache) == 2
    cache.put("a", b"12")  # replaced, counted once
    assert cache.size_bytes == 6
    with pytest.raises(ValueError, match="max_bytes"):
        BodyCache(max_bytes=0)


def _fresh(db: Engine, path_id: int) -> dict[str, Any]:
    """The body as PathPublic builds it from the database, no cache involved."""
    with session_scope(db) as s:
        user = user_by_name(s, "ada")
        assert user is not None
        return PathPublic.model_validate(svc.get_path(s, user, path_id)).model_dump(mode="json")


def test_every_change_is_seen_and_an_unchanged_path_is_served_from_the_cache(
    client: TestClient, h: dict[str, dict[str, str]], db: Engine
) -> None:
    op = h["operator"]
    cache: BodyCache = client.app.state.bodies  # type: ignore[attr-defined]
    r = client.post(PATHS, json={"name": "p", "waypoints": [_wp(0), _wp(1)]}, headers=op)
    url = f"{PATHS}/{r.json()['id']}"
    path_id = r.json()["id"]

    def read() -> dict[str, Any]:
        r = client.get(url, headers=op)
        assert r.status_code == 200, r.text
        assert r.headers["etag"] == f'"{r.json()["version"]}"'
        body: dict[str, Any] = r.json()
        assert body == _fresh(db, path_id)
        return body

    first = read()
    hits = cache.hits
    assert read() == first and cache.hits == hits + 1

    changes = [
        lambda: client.post(f"{url}/waypoints", json=_wp(2), headers=op),
        lambda: client.patch(url, json={"name": "q"}, headers={**op, "If-Match": f'"{v}"'}),
        lambda: client.put(f"{url}/waypoints/0", json=_wp(9), headers=op),
        lambda: client.post(f"{url}/waypoints/reorder", json={"order": [2, 0, 1]}, headers=op),
        lambda: client.delete(f"{url}/waypoints/1", headers=op),
    ]
    seen = [first]
    for change in changes:
        v = seen[-1]["version"]
        r = change()
        assert r.status_code < 300, r.text
        body = read()
        assert body not in seen
        seen.append(body)
    assert seen[-1]["name"] == "q" and len(seen[-1]["waypoints"]) == 2


def test_a_workpiece_unlinked_by_the_database_is_seen(
    client: TestClient, h: dict[str, dict[str, str]], db: Engine
) -> None:
    """``ON DELETE SET NULL`` changes ``workpiece_id`` without the path's version."""
    op = h["operator"]
    mesh = trimesh.creation.box(extents=(40.0, 20.0, 10.0)).export(file_type="stl")
    r = client.post(f"{API_PREFIX}/workpieces", files={"file": ("box.stl", mesh)}, headers=op)
    assert r.status_code == 201, r.text
    body = {"name": "p", "workpiece_id": r.json()["id"], "waypoints": [_wp(0)]}
    r = client.post(PATHS, json=body, headers=op)
    url = f"{PATHS}/{r.json()['id']}"
    before = client.get(url, headers=op).json()
    assert before["workpiece_id"] is not None
    with session_scope(db) as s:  # what the foreign key's SET NULL does: no version bump
        s.execute(
            update(TaughtPath.__table__)
            .where(TaughtPath.__table__.c.id == before["id"])
            .values(workpiece_id=None)
        )
    after = client.get(url, headers=op).json()
    assert after["workpiece_id"] is None and after["version"] == before["version"]
