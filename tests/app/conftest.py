"""Fixtures for the service: a migrated SQLite database in tmp_path and the real app on it."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine

from app import db_command
from app.config import Settings
from app.db import make_engine, session_scope
from app.main import create_app
from app.security import create_user

PASSWORD = "correct horse battery"


@pytest.fixture
def settings(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Settings:
    for name in ("ENVIRONMENT", "HOST", "PORT", "DATA_DIR", "DATABASE_URL", "SECRET_KEY"):
        monkeypatch.delenv(f"POLISHCELL_{name}", raising=False)
    return Settings(data_dir=tmp_path / "data")


@pytest.fixture
def db(settings: Settings) -> Iterator[Engine]:
    """The migrated database with users ada (operator) and root (admin), password PASSWORD."""
    engine = make_engine(settings.database_url)
    db_command.upgrade(engine)
    with session_scope(engine) as s:
        create_user(s, "ada", "operator", PASSWORD)
        create_user(s, "root", "admin", PASSWORD)
    yield engine
    engine.dispose()


@pytest.fixture
def client(settings: Settings, db: Engine) -> Iterator[TestClient]:
    with TestClient(create_app(settings)) as c:
        yield c
