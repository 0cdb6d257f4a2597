"""``GET /api/v1/audit``: the audit log for admins, filtered by who, what and when, bounded,
newest first; nobody else reads it, and a token needs ``audit:read``."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

from fastapi.testclient import TestClient
from sqlalchemy import Engine

from app.db import session_scope
from app.main import API_PREFIX
from app.models import AuditLog
from app.security import create_token, user_by_name
from tests.app.api_helpers import locs, problem

Headers = dict[str, dict[str, str]]
AUDIT = f"{API_PREFIX}/audit"


def _changes(client: TestClient, h: Headers) -> None:
    """A path by ada (operator) with a waypoint appended, and a user by root (admin)."""
    point = {"x": 400.0, "y": -100.0, "z": 290.0, "rx": 0.0, "ry": 3.14159, "rz": 0.0}
    r = client.post(
        f"{API_PREFIX}/paths", json={"name": "p", "waypoints": [point]}, headers=h["operator"]
    )
    assert r.status_code == 201, r.text
    path = r.json()
    r = client.post(
        f"{API_PREFIX}/paths/{path['id']}/waypoints",
        json={**point, "x": 420.0},
        headers={**h["operator"], "If-Match": f'"{path["version"]}"'},
    )
    assert r.status_code == 201, r.text
    r = client.post(
        f"{API_PREFIX}/users",
        json={"username": "newbie", "role": "engineer", "password": "correct horse battery"},
        headers=h["admin"],
    )
    assert r.status_code == 201, r.text


def test_admins_read_the_log_filtered_by_who_what_and_when(client: TestClient, h: Headers) -> None:
    _changes(client, h)
    everything = client.get(AUDIT, headers=h["admin"]).json()
    ids = [row["id"] for row in everything["items"]]
    assert ids == sorted(ids, reverse=True) and everything["total"] >= 3
    newest = everything["items"][0]
    assert newest["action"] == "user.create" and newest["actor"] == "root"
    assert newest["after"]["username"] == "newbie"

    by_ada = client.get(AUDIT, params={"actor": "ada"}, headers=h["admin"]).json()
    assert {row["actor"] for row in by_ada["items"]} == {"ada"}
    assert {row["action"] for row in by_ada["items"]} >= {"path.create", "path.waypoint.append"}
    # An action family: "path" is every path.*, but not a longer name that merely starts so.
    family = client.get(AUDIT, params={"action": "path"}, headers=h["admin"]).json()
    assert family["total"] == 2
    assert all(row["action"].startswith("path.") for row in family["items"])
    exact = client.get(AUDIT, params={"action": "path.create"}, headers=h["admin"]).json()
    assert [row["action"] for row in exact["items"]] == ["path.create"]
    assert client.get(AUDIT, params={"action": "pat"}, headers=h["admin"]).json()["total"] == 0
    obj = client.get(
        AUDIT,
        params={"object_type": "user", "object_id": str(newest["object_id"])},
        headers=h["admin"],
    ).json()
    assert [row["id"] for row in obj["items"]] == [newest["id"]]

    at = datetime.fromisoformat(newest["at"])
    later = {"after": (at + timedelta(seconds=1)).isoformat()}
    assert client.get(AUDIT, params=later, headers=h["admin"]).json()["total"] == 0
    window = {"after": at.isoformat(), "before": (at + timedelta(seconds=1)).isoformat()}
    assert newest["id"] in [
        r["id"] for r in client.get(AUDIT, params=window, headers=h["admin"]).json()["items"]
    ]

    page = client.get(AUDIT, params={"limit": 1, "offset": 1}, headers=h["admin"]).json()
    assert [row["id"] for row in page["items"]] == [ids[1]]
    actions = client.get(f"{AUDIT}/actions", headers=h["admin"]).json()
    assert {"path.create", "path.waypoint.append", "user.create"} <= set(actions)


def test_bad_filters_are_422_naming_the_field(client: TestClient, h: Headers) -> None:
    for params, field in (
        ({"limit": 201}, "limit"),
        ({"after": "2024-05-01T08:00:00"}, "after"),
        ({"before": "yesterday"}, "before"),
        ({"action": "job.*"}, "action"),
        ({"actor": "x" * 65}, "actor"),
        ({"object_id": "1\n2"}, "object_id"),
    ):
        body = problem(client.get(AUDIT, params=params, headers=h["admin"]), 422)
        assert ("query", field) in locs(body), params


def test_only_admins_and_tokens_with_audit_read(client: TestClient, h: Headers, db: Engine) -> None:
    for role in ("operator", "engineer", "mes"):
        problem(client.get(AUDIT, headers=h[role]), 403)
    with session_scope(db) as s:
        root = user_by_name(s, "root")
        assert root is not None
        _row, narrow = create_token(s, root, "jobs only", scopes=("jobs:read",))
        _row, reader = create_token(s, root, "auditor", scopes=("audit:read",))
    problem(client.get(AUDIT, headers={"Authorization": f"Bearer {narrow}"}), 403)
    assert client.get(AUDIT, headers={"Authorization": f"Bearer {reader}"}).status_code == 200
    # Only an admin's token may hold it at all.
    r = client.get(f"{API_PREFIX}/users", headers=h["admin"]).json()
    ada = next(u for u in r["items"] if u["username"] == "ada")
    r = client.post(
        f"{API_PREFIX}/users/{ada['id']}/tokens",
        json={"name": "t", "scopes": ["audit:read"]},
        headers=h["admin"],
    )
    assert r.status_code == 422 and "audit:read" in r.text


def test_the_log_is_read_a_bounded_page_at_a_time(
    client: TestClient, h: Headers, db: Engine
) -> None:
    now = datetime.now(UTC)
    with session_scope(db) as s:
        s.add_all(
            AuditLog(action="cell.jog", object_type="cell", object_id="sim", at=now)
            for _ in range(250)
        )
    r = client.get(AUDIT, params={"limit": 200}, headers=h["admin"]).json()
    assert len(r["items"]) == 200 and r["total"] >= 250
