"""Failed logins are throttled per account and per address (app/api/login_throttle.py): the
issue's 50 wrong passwords in 12 s and then the right one, the growing back-off, a success
clearing its account, the audit rows, and a bounded memory."""

from __future__ import annotations

import threading
import time

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine, select

from app.api.login_throttle import (
    ACCOUNT_POLICY,
    CLIENT_POLICY,
    LoginThrottle,
    Policy,
    client_key,
)
from app.db import session_scope
from app.main import API_PREFIX
from app.models import AuditLog
from tests.app.conftest import PASSWORD

LOGIN = f"{API_PREFIX}/auth/login"


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def _login(client: TestClient, password: str, username: str = "ada") -> int:
    return client.post(LOGIN, json={"username": username, "password": password}).status_code


def test_fifty_wrong_passwords_then_the_right_one_is_refused(
    client: TestClient, db: Engine
) -> None:
    """The issue's run: 50 wrong passwords as fast as they go (well under 12 s), then the right
    one. It is refused with 429 and Retry-After, as problem+json, and no session is made."""
    started = time.monotonic()
    codes = [_login(client, f"wrong guess {i}") for i in range(50)]
    assert time.monotonic() - started < 12.0
    free = ACCOUNT_POLICY.free_failures
    assert codes[:free] == [401] * free
    assert codes.count(429) >= 40
    r = client.post(LOGIN, json={"username": "ada", "password": PASSWORD})
    assert r.status_code == 429
    assert r.headers["content-type"] == "application/problem+json"
    retry_after = int(r.headers["Retry-After"])
    assert retry_after >= 1
    assert f"try again in {retry_after} s" in r.json()["detail"]
    assert "polishcell_session" not in client.cookies
    with session_scope(db) as s:
        failed = s.scalars(select(AuditLog).where(AuditLog.action == "login.failed")).all()
        logins = s.scalars(select(AuditLog).where(AuditLog.action == "login")).all()
    # Every password that was checked is audited, with the address; the refused ones are not.
    assert len(failed) == codes.count(401)
    assert not logins
    last = failed[-1].after
    assert last is not None
    assert last["username"] == "ada" and last["client"] == "testclient"
    assert last["locked_for_s"] >= 1


def test_another_account_from_another_address_is_not_locked(client: TestClient, db: Engine) -> None:
    for i in range(ACCOUNT_POLICY.free_failures + 1):
        _login(client, f"wrong guess {i}")
    assert _login(client, PASSWORD) == 429
    assert _login(client, PASSWORD, username="root") == 200


def _wait_out(throttle: LoginThrottle, clock: Clock, account: str, client: str) -> None:
    clock.now += throttle.retry_after_s(account, client)


def test_the_lock_grows_with_each_failure_and_ends() -> None:
    clock = Clock()
    throttle = LoginThrottle(clock=clock)
    locks = []
    for _ in range(8):
        _wait_out(throttle, clock, "ada", "10.0.0.5")
        attempt = throttle.begin("ada", "10.0.0.5")
        assert attempt.retry_after_s == 0
        locks.append(attempt.locked_for_s)
    assert locks == [0, 0, 0, 0, 0, 1, 2, 4]
    assert throttle.retry_after_s("ada", "10.0.0.5") == 4
    # Another address is locked out of this account too, and this address out of no other.
    assert throttle.retry_after_s("ada", "10.0.0.6") == 4
    assert throttle.retry_after_s("bob", "10.0.0.5") == 0
    # During the lock an attempt is refused and not counted.
    refused = throttle.begin("ada", "10.0.0.6")
    assert refused.retry_after_s == 4 and refused.account_failures == 0
    clock.now += 4.0
    assert throttle.retry_after_s("ada", "10.0.0.5") == 0
    # The count stays: the next failure doubles the lock again.
    assert throttle.begin("ada", "10.0.0.5").locked_for_s == 8
    assert ACCOUNT_POLICY.lock_s(10_000) == ACCOUNT_POLICY.max_lock_s


def test_guesses_sent_at_once_are_counted_before_any_is_checked() -> None:
    """Fifty guesses in flight together: each is counted as it is let in, so only the free
    ones and the one that starts the lock get their password checked."""
    throttle = LoginThrottle(clock=Clock())
    attempts = [throttle.begin("ada", f"10.0.0.{i}") for i in range(50)]
    let_in = [a for a in attempts if a.retry_after_s == 0]
    assert len(let_in) == ACCOUNT_POLICY.free_failures + 1


def test_guesses_from_many_threads_are_counted_once_each() -> None:
    throttle = LoginThrottle(clock=Clock())
    barrier = threading.Barrier(16)
    let_in: list[bool] = []

    def guess(i: int) -> None:
        barrier.wait()
        let_in.append(throttle.begin("ada", f"10.0.1.{i}").retry_after_s == 0)

    threads = [threading.Thread(target=guess, args=(i,)) for i in range(16)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert let_in.count(True) == ACCOUNT_POLICY.free_failures + 1


def test_a_lock_runs_from_the_wrong_answer_not_from_the_start_of_its_check() -> None:
    clock = Clock()
    throttle = LoginThrottle(clock=clock)
    for _ in range(ACCOUNT_POLICY.free_failures):
        throttle.begin("ada", "10.0.0.5")
    attempt = throttle.begin("ada", "10.0.0.5")
    assert attempt.locked_for_s == 1
    clock.now += 1.5  # a slow password hash
    throttle.failed(attempt)
    assert throttle.retry_after_s("ada", "10.0.0.5") == 1


def test_a_success_clears_the_account_but_not_the_address() -> None:
    clock = Clock()
    throttle = LoginThrottle(clock=clock)
    for _ in range(ACCOUNT_POLICY.free_failures):
        throttle.begin("ada", "10.0.0.5")
    throttle.succeeded(throttle.begin("ada", "10.0.0.5"))
    # The count starts again: the free failures are free again.
    assert throttle.begin("ada", "10.0.0.5").locked_for_s == 0
    assert throttle.begin("ada", "10.0.0.5").account_failures == 2
    # The address kept its failures across the success (a guesser's own account cannot reset
    # them); the successful attempt itself was taken back.
    free = ACCOUNT_POLICY.free_failures
    assert throttle.begin("bob", "10.0.0.5").client_failures == free + 3


def test_a_success_takes_back_the_address_lock_it_started() -> None:
    """The address's 21st attempt starts its lock when let in; if its password is right, the
    lock goes again (the operator at a shared terminal is not locked out by a colleague)."""
    throttle = LoginThrottle(clock=Clock())
    for i in range(CLIENT_POLICY.free_failures):
        throttle.begin(f"user{i}", "10.0.0.5")
    attempt = throttle.begin("ada", "10.0.0.5")
    assert attempt.retry_after_s == 0 and attempt.locked_for_s == 1
    assert throttle.retry_after_s("eve", "10.0.0.5") == 1
    throttle.succeeded(attempt)
    assert throttle.retry_after_s("eve", "10.0.0.5") == 0


def test_an_address_is_locked_across_accounts() -> None:
    throttle = LoginThrottle(clock=Clock())
    for i in range(CLIENT_POLICY.free_failures):
        assert throttle.begin(f"user{i}", "10.0.0.5").locked_for_s == 0
    assert throttle.begin("another", "10.0.0.5").locked_for_s == 1
    assert throttle.retry_after_s("never-tried", "10.0.0.5") == 1
    assert throttle.retry_after_s("never-tried", "10.0.0.6") == 0


def test_a_count_is_forgotten_a_while_after_the_last_failure() -> None:
    clock = Clock()
    throttle = LoginThrottle(clock=clock)
    for _ in range(ACCOUNT_POLICY.free_failures + 1):
        throttle.begin("ada", "10.0.0.5")
    clock.now += ACCOUNT_POLICY.forget_s
    assert throttle.retry_after_s("ada", "10.0.0.5") == 0
    assert throttle.begin("ada", "10.0.0.5").account_failures == 1


def test_the_memory_is_bounded() -> None:
    """Every guessed name and address is a key: the oldest go first beyond the bound."""
    throttle = LoginThrottle(clock=Clock(), max_keys=100)
    for i in range(1000):
        throttle.begin(f"user{i}", f"10.0.{i // 256}.{i % 256}")
    assert throttle.sizes() == (100, 100)


@pytest.mark.parametrize("failures", [0, 5])
def test_the_policy_has_no_lock_within_the_free_failures(failures: int) -> None:
    assert Policy(5, 1.0, 300.0, 900.0).lock_s(failures) == 0.0


@pytest.mark.parametrize(
    ("host", "key"),
    [
        ("10.0.0.5", "10.0.0.5"),
        ("::ffff:10.0.0.5", "10.0.0.5"),
        ("2001:db8:1:2:aaaa::1", "2001:db8:1:2::/64"),
        ("2001:db8:1:2:ffff:ffff:ffff:ffff", "2001:db8:1:2::/64"),
        ("testclient", "testclient"),
    ],
)
def test_an_ipv6_client_is_counted_by_its_64(host: str, key: str) -> None:
    """A host picks any address in its /64: one count for all of them."""
    assert client_key(host) == key
