"""Fixtures for the service: a migrated database and the real app on it.

Every test that uses ``settings`` (and so ``db`` and ``client``) runs twice: on an SQLite file
in tmp_path and, marked ``postgres``, on the PostgreSQL server named by
``POLISHCELL_TEST_POSTGRES_URL`` (emptied before each test). Without that server the PostgreSQL
half is skipped, except in CI, where it fails.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest
from argon2 import PasswordHasher
from fastapi.testclient import TestClient
from sqlalchemy import Engine, text
from sqlalchemy.engine import make_url
from sqlalchemy.pool import NullPool

from app import schema, security
from app.config.settings import Settings, sqlite_url
from app.db import make_engine, session_scope
from app.main import create_app
from app.security import create_user

PASSWORD = "correct horse battery"


POSTGRES_URL_ENV = "POLISHCELL_TEST_POSTGRES_URL"


def postgres_url() -> str:
    """The test server's URL; skips (fails in CI) when there is none."""
    url = os.environ.get(POSTGRES_URL_ENV, "")
    if not url.startswith("postgresql"):
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI must provide PostgreSQL: {POSTGRES_URL_ENV} is not set")
        pytest.skip(f"no PostgreSQL server here: set {POSTGRES_URL_ENV} to run this")
    return url


def empty_postgres(url: str) -> None:
    """Drop everything in the test database's public schema (tables, triggers, functions)."""
    engine = make_engine(url)
    try:
        with engine.begin() as conn:
            conn.execute(text("DROP SCHEMA public CASCADE"))
            conn.execute(text("CREATE SCHEMA public"))
    finally:
        engine.dispose()


@pytest.fixture(scope="session", autouse=True)
def fast_password_hashing() -> Iterator[None]:
    """argon2 at its cheapest: the suite creates and logs in hundreds of users, and the
    production cost (~50 ms a hash, by design) would make that minutes. The hash format and
    the code paths stay the same."""
    saved = security._hasher
    security._hasher = PasswordHasher(time_cost=1, memory_cost=1024, parallelism=1)
    security._dummy_hash.cache_clear()
    yield
    security._hasher = saved
    security._dummy_hash.cache_clear()


def _seed(engine: Engine) -> None:
    """What ``db`` promises: the migrated schema, ada (operator) and root (admin)."""
    schema.upgrade(engine)
    with session_scope(engine) as s:
        create_user(s, "ada", "operator", PASSWORD)
        create_user(s, "root", "admin", PASSWORD)


@pytest.fixture(scope="session")
def sqlite_seed(tmp_path_factory: pytest.TempPathFactory, fast_password_hashing: None) -> Path:
    """A seeded SQLite file, made once; each test gets a copy (migrating per test is slow)."""
    path = tmp_path_factory.mktemp("seed") / "seed.sqlite3"
    engine = make_engine(sqlite_url(path))
    try:
        _seed(engine)
        with engine.connect() as conn:
            conn.exec_driver_sql("PRAGMA wal_checkpoint(TRUNCATE)")
    finally:
        engine.dispose()
    return path


def _admin_engine(url: str) -> Engine:
    return make_engine(url, isolation_level="AUTOCOMMIT", poolclass=NullPool)


def _recreate_database(url: str, name: str, template: str | None = None) -> None:
    engine = _admin_engine(url)
    try:
        with engine.connect() as conn:
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
            source = f' TEMPLATE "{template}"' if template else ""
            conn.execute(text(f'CREATE DATABASE "{name}"{source}'))
    finally:
        engine.dispose()


@pytest.fixture(scope="session")
def postgres_seed(fast_password_hashing: None) -> tuple[str, str]:
    """``(server URL, template database)``: a seeded database, made once; each test gets a
    copy with ``CREATE DATABASE … TEMPLATE`` (a file copy on the server)."""
    url = postgres_url()
    template = f"{make_url(url).database}_seed"
    _recreate_database(url, template)
    engine = make_engine(make_url(url).set(database=template), poolclass=NullPool)
    try:
        _seed(engine)
    finally:
        engine.dispose()
    return url, template


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def backend(request: pytest.FixtureRequest) -> str:
    return str(request.param)


@pytest.fixture
def settings(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, backend: str) -> Settings:
    """Settings on an empty database: an SQLite file not yet created, or an empty PostgreSQL
    database of its own (``<test database>_test``)."""
    for name in (
        "ENVIRONMENT",
        "HOST",
        "PORT",
        "DATA_DIR",
        "DATABASE_URL",
        "SECRET_KEY",
        "CELL_CONFIG",
        "WORKER",
        "REALTIME_PRIORITY",
        "SCENE",
    ):
        monkeypatch.delenv(f"POLISHCELL_{name}", raising=False)
    if backend == "postgres":
        url = postgres_url()
        name = f"{make_url(url).database}_test"
        _recreate_database(url, name)
        target = make_url(url).set(database=name).render_as_string(hide_password=False)
        return Settings(data_dir=tmp_path / "data", database_url=target, worker=False, scene=False)
    return Settings(data_dir=tmp_path / "data", worker=False, scene=False)


@pytest.fixture
def db(settings: Settings, request: pytest.FixtureRequest) -> Iterator[Engine]:
    """The migrated database with users ada (operator) and root (admin), password PASSWORD,
    copied from the session's seed."""
    url = make_url(settings.database_url)
    if url.get_backend_name() == "postgresql":
        server, template = request.getfixturevalue("postgres_seed")
        _recreate_database(server, str(url.database), template)
    else:
        seed: Path = request.getfixturevalue("sqlite_seed")
        target = Path(str(url.database))
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(seed, target)
    engine = make_engine(settings.database_url)
    yield engine
    engine.dispose()


@pytest.fixture
def h(db: Engine) -> dict[str, dict[str, str]]:
    """Bearer headers per role: ada (operator), root (admin), eng (engineer), line (mes)."""
    from tests.app.api_helpers import bearer

    with session_scope(db) as s:
        create_user(s, "eng", "engineer", PASSWORD)
        create_user(s, "line", "mes", PASSWORD)
    users = (("operator", "ada"), ("admin", "root"), ("engineer", "eng"), ("mes", "line"))
    return {role: bearer(db, name) for role, name in users}


@pytest.fixture
def client(settings: Settings, db: Engine) -> Iterator[TestClient]:
    """The app on ``db``, its cell's worker an in-process idle fake (tests/fakes/worker.py)."""
    from tests.fakes.worker import FakeSupervisor

    with TestClient(create_app(settings, supervisor_factory=FakeSupervisor)) as c:
        yield c
