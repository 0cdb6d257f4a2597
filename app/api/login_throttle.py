"""Failed logins, counted per account and per client address, with an increasing back-off.

A few wrong passwords are free (a typo); after that each further failure locks the account (or
the address) for twice as long as the last, up to :attr:`Policy.max_lock_s`. During a lock
every attempt is refused before its password is looked at, the right one too: otherwise a
guesser would learn the password the moment it comes up. An attempt counts as a failure from
the moment it is let in (:meth:`LoginThrottle.begin`), before its password is checked: fifty
guesses sent at once would otherwise all pass the gate while the first is still hashing. A
successful login takes its own count back and clears its account's; an address's earlier
failures stay, or a guesser with one account of its own could reset them between guesses. A
count is forgotten :attr:`Policy.forget_s` after its last failure.

Why not a library: the rate limiters at hand (``limits``, ``pyrate-limiter``) count requests
in fixed or moving windows; neither has a back-off that grows with each failure nor a reset
on success, so both would be this class's bookkeeping again with a second store beside it.

The state lives in this process (a restart forgets it, as it forgets sessions in the cache)
and is bounded: each table keeps at most :data:`MAX_KEYS` keys, the one that failed longest
ago goes first.
"""

from __future__ import annotations

import ipaddress
import math
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

#: Keys kept per table (accounts, addresses): a few hundred bytes each.
MAX_KEYS = 10_000
#: An IPv6 client is counted by its /64: one host is given a whole /64 and picks any address
#: in it, so counting single addresses would give it 2⁶⁴ fresh counts.
IPV6_PREFIX = 64
_APP_LOCK = threading.Lock()


@dataclass(frozen=True, slots=True)
class Policy:
    """How many failures are free, and the lock after each one beyond that (seconds)."""

    free_failures: int
    first_lock_s: float
    max_lock_s: float
    forget_s: float

    def lock_s(self, failures: int) -> float:
        """The lock after the ``failures``-th failure in a row (0: none)."""
        beyond = failures - self.free_failures
        if beyond <= 0:
            return 0.0
        # min() before the power would overflow: 2**1100 is not a float.
        doublings = min(beyond - 1, 64)
        return float(min(self.first_lock_s * 2.0**doublings, self.max_lock_s))


#: An operator may mistype a few times; the sixth failure in a row locks for 1 s, then 2, 4 …
ACCOUNT_POLICY = Policy(free_failures=5, first_lock_s=1.0, max_lock_s=300.0, forget_s=900.0)
#: One address may try more accounts (a shared terminal), but not without end.
CLIENT_POLICY = Policy(free_failures=20, first_lock_s=1.0, max_lock_s=300.0, forget_s=900.0)


@dataclass(slots=True)
class _Count:
    failures: int
    last_failure: float
    locked_until: float


class _Table:
    """Key → failures in a row, the least recently failed first out."""

    def __init__(self, policy: Policy, max_keys: int) -> None:
        self.policy = policy
        self.max_keys = max_keys
        self._counts: OrderedDict[str, _Count] = OrderedDict()

    def __len__(self) -> int:
        return len(self._counts)

    def _live(self, key: str, now: float) -> _Count | None:
        count = self._counts.get(key)
        unlocked = count is not None and now >= count.locked_until
        if unlocked and count is not None and now - count.last_failure >= self.policy.forget_s:
            del self._counts[key]
            return None
        return count

    def wait_s(self, key: str, now: float) -> float:
        count = self._live(key, now)
        return 0.0 if count is None else max(0.0, count.locked_until - now)

    def fail(self, key: str, now: float) -> tuple[int, float, float, float]:
        """Count a failure; returns the failures in a row, the lock it starts (s), and the
        lock's end before and after (for :meth:`undo`)."""
        count = self._live(key, now)
        if count is None:
            count = self._counts[key] = _Count(0, now, now)
        before = count.locked_until
        count.failures += 1
        count.last_failure = now
        lock = self.policy.lock_s(count.failures)
        count.locked_until = max(count.locked_until, now + lock)
        self._counts.move_to_end(key)
        while len(self._counts) > self.max_keys:
            self._counts.popitem(last=False)
        return count.failures, lock, before, count.locked_until

    def undo(self, key: str, before: float, after: float) -> None:
        """Take back one failure, and the lock it started unless a later one moved it."""
        count = self._counts.get(key)
        if count is None:
            return
        count.failures = max(0, count.failures - 1)
        if count.locked_until == after:
            count.locked_until = before

    def hold(self, key: str, until: float) -> None:
        """Keep ``key`` locked at least until ``until``."""
        count = self._counts.get(key)
        if count is not None:
            count.locked_until = max(count.locked_until, until)

    def clear(self, key: str) -> None:
        self._counts.pop(key, None)


@dataclass(frozen=True, slots=True)
class Attempt:
    """One login let in or refused, as counted: for the answer and the audit row.

    ``retry_after_s`` > 0: refused (locked), nothing counted; else the attempt is counted as a
    failure until :meth:`LoginThrottle.succeeded` takes it back.
    """

    account: str
    client: str
    retry_after_s: int
    account_failures: int = 0
    client_failures: int = 0
    locked_for_s: float = 0.0
    account_lock_s: float = 0.0
    client_lock_s: float = 0.0
    client_lock: tuple[float, float] = (0.0, 0.0)


class LoginThrottle:
    """Failed logins per account and per client address (thread-safe: logins run in the
    threadpool). ``clock`` is monotonic seconds."""

    def __init__(
        self,
        *,
        account: Policy = ACCOUNT_POLICY,
        client: Policy = CLIENT_POLICY,
        max_keys: int = MAX_KEYS,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._accounts = _Table(account, max_keys)
        self._clients = _Table(client, max_keys)
        self._clock = clock
        self._lock = threading.Lock()

    def sizes(self) -> tuple[int, int]:
        """Accounts and addresses kept."""
        with self._lock:
            return len(self._accounts), len(self._clients)

    def retry_after_s(self, account: str, client: str) -> int:
        """Whole seconds until ``account`` from ``client`` may try again (0: now)."""
        with self._lock:
            return self._wait_s(account, client, self._clock())

    def _wait_s(self, account: str, client: str, now: float) -> int:
        wait = max(self._accounts.wait_s(account, now), self._clients.wait_s(client, now))
        return math.ceil(wait)

    def begin(self, account: str, client: str) -> Attempt:
        """Let an attempt in (counted as a failure at once) or refuse it (locked)."""
        with self._lock:
            now = self._clock()
            wait_s = self._wait_s(account, client, now)
            if wait_s > 0:
                return Attempt(account, client, wait_s)
            account_failures, account_lock, _, _ = self._accounts.fail(account, now)
            client_failures, client_lock, before, after = self._clients.fail(client, now)
        return Attempt(
            account,
            client,
            0,
            account_failures,
            client_failures,
            max(account_lock, client_lock),
            account_lock,
            client_lock,
            (before, after),
        )

    def failed(self, attempt: Attempt) -> None:
        """The attempt's password was wrong: the lock it started runs from now, not from when
        it was let in (a slow hash would otherwise use the lock up before the answer)."""
        with self._lock:
            now = self._clock()
            if attempt.account_lock_s > 0:
                self._accounts.hold(attempt.account, now + attempt.account_lock_s)
            if attempt.client_lock_s > 0:
                self._clients.hold(attempt.client, now + attempt.client_lock_s)

    def succeeded(self, attempt: Attempt) -> None:
        """The attempt's password was right: clear its account, take its count back from the
        address (the address's earlier failures stay)."""
        with self._lock:
            self._accounts.clear(attempt.account)
            self._clients.undo(attempt.client, *attempt.client_lock)


def client_key(host: str) -> str:
    """The address a client is counted under: an IPv4 address (also an IPv4-mapped IPv6 one)
    as it is, an IPv6 address by its /64, anything else (a test client's name) as given."""
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        return host
    if isinstance(address, ipaddress.IPv6Address):
        if address.ipv4_mapped is not None:
            return str(address.ipv4_mapped)
        return str(ipaddress.ip_network(f"{address}/{IPV6_PREFIX}", strict=False))
    return str(address)


def login_throttle(app: Any) -> LoginThrottle:
    """The app's throttle (``app.state.login_throttle``), made on first use."""
    throttle: LoginThrottle | None = getattr(app.state, "login_throttle", None)
    if throttle is None:
        with _APP_LOCK:
            throttle = getattr(app.state, "login_throttle", None)
            if throttle is None:
                throttle = app.state.login_throttle = LoginThrottle()
    return throttle
