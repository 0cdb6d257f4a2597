"""Credentials remembered for a few seconds (app.api.credential_cache): a known credential
needs no query, and nothing that ends or changes a credential is missed because of it."""

from __future__ import annotations

from collections.abc import Iterator
from datetime import timedelta
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine, event, select, update

from app.api import credential_cache
from app.api.credential_cache import Credential, CredentialCache
from app.db import session_scope
from app.main import API_PREFIX
from app.models import ApiToken, User, WebSession, utcnow
from app.security import TOUCH_ONLY, create_token, user_by_name
from tests.app.conftest import PASSWORD

ME = f"{API_PREFIX}/auth/me"
USERS = f"{API_PREFIX}/users"


@pytest.fixture
def statements(client: TestClient) -> Iterator[list[str]]:
    """Every SQL statement the app's engine runs from here on."""
    engine = client.app.state.engine  # type: ignore[attr-defined]
    seen: list[str] = []

    def note(_conn: Any, _cursor: Any, statement: str, *_args: Any) -> None:
        seen.append(" ".join(statement.split()))

    event.listen(engine, "before_cursor_execute", note)
    yield seen
    event.remove(engine, "before_cursor_execute", note)


def _token(db: Engine, username: str = "ada", days: int | None = None) -> dict[str, str]:
    with session_scope(db) as s:
        user = user_by_name(s, username)
        assert user is not None
        _row, token = create_token(s, user, "cache test", days=days)
    return {"Authorization": f"Bearer {token}"}


def _ada_url(client: TestClient, admin: dict[str, str]) -> str:
    users = client.get(USERS, headers=admin).json()["items"]
    (ada,) = [u for u in users if u["username"] == "ada"]
    return f"{USERS}/{ada['id']}"


def _credential_reads(statements: list[str]) -> list[str]:
    return [s for s in statements if "FROM api_tokens" in s or "FROM web_sessions" in s]


def test_a_known_token_is_not_read_again(
    client: TestClient, db: Engine, statements: list[str]
) -> None:
    headers = _token(db)
    assert client.get(ME, headers=headers).status_code == 200
    assert len(_credential_reads(statements)) == 1
    for _ in range(3):
        r = client.get(ME, headers=headers)
        assert r.status_code == 200 and r.json()["user"]["username"] == "ada"
    assert len(_credential_reads(statements)) == 1


def test_a_known_browser_session_is_not_read_again_and_still_needs_csrf(
    client: TestClient, statements: list[str]
) -> None:
    r = client.post(f"{API_PREFIX}/auth/login", json={"username": "ada", "password": PASSWORD})
    csrf = r.json()["csrf_token"]
    assert client.get(ME).status_code == 200
    reads = len(_credential_reads(statements))
    assert client.get(ME).status_code == 200
    paths = f"{API_PREFIX}/paths"
    assert client.post(paths, json={"name": "p"}).status_code == 403  # cached, still no CSRF
    assert (
        client.post(paths, json={"name": "p"}, headers={"X-CSRF-Token": "x" * 43}).status_code
        == 403
    )
    assert client.post(paths, json={"name": "p"}, headers={"X-CSRF-Token": csrf}).status_code == 201
    assert len(_credential_reads(statements)) == reads


def test_a_bad_token_is_read_every_time(client: TestClient, statements: list[str]) -> None:
    headers = {"Authorization": "Bearer not-a-token"}
    for _ in range(3):
        assert client.get(ME, headers=headers).status_code == 401
    assert len(_credential_reads(statements)) == 3


def test_revoking_a_token_through_the_api_ends_it_at_once(
    client: TestClient, db: Engine, h: dict[str, dict[str, str]]
) -> None:
    headers = _token(db)
    assert client.get(ME, headers=headers).status_code == 200
    ada = _ada_url(client, h["admin"])
    tokens = client.get(f"{ada}/tokens", headers=h["admin"]).json()["items"]
    (mine,) = [t for t in tokens if t["name"] == "cache test"]
    r = client.delete(f"{ada}/tokens/{mine['id']}", headers=h["admin"])
    assert r.status_code == 204, r.text
    assert client.get(ME, headers=headers).status_code == 401


def test_a_new_role_or_deactivation_through_the_api_is_seen_at_once(
    client: TestClient, db: Engine, h: dict[str, dict[str, str]]
) -> None:
    headers = _token(db)
    assert client.get(ME, headers=headers).json()["user"]["role"] == "operator"
    ada = _ada_url(client, h["admin"])
    r = client.patch(ada, json={"role": "engineer"}, headers=h["admin"])
    assert r.status_code == 200, r.text
    # A new role revokes the tokens issued for the old one.
    assert client.get(ME, headers=headers).status_code == 401
    headers = _token(db)
    assert client.get(ME, headers=headers).json()["user"]["role"] == "engineer"
    r = client.patch(ada, json={"active": False}, headers=h["admin"])
    assert r.status_code == 200, r.text
    assert client.get(ME, headers=headers).status_code == 401


def test_logout_ends_the_cached_session(client: TestClient) -> None:
    r = client.post(f"{API_PREFIX}/auth/login", json={"username": "ada", "password": PASSWORD})
    csrf = r.json()["csrf_token"]
    cookie = client.cookies.get("polishcell_session")
    assert client.get(ME).status_code == 200
    assert (
        client.post(f"{API_PREFIX}/auth/logout", headers={"X-CSRF-Token": csrf}).status_code == 204
    )
    assert cookie
    client.cookies.set("polishcell_session", cookie)  # a copy kept from before the logout
    assert client.get(ME).status_code == 401


@pytest.mark.parametrize("how", ["orm", "core"])
def test_a_change_committed_by_another_session_in_this_process_is_seen(
    client: TestClient, db: Engine, how: str
) -> None:
    headers = _token(db)
    assert client.get(ME, headers=headers).status_code == 200
    with session_scope(db) as s:
        if how == "orm":
            s.scalars(select(User).where(User.username == "ada")).one().active = False
        else:
            s.execute(update(User).where(User.username == "ada").values(active=False))
    assert client.get(ME, headers=headers).status_code == 401


def test_a_last_use_touch_does_not_end_the_cache(db: Engine) -> None:
    before = credential_cache.generation()
    with session_scope(db) as s:
        s.execute(
            update(ApiToken).values(last_used_at=utcnow()), execution_options={TOUCH_ONLY: True}
        )
        s.execute(update(WebSession).values(last_seen_at=utcnow()))  # any other write does
    assert credential_cache.generation() == before + 1


def test_a_rolled_back_change_ends_the_cache_too(db: Engine) -> None:
    before = credential_cache.generation()
    with pytest.raises(RuntimeError), session_scope(db) as s:
        s.scalars(select(User).where(User.username == "ada")).one().role = "admin"
        s.flush()
        raise RuntimeError("abandon")
    assert credential_cache.generation() == before + 1


def test_an_expiring_token_stops_at_its_expiry_while_cached(
    client: TestClient, db: Engine, monkeypatch: pytest.MonkeyPatch
) -> None:
    headers = _token(db, days=1)
    assert client.get(ME, headers=headers).status_code == 200
    later = utcnow() + timedelta(days=1, seconds=1)
    monkeypatch.setattr(credential_cache, "utcnow", lambda: later)
    monkeypatch.setattr("app.security.utcnow", lambda: later)
    assert client.get(ME, headers=headers).status_code == 401


def test_a_change_this_process_cannot_see_is_seen_after_the_ttl(
    client: TestClient, db: Engine, monkeypatch: pytest.MonkeyPatch, statements: list[str]
) -> None:
    headers = _token(db)
    assert client.get(ME, headers=headers).status_code == 200
    # as a second process would: a raw connection, no ORM session to notice
    with db.begin() as conn:
        conn.execute(update(User).where(User.username == "ada").values(active=False))
    assert client.get(ME, headers=headers).status_code == 200  # within the TTL: unseen
    now = credential_cache.time.monotonic()
    monkeypatch.setattr(credential_cache.time, "monotonic", lambda: now + credential_cache.TTL_S)
    assert client.get(ME, headers=headers).status_code == 401


# --- the cache alone ----------------------------------------------------------------------------


def _entry(
    generation: int, *, expires_in_s: float | None = None, ttl_s: float = 60.0
) -> Credential:
    user = User(id=1, username="ada", role="operator", password_hash="x", active=True)
    return Credential(
        ApiToken,
        1,
        user,
        frozenset(),
        None,
        None if expires_in_s is None else utcnow() + timedelta(seconds=expires_in_s),
        None,
        generation,
        credential_cache.time.monotonic() + ttl_s,
    )


def test_a_read_that_raced_a_committed_change_is_not_kept() -> None:
    cache = CredentialCache()
    before = credential_cache.generation()
    credential_cache.invalidate_all()  # a revoke committed while the read ran
    cache.put(("token", "d"), _entry(before))
    assert cache.get(("token", "d")) is None


def test_an_entry_ends_with_the_generation_the_ttl_or_the_expiry() -> None:
    cache = CredentialCache()
    now = credential_cache.generation()
    cache.put(("token", "a"), _entry(now))
    cache.put(("token", "b"), _entry(now, ttl_s=-1.0))
    cache.put(("token", "c"), _entry(now, expires_in_s=-1.0))
    assert cache.get(("token", "a")) is not None
    assert cache.get(("token", "b")) is None and cache.get(("token", "c")) is None
    credential_cache.invalidate_all()
    assert cache.get(("token", "a")) is None
    assert len(cache) == 0


def test_the_cache_is_bounded_least_recently_used_out_first() -> None:
    cache = CredentialCache(max_entries=2)
    now = credential_cache.generation()
    cache.put(("token", "a"), _entry(now))
    cache.put(("token", "b"), _entry(now))
    assert cache.get(("token", "a")) is not None  # a is now the most recent
    cache.put(("token", "c"), _entry(now))
    assert len(cache) == 2
    assert cache.get(("token", "b")) is None
    assert cache.get(("token", "a")) is not None and cache.get(("token", "c")) is not None
