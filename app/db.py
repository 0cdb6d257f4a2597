"""Database engine and sessions: SQLite (the default, one file under the data dir) or PostgreSQL.

Every SQLite connection runs with write-ahead logging, enforced foreign keys, a 5 s busy timeout
and ``synchronous=FULL`` (a committed job record survives a power cut of the cell PC). A write
transaction begins ``BEGIN IMMEDIATE``, after this process's earlier writers (:class:`WriterTurn`).
"""

from __future__ import annotations

import os
import sqlite3
import threading
import weakref
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import lru_cache
from pathlib import Path
from typing import Any

from sqlalchemy import Connection, Engine, create_engine, event, exc
from sqlalchemy.engine import URL, make_url
from sqlalchemy.orm import Session, sessionmaker

from app.config.settings import get_settings

BUSY_TIMEOUT_MS = 5000
SQLITE_PRAGMAS = (
    ("journal_mode", "WAL"),
    ("foreign_keys", "ON"),
    ("busy_timeout", str(BUSY_TIMEOUT_MS)),
    ("synchronous", "FULL"),
)


#: Execution option naming a write transaction: on SQLite it begins with ``BEGIN IMMEDIATE``.
WRITE_OPTION = "polishcell_write"
#: Connections kept per engine. More than the requests the API lets in at once
#: (:data:`app.api.concurrency.MAX_IN_FLIGHT`), so a request that has a thread always finds a
#: connection: a request can hold one between its threadpool steps without holding a thread.
POOL_SIZE = 24
POOL_OVERFLOW = 8


def _set_sqlite_pragmas(dbapi_connection: Any, _record: Any) -> None:
    # pysqlite's own transaction handling begins lazily, at the first write, so a request that
    # reads and then writes upgrades its lock half-way and can fail with "database is locked"
    # instead of waiting. SQLAlchemy emits BEGIN itself instead (_begin), in the mode it needs.
    dbapi_connection.isolation_level = None
    cursor = dbapi_connection.cursor()
    try:
        for name, value in SQLITE_PRAGMAS:
            cursor.execute(f"PRAGMA {name}={value}")
    finally:
        cursor.close()


class WriterTurn:
    """One SQLite write transaction at a time in this process, waited for on a lock.

    SQLite lets one writer in; the others wait in its busy handler, which polls by sleeping
    1, 2, 5, 10 … ms: a writer that finds the lock taken waits at least a millisecond, and
    usually until the next poll well after the lock came free. Queued on a Python lock
    instead, the next writer starts the moment the last one commits. Writers in other
    processes (the worker's telemetry) still meet in SQLite's busy handler, as before.

    Held from ``BEGIN IMMEDIATE`` to the DBAPI commit or rollback of that connection (the pool
    rolls back every connection it takes back, so a leaked transaction releases it too).
    """

    def __init__(self, timeout_s: float) -> None:
        self._lock = threading.Lock()
        self._owner: Any = None
        self.timeout_s = timeout_s

    def begin(self, conn: Connection) -> None:
        dbapi = _raw(conn.connection)
        if not self._lock.acquire(timeout=self.timeout_s):
            # What SQLite's busy timeout would have raised after as long.
            raise exc.OperationalError(
                "BEGIN IMMEDIATE", None, sqlite3.OperationalError("database is locked")
            )
        self._owner = dbapi
        try:
            conn.exec_driver_sql("BEGIN IMMEDIATE")
        except BaseException:
            self.end(dbapi)
            raise

    @property
    def held(self) -> bool:
        return self._lock.locked()

    def end(self, connection: Any) -> None:
        dbapi = _raw(connection)
        if dbapi is not None and self._owner is dbapi:
            self._owner = None
            self._lock.release()

    def wrap(self, engine: Engine) -> None:
        """Give the turn back wherever the engine's transactions end: the DBAPI commit, the
        rollback (also the pool's reset of a returned connection) and the close (an
        invalidated connection). Per engine: its dialect instance is its own."""
        dialect = engine.dialect
        for name in ("do_commit", "do_rollback", "do_close"):
            setattr(dialect, name, self._ending(getattr(dialect, name)))

    def _ending(self, end_transaction: Callable[[Any], None]) -> Callable[[Any], None]:
        def wrapper(connection: Any) -> None:
            try:
                end_transaction(connection)
            finally:
                self.end(connection)

        return wrapper


#: Each SQLite engine's writer turn (:func:`writer_turn`), by its dialect: an engine and its
#: ``execution_options`` copies share that.
_TURNS: weakref.WeakKeyDictionary[Any, WriterTurn] = weakref.WeakKeyDictionary()


def writer_turn(engine: Engine) -> WriterTurn | None:
    """The in-process write lock of a SQLite engine (None for other databases)."""
    return _TURNS.get(engine.dialect)


def _raw(connection: Any) -> Any:
    # The dialect is handed the pool's proxy (commit, reset) or the DBAPI connection (close).
    return getattr(connection, "dbapi_connection", connection)


def _begin_with(turn: WriterTurn) -> Callable[[Connection], None]:
    def _begin(conn: Connection) -> None:
        """BEGIN IMMEDIATE for a write transaction (the write lock up front, after this
        process's earlier writers), a deferred BEGIN for everything else."""
        if conn.get_execution_options().get(WRITE_OPTION, False):
            turn.begin(conn)
        else:
            conn.exec_driver_sql("BEGIN")

    return _begin


def _sqlite_file(url: URL) -> Path | None:
    database = url.database
    if not database or database == ":memory:" or database.startswith("file:"):
        return None
    return Path(database)


#: Modes of what the service creates under its data dir: the SQLite file holds the password
#: hashes and the sessions, so only the service's user may read it.
PRIVATE_DIR_MODE = 0o700
PRIVATE_FILE_MODE = 0o600


def private_dir(path: Path) -> None:
    """Create ``path`` (and its parents) if missing, the last readable by the owner only; an
    existing directory keeps its mode (someone chose it)."""
    path.mkdir(mode=PRIVATE_DIR_MODE, parents=True, exist_ok=True)


def _private_sqlite_file(path: Path) -> None:
    """Create the database file empty with mode 0600 before SQLite opens it (an empty file is
    an empty database): SQLite would create it 0644, and it gives its ``-wal`` and ``-shm``
    files the database file's mode. An existing file is left as it is."""
    private_dir(path.parent)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, PRIVATE_FILE_MODE)
    except FileExistsError:
        return
    os.close(fd)


def make_engine(url: str | URL, **kwargs: Any) -> Engine:
    """An engine for ``url``; raises :class:`sqlalchemy.exc.ArgumentError` for a malformed URL."""
    parsed = make_url(url)
    backend = parsed.get_backend_name()
    if backend == "sqlite":
        path = _sqlite_file(parsed)
        if path is not None:
            _private_sqlite_file(path)
        if parsed.database not in (None, "", ":memory:") and "poolclass" not in kwargs:
            kwargs.setdefault("pool_size", POOL_SIZE)
            kwargs.setdefault("max_overflow", POOL_OVERFLOW)
        engine = create_engine(parsed, **kwargs)
        event.listen(engine, "connect", _set_sqlite_pragmas)
        turn = WriterTurn(BUSY_TIMEOUT_MS / 1000.0)
        turn.wrap(engine)
        _TURNS[engine.dialect] = turn
        event.listen(engine, "begin", _begin_with(turn))
        return engine
    if backend == "postgresql":
        kwargs.setdefault("pool_pre_ping", True)
        if "poolclass" not in kwargs:
            kwargs.setdefault("pool_size", POOL_SIZE)
            kwargs.setdefault("max_overflow", POOL_OVERFLOW)
    return create_engine(parsed, **kwargs)


@lru_cache(maxsize=1)
def get_engine() -> Engine:
    """The process's engine on ``Settings.database_url``."""
    return make_engine(get_settings().database_url)


# Unbound: session_scope binds each session to the engine it is given (or the process's engine).
SessionLocal: sessionmaker[Session] = sessionmaker(expire_on_commit=False)


@contextmanager
def session_scope(engine: Engine | None = None) -> Iterator[Session]:
    """A session that commits when the block ends and rolls back if it raises."""
    session = SessionLocal(bind=engine if engine is not None else get_engine())
    try:
        yield session
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()
