"""How many passwords a guesser gets through the login throttle, what a refused login costs,
and how much memory the throttle's tables take at their bound.

    .venv/bin/python benchmarks/bench_login.py

1. The shipped policy on a simulated clock: a guesser that retries the moment ``Retry-After``
   allows, at one account, and at many accounts from one address. Guesses checked within
   12 s, 1 h and 24 h.
2. The real app (in process, SQLite in a temporary dir, argon2 at its production cost): the
   issue's 50 wrong passwords back to back, then the right one; the time per answer.
3. The throttle's tables filled to their bound (10,000 accounts, 10,000 addresses): the
   memory they hold (tracemalloc).
"""

from __future__ import annotations

import statistics
import tempfile
import time
import tracemalloc
from pathlib import Path

from app.api.login_throttle import MAX_KEYS, LoginThrottle

PASSWORD = "bench-password-not-secret"
HORIZONS_S = (("12 s", 12.0), ("1 h", 3600.0), ("24 h", 86400.0))


class SimClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def guesses_within(horizon_s: float, accounts: int) -> int:
    """Wrong passwords checked (not refused) for a guesser that waits out every lock; with
    ``accounts`` > 1 it sprays them from one address, one guess per account in turn."""
    clock = SimClock()
    throttle = LoginThrottle(clock=clock)
    checked = 0
    turn = 0
    while clock.now < horizon_s:
        account = f"user{turn % accounts}"
        wait = throttle.retry_after_s(account, "10.0.0.66")
        if wait > 0:
            clock.now += wait
            continue
        attempt = throttle.begin(account, "10.0.0.66")
        checked += 1
        turn += 1
        clock.now += 0.05  # one argon2 verification, about
        throttle.failed(attempt)
    return checked


def policy_table() -> None:
    print("| guesser | " + " | ".join(h for h, _ in HORIZONS_S) + " |")
    print("|---|" + "---|" * len(HORIZONS_S))
    for label, accounts in (("one account, one address", 1), ("1,000 accounts, one address", 1000)):
        counts = [guesses_within(h, accounts) for _, h in HORIZONS_S]
        print(f"| {label} | " + " | ".join(f"{c:,}" for c in counts) + " |")


def served_run() -> None:
    from fastapi.testclient import TestClient

    from app.cli.serve import prepare
    from app.config.settings import Settings
    from app.db import session_scope
    from app.main import API_PREFIX, create_app
    from app.security import create_user

    login = f"{API_PREFIX}/auth/login"
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(data_dir=Path(tmp) / "data", worker=False, scene=False)
        engine = prepare(settings)
        with session_scope(engine) as s:
            create_user(s, "ada", "operator", PASSWORD)
        engine.dispose()
        with TestClient(create_app(settings)) as client:
            times: dict[int, list[float]] = {}
            started = time.perf_counter()
            for i in range(50):
                t0 = time.perf_counter()
                r = client.post(login, json={"username": "ada", "password": f"wrong {i}"})
                times.setdefault(r.status_code, []).append(time.perf_counter() - t0)
            elapsed = time.perf_counter() - started
            r = client.post(login, json={"username": "ada", "password": PASSWORD})
            print()
            print(
                f"50 wrong passwords in {elapsed:.2f} s, then the right one: HTTP {r.status_code}"
                f", Retry-After {r.headers.get('retry-after', '–')} s"
            )
            print()
            print("| answer | count | median ms | max ms |")
            print("|---|---|---|---|")
            for status, values in sorted(times.items()):
                ms = [v * 1000 for v in values]
                print(f"| {status} | {len(ms)} | {statistics.median(ms):.1f} | {max(ms):.1f} |")


def memory_table() -> None:
    throttle = LoginThrottle(clock=SimClock())
    tracemalloc.start()
    before = tracemalloc.take_snapshot()
    for i in range(3 * MAX_KEYS):
        throttle.begin(f"guessed-user-{i:08d}", f"10.{i // 65536 % 256}.{i // 256 % 256}.{i % 256}")
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    held = sum(s.size_diff for s in after.compare_to(before, "filename"))
    accounts, clients = throttle.sizes()
    print()
    print("| failures sent | accounts kept | addresses kept | memory held |")
    print("|---|---|---|---|")
    print(f"| {3 * MAX_KEYS:,} | {accounts:,} | {clients:,} | {held / 2**20:.1f} MiB |")


if __name__ == "__main__":
    policy_table()
    served_run()
    memory_table()
