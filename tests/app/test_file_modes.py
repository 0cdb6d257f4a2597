"""The SQLite file (it holds password hashes) and the data dir are created for the owner only,
whatever the umask lets through."""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import text

from app.cli.serve import prepare
from app.config.settings import Settings
from app.db import make_engine


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.fixture
def open_umask() -> Iterator[None]:
    """umask 000: without an explicit mode everything would be created readable by all."""
    saved = os.umask(0)
    try:
        yield
    finally:
        os.umask(saved)


def test_the_sqlite_file_and_its_dir_are_the_owners_only(tmp_path: Path, open_umask: None) -> None:
    data = tmp_path / "data"
    db_file = data / "polishcell.sqlite3"
    engine = make_engine(f"sqlite:///{db_file}")
    try:
        with engine.begin() as conn:
            conn.execute(text("CREATE TABLE t (x INTEGER)"))
            conn.execute(text("INSERT INTO t VALUES (1)"))
        with engine.connect() as conn:
            assert conn.execute(text("SELECT x FROM t")).scalar() == 1
            # While a connection is open the WAL and its index exist: the same mode.
            for suffix in ("-wal", "-shm"):
                side = db_file.with_name(db_file.name + suffix)
                assert side.exists(), suffix
                assert _mode(side) == 0o600, suffix
    finally:
        engine.dispose()
    assert _mode(data) == 0o700
    assert _mode(db_file) == 0o600


def test_an_existing_file_keeps_its_mode(tmp_path: Path, open_umask: None) -> None:
    db_file = tmp_path / "chosen.sqlite3"
    db_file.touch(mode=0o640)
    engine = make_engine(f"sqlite:///{db_file}")
    try:
        with engine.connect() as conn:
            conn.execute(text("SELECT 1"))
    finally:
        engine.dispose()
    assert _mode(db_file) == 0o640


def test_serve_creates_the_data_dir_for_the_owner_only(tmp_path: Path, open_umask: None) -> None:
    data = tmp_path / "cell"
    engine = prepare(Settings(data_dir=data, worker=False, scene=False))
    engine.dispose()
    assert _mode(data) == 0o700
    assert _mode(data / "polishcell.sqlite3") == 0o600
