"""``/api/v1/users``: users and API tokens, admins only; the last admin stays; audit rows."""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine, select

from app.db import session_scope
from app.main import API_PREFIX
from app.models import ApiToken, AuditLog, User
from app.security import hash_token, user_by_name
from tests.app.api_helpers import bearer as _bearer
from tests.app.conftest import PASSWORD

USERS = f"{API_PREFIX}/users"
AUTH = f"{API_PREFIX}/auth"


@pytest.fixture
def admin(db: Engine) -> dict[str, str]:
    return _bearer(db, "root")


def _id(db: Engine, username: str) -> int:
    with session_scope(db) as s:
        user = user_by_name(s, username)
        assert user is not None
        return user.id


def _actions(db: Engine) -> list[str]:
    with session_scope(db) as s:
        return list(s.scalars(select(AuditLog.action).order_by(AuditLog.id)))


def _new_user(client: TestClient, admin: dict[str, str], **kw: Any) -> dict[str, Any]:
    body = {"username": "eve", "role": "engineer", "password": PASSWORD, **kw}
    r = client.post(USERS, json=body, headers=admin)
    assert r.status_code == 201, r.text
    out: dict[str, Any] = r.json()
    return out


def test_create_list_get_user(client: TestClient, admin: dict[str, str], db: Engine) -> None:
    eve = _new_user(client, admin)
    assert eve["role"] == "engineer"
    assert eve["active"] is True
    page = client.get(USERS, params={"limit": 2, "offset": 1}, headers=admin).json()
    assert page["total"] == 3
    assert [u["username"] for u in page["items"]] == ["root", "eve"]
    assert client.get(f"{USERS}/{eve['id']}", headers=admin).json()["username"] == "eve"
    assert "user.create" in _actions(db)
    r = client.post(AUTH + "/login", json={"username": "eve", "password": PASSWORD})
    assert r.status_code == 200


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"username": "has space", "role": "mes", "password": PASSWORD}, "username"),
        ({"username": "bob", "role": "root", "password": PASSWORD}, "role"),
        ({"username": "bob", "role": "mes", "password": "short"}, "password"),
        ({"username": "bob", "role": "mes", "password": "12345678"}, "password"),
        ({"username": "bob", "role": "mes", "password": "password"}, "password"),
        ({"username": "bob", "role": "mes", "password": " " * 8}, "password"),
        ({"username": "bob", "role": "mes", "password": " " * 12}, "password"),
        ({"username": "bob", "role": "mes", "password": "password1234"}, "password"),
        ({"username": "bob", "role": "mes", "password": "123456789012"}, "password"),
        ({"username": "bob", "role": "mes", "password": "qwertyuiopasdf"}, "password"),
        ({"username": "bob", "role": "mes", "password": "bob-bob-bob-bob"}, "password"),
        ({"username": "bob", "role": "mes"}, "password"),
        ({"username": "bob", "role": "mes", "password": PASSWORD, "x": 1}, "x"),
    ],
)
def test_bad_users_are_422_naming_the_field(
    client: TestClient, admin: dict[str, str], db: Engine, body: dict[str, Any], field: str
) -> None:
    before = _actions(db)
    r = client.post(USERS, json=body, headers=admin)
    assert r.status_code == 422
    assert r.headers["content-type"] == "application/problem+json"
    assert ["body", field] in [e["loc"] for e in r.json()["errors"]]
    secret = body.get("password", "")
    if len(secret) >= 8 and secret != "password":  # the answer never echoes it
        assert secret not in r.text
    assert _actions(db) == before


def test_a_duplicate_username_is_409(client: TestClient, admin: dict[str, str]) -> None:
    r = client.post(
        USERS, json={"username": "ada", "role": "mes", "password": PASSWORD}, headers=admin
    )
    assert r.status_code == 409


def test_only_admins_manage_users(client: TestClient, db: Engine) -> None:
    operator = _bearer(db, "ada")
    assert client.get(USERS, headers=operator).status_code == 403
    body = {"username": "x1", "role": "admin", "password": PASSWORD}
    assert client.post(USERS, json=body, headers=operator).status_code == 403
    assert client.get(USERS).status_code == 401
    with session_scope(db) as s:
        assert user_by_name(s, "x1") is None


def test_deactivating_a_user_ends_sessions_and_tokens(
    client: TestClient, admin: dict[str, str], db: Engine, settings: Any
) -> None:
    from app.main import create_app

    ada_id = _id(db, "ada")
    ada_token = _bearer(db, "ada")
    with TestClient(create_app(settings)) as browser:
        r = browser.post(f"{AUTH}/login", json={"username": "ada", "password": PASSWORD})
        assert r.status_code == 200
        r = client.patch(f"{USERS}/{ada_id}", json={"active": False}, headers=admin)
        assert r.status_code == 200
        assert r.json()["active"] is False
        assert browser.get(f"{AUTH}/me").status_code == 401
    assert client.get(f"{AUTH}/me", headers=ada_token).status_code == 401
    with session_scope(db) as s:
        row = s.scalars(select(AuditLog).where(AuditLog.action == "user.update")).one()
        assert row.before == {"username": "ada", "role": "operator", "active": True}
        assert row.after is not None
        assert row.after["active"] is False
        assert row.after["sessions_revoked"] == 1
        assert "password" not in str(row.after).replace("password_changed", "")


def test_a_new_password_ends_the_old_sessions(
    client: TestClient, admin: dict[str, str], db: Engine, settings: Any
) -> None:
    from app.main import create_app

    with TestClient(create_app(settings)) as browser:
        assert (
            browser.post(
                f"{AUTH}/login", json={"username": "ada", "password": PASSWORD}
            ).status_code
            == 200
        )
        new = "another long passphrase"
        r = client.patch(f"{USERS}/{_id(db, 'ada')}", json={"password": new}, headers=admin)
        assert r.status_code == 200
        assert browser.get(f"{AUTH}/me").status_code == 401
        assert (
            browser.post(f"{AUTH}/login", json={"username": "ada", "password": new}).status_code
            == 200
        )


@pytest.mark.parametrize("role", ["mes", "engineer", "admin"])
def test_a_new_role_ends_the_sessions_and_tokens_of_the_old(
    client: TestClient, admin: dict[str, str], db: Engine, role: str
) -> None:
    """The session and the token were granted to an operator: after the change neither works,
    not even for the few seconds the credential cache keeps an authenticated one."""
    ada_token = _bearer(db, "ada")
    r = client.post(f"{AUTH}/login", json={"username": "ada", "password": PASSWORD})
    assert r.status_code == 200
    # Both are in the credential cache now.
    assert client.get(f"{AUTH}/me").json()["user"]["role"] == "operator"
    assert client.get(f"{AUTH}/me", headers=ada_token).status_code == 200
    r = client.patch(f"{USERS}/{_id(db, 'ada')}", json={"role": role}, headers=admin)
    assert r.status_code == 200 and r.json()["role"] == role
    assert client.get(f"{AUTH}/me").status_code == 401
    assert client.get(f"{AUTH}/me", headers=ada_token).status_code == 401
    with session_scope(db) as s:
        row = s.scalars(select(AuditLog).where(AuditLog.action == "user.update")).one()
        assert row.after is not None
        assert (row.after["sessions_revoked"], row.after["tokens_revoked"]) == (1, 1)
        ada_tokens = s.scalars(select(ApiToken).where(ApiToken.user_id == _id(db, "ada")))
        assert all(t.revoked_at is not None for t in ada_tokens)


def test_the_same_role_again_ends_nothing(
    client: TestClient, admin: dict[str, str], db: Engine
) -> None:
    ada_token = _bearer(db, "ada")
    client.post(f"{AUTH}/login", json={"username": "ada", "password": PASSWORD})
    r = client.patch(f"{USERS}/{_id(db, 'ada')}", json={"role": "operator"}, headers=admin)
    assert r.status_code == 200
    assert client.get(f"{AUTH}/me").status_code == 200
    assert client.get(f"{AUTH}/me", headers=ada_token).status_code == 200


def test_a_new_password_must_be_hard_to_guess_too(
    client: TestClient, admin: dict[str, str], db: Engine
) -> None:
    ada = f"{USERS}/{_id(db, 'ada')}"
    for weak in ("password1234", "ada-ada-ada-ada", " " * 16):
        r = client.patch(ada, json={"password": weak}, headers=admin)
        assert r.status_code == 422, weak
        (error,) = r.json()["errors"]
        assert error["loc"] == ["body", "password"]
        assert "easy to guess" in error["msg"]
    # The old password still works: the refusal changed nothing.
    assert _login_status(client, "ada", PASSWORD) == 200


def _login_status(client: TestClient, username: str, password: str) -> int:
    r = client.post(f"{AUTH}/login", json={"username": username, "password": password})
    return r.status_code


def test_the_last_active_admin_cannot_be_demoted_or_deactivated(
    client: TestClient, admin: dict[str, str], db: Engine
) -> None:
    root = _id(db, "root")
    for body in ({"role": "operator"}, {"active": False}):
        r = client.patch(f"{USERS}/{root}", json=body, headers=admin)
        assert r.status_code == 409, body
        assert "last active admin" in r.json()["detail"]
    _new_user(client, admin, username="root2", role="admin")
    assert (
        client.patch(f"{USERS}/{root}", json={"role": "operator"}, headers=admin).status_code == 200
    )
    with session_scope(db) as s:
        user = s.get(User, root)
        assert user is not None
        assert user.role == "operator"


def test_tokens_create_list_revoke(client: TestClient, admin: dict[str, str], db: Engine) -> None:
    line = _new_user(client, admin, username="line", role="mes")
    r = client.post(
        f"{USERS}/{line['id']}/tokens",
        json={"name": "MES line 3", "days": 30, "scopes": ["jobs:write", "jobs:read"]},
        headers=admin,
    )
    assert r.status_code == 201, r.text
    created = r.json()
    assert created["scopes"] == ["jobs:read", "jobs:write"]
    token = created["token"]
    with session_scope(db) as s:
        row = s.get(ApiToken, created["id"])
        assert row is not None
        assert row.token_hash == hash_token(token)
    bearer = {"Authorization": f"Bearer {token}"}
    me = client.get(f"{AUTH}/me", headers=bearer)
    assert me.status_code == 200
    assert me.json()["scopes"] == ["jobs:read", "jobs:write"]
    r = client.get(f"{API_PREFIX}/paths", headers=bearer)
    assert r.status_code == 403
    assert "paths:read" in r.json()["detail"]
    listed = client.get(f"{USERS}/{line['id']}/tokens", headers=admin).json()
    assert listed["total"] == 1
    assert "token" not in listed["items"][0]
    url = f"{USERS}/{line['id']}/tokens/{created['id']}"
    assert client.delete(url, headers=admin).status_code == 204
    assert client.delete(url, headers=admin).status_code == 204
    assert _actions(db).count("token.revoke") == 1
    assert client.get(f"{AUTH}/me", headers=bearer).status_code == 401


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"name": ""}, "name"),
        ({"name": "t", "days": 0}, "days"),
        ({"name": "t", "scopes": ["recipes:write"]}, "scope"),
        ({"name": "t", "scopes": ["nope"]}, "scopes"),
        ({"name": "t", "scopes": []}, "scopes"),
    ],
)
def test_bad_tokens_are_422(
    client: TestClient, admin: dict[str, str], db: Engine, body: dict[str, Any], field: str
) -> None:
    r = client.post(f"{USERS}/{_id(db, 'ada')}/tokens", json=body, headers=admin)
    assert r.status_code == 422, r.text
    locs = [e["loc"] for e in r.json()["errors"]]
    assert any(field in loc for loc in locs), locs


def test_unknown_users_and_tokens_are_404(client: TestClient, admin: dict[str, str]) -> None:
    assert client.get(f"{USERS}/999", headers=admin).status_code == 404
    assert client.patch(f"{USERS}/999", json={}, headers=admin).status_code == 404
    assert client.get(f"{USERS}/999/tokens", headers=admin).status_code == 404
    assert client.delete(f"{USERS}/1/tokens/999", headers=admin).status_code == 404


def test_a_token_name_with_a_nul_is_a_422(
    client: TestClient, admin: dict[str, str], db: Engine
) -> None:
    r = client.post(f"{USERS}/{_id(db, 'ada')}/tokens", json={"name": "a\u0000b"}, headers=admin)
    assert r.status_code == 422, r.text
    assert ["body", "name"] in [e["loc"] for e in r.json()["errors"]]
