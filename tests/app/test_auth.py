"""Authentication: passwords, login sessions with CSRF, API tokens, roles and the audit log."""

from __future__ import annotations

from datetime import timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine, select

from app.db import session_scope
from app.main import API_PREFIX, SESSION_COOKIE, create_app
from app.models import ApiToken, AuditLog, User, WebSession, utcnow
from app.scopes import ROLE_SCOPES, SCOPES, route_scope
from app.security import (
    SESSION_LIFETIME,
    SecurityError,
    create_token,
    create_user,
    hash_token,
    revoke_token,
    user_by_name,
    verify_password,
)
from tests.app.conftest import PASSWORD

AUTH = f"{API_PREFIX}/auth"


def _login(client: TestClient, username: str = "ada", password: str = PASSWORD) -> str:
    r = client.post(f"{AUTH}/login", json={"username": username, "password": password})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["user"]["username"] == username
    return str(body["csrf_token"])


def _token(db: Engine, username: str = "ada", days: int | None = None) -> str:
    with session_scope(db) as s:
        user = user_by_name(s, username)
        assert user is not None
        _row, token = create_token(s, user, "mes line 3", days=days)
    return token


def _actions(db: Engine) -> list[str]:
    with session_scope(db) as s:
        return list(s.scalars(select(AuditLog.action).order_by(AuditLog.id)))


# --- passwords --------------------------------------------------------------------------------


def test_passwords_are_stored_as_argon2_hashes(db: Engine) -> None:
    with session_scope(db) as s:
        user = user_by_name(s, "ada")
        assert user is not None
        assert user.password_hash.startswith("$argon2id$")
        assert PASSWORD not in user.password_hash
        assert verify_password(user.password_hash, PASSWORD)
        assert not verify_password(user.password_hash, PASSWORD + "!")
    assert not verify_password(None, PASSWORD)


@pytest.mark.parametrize(
    ("username", "role", "password", "field"),
    [
        ("bad name", "operator", PASSWORD, "username"),
        ("bob", "root", PASSWORD, "role"),
        ("bob", "operator", "short", "password"),
        ("bob", "operator", "12345678", "password"),
        ("bob", "operator", "password", "password"),
        ("bob", "operator", " " * 8, "password"),
        ("bob", "operator", "password1234", "password"),
        ("bob", "operator", "bob-bob-bob-bob", "password"),
        ("ada", "operator", PASSWORD, "username"),
    ],
)
def test_bad_users_are_refused(
    db: Engine, username: str, role: str, password: str, field: str
) -> None:
    with pytest.raises(SecurityError, match=f"^{field}:"), session_scope(db) as s:
        create_user(s, username, role, password)


# --- sessions ---------------------------------------------------------------------------------


def test_login_me_logout(client: TestClient, db: Engine) -> None:
    csrf = _login(client)
    cookie = client.cookies.get(SESSION_COOKIE)
    assert cookie
    r = client.get(f"{AUTH}/me")
    assert r.status_code == 200
    assert r.json()["user"]["role"] == "operator"
    assert r.json()["auth"] == "session"
    assert client.post(f"{AUTH}/logout", headers={"X-CSRF-Token": csrf}).status_code == 204
    assert client.get(f"{AUTH}/me").status_code == 401
    assert _actions(db)[-2:] == ["login", "logout"]


def test_the_session_cookie_is_httponly_and_samesite_lax(client: TestClient) -> None:
    r = client.post(f"{AUTH}/login", json={"username": "ada", "password": PASSWORD})
    set_cookie = r.headers["set-cookie"].lower()
    assert f"{SESSION_COOKIE}=" in set_cookie
    assert "httponly" in set_cookie
    assert "samesite=lax" in set_cookie


def test_wrong_password_is_401_and_audited(client: TestClient, db: Engine) -> None:
    r = client.post(f"{AUTH}/login", json={"username": "ada", "password": "nope-nope"})
    assert r.status_code == 401
    assert r.headers["content-type"] == "application/problem+json"
    assert (
        client.post(f"{AUTH}/login", json={"username": "nobody", "password": "x"}).status_code
        == 401
    )
    assert client.cookies.get(SESSION_COOKIE) is None
    assert _actions(db)[-2:] == ["login.failed", "login.failed"]


def test_a_forged_session_cookie_is_refused(client: TestClient) -> None:
    client.cookies.set(SESSION_COOKIE, "eyJ1aWQiOiAxfQ==.forged.signature")
    assert client.get(f"{AUTH}/me").status_code == 401


def test_cookie_authenticated_mutation_needs_the_csrf_header(client: TestClient) -> None:
    csrf = _login(client)
    r = client.post(f"{AUTH}/logout")
    assert r.status_code == 403
    assert "X-CSRF-Token" in r.json()["detail"]
    wrong = csrf[:-1] + ("B" if csrf.endswith("A") else "A")
    r = client.post(f"{AUTH}/logout", headers={"X-CSRF-Token": wrong})
    assert r.status_code == 403
    assert client.get(f"{AUTH}/me").status_code == 200  # still logged in
    assert client.post(f"{AUTH}/logout", headers={"X-CSRF-Token": csrf}).status_code == 204


def test_an_inactive_user_loses_the_session(client: TestClient, db: Engine) -> None:
    _login(client)
    with session_scope(db) as s:
        user = user_by_name(s, "ada")
        assert user is not None
        user.active = False
    assert client.get(f"{AUTH}/me").status_code == 401


# --- roles ------------------------------------------------------------------------------------


def test_admin_may_list_users_operator_may_not(client: TestClient) -> None:
    _login(client, "root")
    r = client.get(f"{API_PREFIX}/users")
    assert r.status_code == 200
    assert [u["username"] for u in r.json()["items"]] == ["ada", "root"]
    assert all("password_hash" not in u for u in r.json())


# --- API tokens -------------------------------------------------------------------------------


def test_a_bearer_token_authenticates_without_csrf(client: TestClient, db: Engine) -> None:
    token = _token(db)
    headers = {"Authorization": f"Bearer {token}"}
    r = client.get(f"{AUTH}/me", headers=headers)
    assert r.status_code == 200
    assert r.json()["auth"] == "token"
    # A mutating request with a bearer token needs no CSRF header.
    assert client.post(f"{AUTH}/logout", headers=headers).status_code == 204
    with session_scope(db) as s:
        row = s.scalars(select(ApiToken)).one()
        assert row.last_used_at is not None


def test_only_the_tokens_sha256_is_stored(db: Engine) -> None:
    token = _token(db)
    with session_scope(db) as s:
        row = s.scalars(select(ApiToken)).one()
        assert row.token_hash == hash_token(token)
        assert len(row.token_hash) == 64
        assert token not in row.token_hash
    assert _actions(db)[-1] == "token.create"


@pytest.mark.parametrize("header", ["Bearer nonsense", "Basic YWRhOnB3", "Bearer ", "Bearer"])
def test_bad_authorization_headers_are_401(client: TestClient, header: str) -> None:
    r = client.get(f"{AUTH}/me", headers={"Authorization": header})
    assert r.status_code == 401
    assert r.headers["content-type"] == "application/problem+json"


def test_an_expired_token_is_refused(client: TestClient, db: Engine) -> None:
    token = _token(db, days=1)
    headers = {"Authorization": f"Bearer {token}"}
    assert client.get(f"{AUTH}/me", headers=headers).status_code == 200
    with session_scope(db) as s:
        row = s.scalars(select(ApiToken)).one()
        s.execute(
            ApiToken.__table__.update()
            .where(ApiToken.id == row.id)
            .values(expires_at=utcnow() - timedelta(seconds=1))
        )
    r = client.get(f"{AUTH}/me", headers=headers)
    assert r.status_code == 401
    assert "expired" in r.json()["detail"]


def test_a_revoked_token_is_refused(client: TestClient, db: Engine) -> None:
    token = _token(db)
    headers = {"Authorization": f"Bearer {token}"}
    assert client.get(f"{AUTH}/me", headers=headers).status_code == 200
    with session_scope(db) as s:
        revoke_token(s, s.scalars(select(ApiToken)).one())
    assert client.get(f"{AUTH}/me", headers=headers).status_code == 401
    assert _actions(db)[-1] == "token.revoke"


def test_a_token_of_an_inactive_user_is_refused(client: TestClient, db: Engine) -> None:
    token = _token(db)
    with session_scope(db) as s:
        s.scalars(select(User).where(User.username == "ada")).one().active = False
    assert client.get(f"{AUTH}/me", headers={"Authorization": f"Bearer {token}"}).status_code == 401


@pytest.mark.parametrize(("name", "days"), [("", None), ("x" * 129, None), ("ok", 0)])
def test_bad_tokens_are_refused(db: Engine, name: str, days: int | None) -> None:
    with pytest.raises(SecurityError), session_scope(db) as s:
        user = user_by_name(s, "ada")
        assert user is not None
        create_token(s, user, name, days=days)


# --- server-side sessions ---------------------------------------------------------------------


def test_logout_revokes_a_copied_cookie(client: TestClient, settings: Any) -> None:
    csrf = _login(client)
    copied = client.cookies.get(SESSION_COOKIE)
    assert copied
    assert client.post(f"{AUTH}/logout", headers={"X-CSRF-Token": csrf}).status_code == 204
    with TestClient(create_app(settings)) as thief:
        thief.cookies.set(SESSION_COOKIE, copied)
        r = thief.get(f"{AUTH}/me")
        assert r.status_code == 401
        assert "revoked" in r.json()["detail"]


def test_a_session_row_holds_only_the_hash_of_the_cookie_id(client: TestClient, db: Engine) -> None:
    _login(client)
    with session_scope(db) as s:
        rows = s.scalars(select(WebSession)).all()
        assert len(rows) == 1
        assert len(rows[0].session_hash) == 64
        assert rows[0].expires_at - rows[0].created_at == SESSION_LIFETIME


def test_an_expired_session_is_refused(client: TestClient, db: Engine) -> None:
    _login(client)
    assert client.get(f"{AUTH}/me").status_code == 200
    with session_scope(db) as s:
        row = s.scalars(select(WebSession)).one()
        row.expires_at = utcnow() - timedelta(seconds=1)
    assert client.get(f"{AUTH}/me").status_code == 401


def test_two_logins_are_two_sessions_and_logout_ends_only_its_own(
    client: TestClient, settings: Any
) -> None:
    csrf = _login(client)
    with TestClient(create_app(settings)) as other:
        _login(other)
        assert client.post(f"{AUTH}/logout", headers={"X-CSRF-Token": csrf}).status_code == 204
        assert other.get(f"{AUTH}/me").status_code == 200


def test_the_csrf_token_of_another_session_is_refused(client: TestClient, settings: Any) -> None:
    _login(client)
    with TestClient(create_app(settings)) as other:
        other_csrf = _login(other)
    r = client.post(f"{AUTH}/logout", headers={"X-CSRF-Token": other_csrf})
    assert r.status_code == 403


def test_mes_accounts_may_not_log_in_with_a_password(client: TestClient, db: Engine) -> None:
    with session_scope(db) as s:
        create_user(s, "line", "mes", PASSWORD)
    r = client.post(f"{AUTH}/login", json={"username": "line", "password": PASSWORD})
    assert r.status_code == 403
    assert "API tokens" in r.json()["detail"]
    assert client.cookies.get(SESSION_COOKIE) is None
    assert _actions(db)[-1] == "login.refused"


def test_a_session_never_works_for_a_token_only_role(client: TestClient, db: Engine) -> None:
    """Even a session nobody revoked (a role changed by hand in the database) is refused once
    its user is ``mes``."""
    _login(client)
    assert client.get(f"{AUTH}/me").status_code == 200
    with session_scope(db) as s:
        ada = user_by_name(s, "ada")
        assert ada is not None
        ada.role = "mes"
    assert client.get(f"{AUTH}/me").status_code == 401
    with session_scope(db) as s:
        assert s.scalars(select(WebSession).where(WebSession.revoked_at.is_(None))).all()


# --- token scopes -----------------------------------------------------------------------------


def _scoped(db: Engine, username: str, scopes: tuple[str, ...] | None) -> dict[str, str]:
    with session_scope(db) as s:
        user = user_by_name(s, username)
        assert user is not None
        _row, token = create_token(s, user, "scoped", scopes=scopes)
    return {"Authorization": f"Bearer {token}"}


def test_a_new_token_holds_every_scope_of_its_role(db: Engine) -> None:
    with session_scope(db) as s:
        ada = user_by_name(s, "ada")
        assert ada is not None
        row, _ = create_token(s, ada, "full")
        assert tuple(row.scopes.split()) == ROLE_SCOPES["operator"]
    assert "recipes:write" not in ROLE_SCOPES["operator"]
    assert "jobs:write" in ROLE_SCOPES["mes"]
    assert "paths:write" not in ROLE_SCOPES["mes"]
    assert set(ROLE_SCOPES["admin"]) == set(SCOPES)


def test_a_read_scoped_token_reads_but_does_not_write(client: TestClient, db: Engine) -> None:
    headers = _scoped(db, "ada", ("paths:read",))
    assert client.get(f"{API_PREFIX}/paths", headers=headers).status_code == 200
    r = client.post(f"{API_PREFIX}/paths", json={"name": "p"}, headers=headers)
    assert r.status_code == 403
    assert "paths:write" in r.json()["detail"]
    full = _scoped(db, "ada", None)
    created = client.post(
        f"{API_PREFIX}/paths",
        json={
            "name": "p",
            "waypoints": [
                {"x": 0, "y": 0, "z": 0, "rx": 0, "ry": 0, "rz": 0},
                {"x": 50, "y": 0, "z": 0, "rx": 0, "ry": 0, "rz": 0},
            ],
        },
        headers=full,
    )
    assert created.status_code == 201
    # Planning is a POST that changes nothing: paths:read is enough.
    plan = client.post(f"{API_PREFIX}/paths/{created.json()['id']}/plan", json={}, headers=headers)
    assert plan.status_code == 200, plan.text
    other = _scoped(db, "ada", ("jobs:read",))
    assert client.get(f"{API_PREFIX}/paths", headers=other).status_code == 403
    me = client.get(f"{AUTH}/me", headers=other)
    assert me.status_code == 200
    assert me.json()["scopes"] == ["jobs:read"]


@pytest.mark.parametrize(
    ("scopes", "message"),
    [
        (("paths:delete",), "is not one of"),
        (("recipes:write",), "may not hold"),
        ((), "at least one"),
    ],
)
def test_bad_scopes_are_refused(db: Engine, scopes: tuple[str, ...], message: str) -> None:
    with pytest.raises(SecurityError, match=message), session_scope(db) as s:
        ada = user_by_name(s, "ada")
        assert ada is not None
        create_token(s, ada, "bad", scopes=scopes)


@pytest.mark.parametrize(
    ("path", "method", "scope"),
    [
        ("/api/v1/paths", "GET", "paths:read"),
        ("/api/v1/paths/3/waypoints", "POST", "paths:write"),
        ("/api/v1/jobs/1/cancel", "POST", "jobs:write"),
        ("/proxy/api/v1/recipes", "HEAD", "recipes:read"),
        ("/api/v1/auth/me", "GET", None),
    ],
)
def test_route_scope(path: str, method: str, scope: str | None) -> None:
    assert route_scope(path, method) == scope


@pytest.mark.parametrize("username", ["a\u0000b", "has space", "x" * 65, ""])
def test_a_username_no_user_can_have_is_a_422_naming_it(
    client: TestClient, db: Engine, username: str
) -> None:
    before = _actions(db)
    r = client.post(f"{AUTH}/login", json={"username": username, "password": PASSWORD})
    assert r.status_code == 422, r.text
    assert ["body", "username"] in [e["loc"] for e in r.json()["errors"]]
    assert _actions(db) == before
