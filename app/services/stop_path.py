"""What a stop needs besides the worker: its own database reads, and its audit rows after.

A stop (``POST /cell/stop``, ``/jobs/{id}/stop``, ``/jobs/{id}/abort``) reaches the worker
before any database work (:meth:`app.services.cell.CellRuntime.stop_now`). Two things may
still touch the database, and neither may wait behind ordinary requests:

- :class:`StopReads`: a credential that is not cached, and the error answers of a job stop
  (no such job, not running: 404/409), are read on two threads and an engine of their own,
  never the request threadpool, the shared pool or the writer queue. Reads only: on SQLite a
  reader does not wait for the writer (WAL), on PostgreSQL never.
- :class:`StopRecorder`: the audit row (and the credential's last-use time) follow on a thread
  of its own, after the answer. It waits (up to 2 s) for the worker's answer, so the row says
  whether and how fast the worker applied the stop, then writes, and retries a busy database
  for up to :data:`RETRY_FOR_S`; :meth:`StopRecorder.close` writes what is still queued before
  the service exits. The job bookkeeping the worker's events bring (a phase, a job's end and
  metrics) goes through the same thread, in order (:meth:`StopRecorder.later`), so a database
  locked past its busy timeout delays a stopped job's state but never loses it, and never holds
  up the event pump that hears the worker's answers.
"""

from __future__ import annotations

import asyncio
import logging
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any, TypeVar

from sqlalchemy import Engine
from sqlalchemy.exc import DBAPIError
from sqlalchemy.orm import Session

from app.db import WRITE_OPTION, make_engine, session_scope
from app.models import User
from app.security import touch_later
from app.services.common import audit
from app.worker.commands import Acknowledged, CommandRefused, Event

__all__ = ["RETRY_FOR_S", "StopReads", "StopRecord", "StopRecorder", "worker_answer"]

log = logging.getLogger("polishcell.stop")

T = TypeVar("T")

#: Threads (and connections) of the stop path's reads: a stop and a cache miss at once.
READ_THREADS = 2
#: Audit rows waiting to be written; past this a stop still reaches the worker, and the row
#: that cannot be queued is logged in full instead (a flood of stops while the database is
#: locked for minutes).
MAX_PENDING = 10_000
#: How long a row is retried against a busy or unreachable database before it is logged.
RETRY_FOR_S = 300.0
#: How long the recorder waits for the worker's answer before it writes the row without it.
ANSWER_WAIT_S = 2.0


class StopReads:
    """Reads for the stop path on their own threads and engine (module docstring)."""

    def __init__(self, engine: Engine) -> None:
        self.engine = make_engine(engine.url, pool_size=READ_THREADS, max_overflow=0)
        self._executor = ThreadPoolExecutor(READ_THREADS, thread_name_prefix="stop-read")

    async def run(self, fn: Callable[..., T], *args: Any) -> T:
        """``fn(session, *args)`` in a read-only session on a stop thread."""
        loop = asyncio.get_running_loop()
        return await loop.run_in_executor(self._executor, self._call, fn, args)

    def _call(self, fn: Callable[..., T], args: tuple[Any, ...]) -> T:
        with Session(self.engine) as session:
            try:
                return fn(session, *args)
            finally:
                session.rollback()

    def close(self) -> None:
        self._executor.shutdown(wait=True, cancel_futures=True)
        self.engine.dispose()


@dataclass
class StopRecord:
    """One stop's audit row, as the recorder writes it once the worker answered."""

    actor: User
    action: str
    object_type: str
    object_id: object
    after: dict[str, Any]
    answer: Future[Event] | None
    arrival_ns: int
    touches: list[Any] = field(default_factory=list)


def worker_answer(answer: Event | None, arrival_ns: int, period_s: float) -> dict[str, Any]:
    """The worker's answer to a stop as the audit row and the live feed say it."""
    if isinstance(answer, Acknowledged):
        delay_s = answer.t - arrival_ns / 1e9
        return {
            "applied": True,
            "applied_after_ms": round(delay_s * 1e3, 3),
            "applied_after_periods": round(delay_s / period_s, 3),
        }
    if isinstance(answer, CommandRefused):
        return {"applied": False, "refused": answer.reason}
    return {"applied": False, "refused": f"no answer from the worker within {ANSWER_WAIT_S:g} s"}


_Item = StopRecord | tuple[str, Callable[[], None]]


class StopRecorder:
    """Writes stops' audit rows on a thread of its own (module docstring)."""

    def __init__(self, engine: Engine, period_s: float) -> None:
        self._engine = engine.execution_options(**{WRITE_OPTION: True})
        self._period_s = period_s
        self._queue: queue.Queue[_Item | None] = queue.Queue(MAX_PENDING)
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self.written = 0
        self.lost = 0

    def record(self, rec: StopRecord) -> None:
        """Queue ``rec`` (never blocks); the thread starts with the first."""
        self._put(rec, _describe(rec))

    def later(self, what: str, write: Callable[[], None]) -> None:
        """Queue ``write()`` (a transaction of its own), run in order with the audit rows and
        retried like them while the database is busy."""
        self._put((what, write), what)

    def _put(self, item: _Item, what: str) -> None:
        with self._lock:
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="stop-audit", daemon=True)
                self._thread.start()
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.lost += 1
            log.error("stop bookkeeping queue full: not written: %s", what)

    def close(self, timeout_s: float = 10.0) -> None:
        """Write everything queued (up to ``timeout_s``), then end the thread."""
        with self._lock:
            thread = self._thread
        if thread is None:
            return
        self._queue.put(None)
        thread.join(timeout_s)
        if thread.is_alive():
            log.error("stop audit rows still unwritten after %g s", timeout_s)

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            try:
                if isinstance(item, StopRecord):
                    self._write(item)
                else:
                    self._retrying(*item)
            except Exception:  # the thread must outlive any one row
                log.exception("stop bookkeeping failed: %s", item)

    def _retrying(self, what: str, write: Callable[[], None]) -> bool:
        """``write()`` until it commits, retried while the database is busy or unreachable
        (up to :data:`RETRY_FOR_S`); False if it never did."""
        deadline = time.monotonic() + RETRY_FOR_S
        pause = 0.05
        while True:
            try:
                write()
                return True
            except DBAPIError as e:
                if time.monotonic() > deadline:
                    log.error("not written (%s): %s", e.orig, what)
                    return False
                time.sleep(pause)
                pause = min(pause * 2, 1.0)

    def _write(self, rec: StopRecord) -> None:
        answer: Event | None = None
        if rec.answer is not None:
            try:
                answer = rec.answer.result(ANSWER_WAIT_S)
            except (FutureTimeout, Exception):  # timed out, or the worker died: no answer
                answer = None
        after = dict(rec.after)
        after["worker"] = worker_answer(answer, rec.arrival_ns, self._period_s)

        def write() -> None:
            with session_scope(self._engine) as session:
                audit(session, rec.actor, rec.action, rec.object_type, rec.object_id, None, after)

        if not self._retrying(f"stop audit row {_describe(rec)}", write):
            return
        self.written += 1
        if rec.touches:
            touch_later(self._engine, SimpleNamespace(state=SimpleNamespace(touches=rec.touches)))


def _describe(rec: StopRecord) -> str:
    return (
        f"{rec.action} {rec.object_type} {rec.object_id} by {rec.actor.username} "
        f"(user {rec.actor.id}) {rec.after}"
    )
