"""The database: migrations equal the models and go down again, SQLite pragmas, constraints,
the append-only audit log and ``polishcell db``."""

from __future__ import annotations

import sqlite3
import threading
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import Engine, inspect, select, text
from sqlalchemy.exc import DBAPIError, IntegrityError
from sqlalchemy.orm import Session

from app import schema
from app.cli import main as cli
from app.db import WRITE_OPTION, make_engine, session_scope, writer_turn
from app.models import (
    AuditLog,
    Base,
    Job,
    JobTransition,
    Recipe,
    RecipeVersion,
    TaughtPath,
    User,
    Waypoint,
)
from tests.app.conftest import empty_postgres, postgres_url

HEAD = "0004"


def _url(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'data' / 'polishcell.sqlite3'}"


@pytest.fixture
def engine(tmp_path: Path) -> Iterator[Engine]:
    eng = make_engine(_url(tmp_path))
    yield eng
    eng.dispose()


@pytest.fixture
def migrated(engine: Engine) -> Engine:
    assert schema.upgrade(engine) == HEAD
    return engine


def _tables(engine: Engine) -> set[str]:
    with engine.connect() as conn:
        return set(inspect(conn).get_table_names())


def _schema_diff(engine: Engine) -> list[Any]:
    with engine.connect() as conn:
        ctx = MigrationContext.configure(conn, opts={"compare_type": True})
        return list(compare_metadata(ctx, Base.metadata))


# --- migrations -------------------------------------------------------------------------------


def test_migrated_schema_equals_the_models(migrated: Engine) -> None:
    assert _schema_diff(migrated) == []


def test_schema_diff_sees_a_difference(migrated: Engine) -> None:
    """The comparison can fail: drop an index the models declare and it reports it."""
    with migrated.begin() as conn:
        conn.execute(text("DROP INDEX ix_jobs_state"))
    assert any(d[0] == "add_index" for d in _schema_diff(migrated))


def test_every_migration_downgrades(migrated: Engine) -> None:
    assert _tables(migrated) >= {t.name for t in Base.metadata.sorted_tables}
    assert schema.downgrade(migrated, "base") is None
    assert _tables(migrated) == {"alembic_version"}
    with migrated.connect() as conn:
        triggers = conn.execute(text("SELECT name FROM sqlite_master WHERE type='trigger'"))
        assert triggers.all() == []
    assert schema.upgrade(migrated) == HEAD
    assert _schema_diff(migrated) == []


def test_upgrading_0001_data_keeps_every_reference(engine: Engine) -> None:
    """SQLite copies a table to alter it; the copy must not cascade into referencing rows."""
    assert schema.upgrade(engine, "0001") == "0001"
    with engine.begin() as conn:
        conn.execute(
            text(
                "INSERT INTO workpieces (id, name, mesh_sha256, original_filename, format, units,"
                " size_bytes, pose_x_mm, pose_y_mm, pose_z_mm, pose_rx_rad, pose_ry_rad,"
                " pose_rz_rad, created_at) VALUES (1, 'w', 'ab', 'w.stl', 'stl', 'mm', 3,"
                " 0, 0, 0, 0, 0, 0, '2026-01-01')"
            )
        )
        conn.execute(
            text(
                "INSERT INTO paths (id, name, workpiece_id, created_at, updated_at, version)"
                " VALUES (1, 'p', 1, '2026-01-01', '2026-01-01', 1)"
            )
        )
        conn.execute(text("INSERT INTO recipes (id, name, created_at) VALUES (1, 'r', '2026')"))
        conn.execute(
            text(
                "INSERT INTO recipe_versions (id, recipe_id, version, force_n, t_acc_s, t_dec_s,"
                " abrasive_grit, air_pressure_bar, tool_speed_rpm, controller,"
                " controller_gains, ke_nominal_n_per_m, approach_speed_mm_per_s,"
                " contact_threshold_n, force_ramp_s, retract_mm, passes, locked, created_at)"
                " VALUES (1, 1, 1, 20, 1, 1, 240, 3, 8000, 'abbifc', '{}', 5000, 10, 2, 1, 20,"
                " 1, 1, '2026')"
            )
        )
        conn.execute(
            text(
                "INSERT INTO jobs (id, path_id, recipe_version_id, state, created_at)"
                " VALUES (1, 1, 1, 'done', '2026')"
            )
        )
        conn.execute(
            text(
                "INSERT INTO job_transitions (job_id, from_state, to_state, at)"
                " VALUES (1, NULL, 'draft', '2026')"
            )
        )
    assert schema.upgrade(engine) == HEAD
    with engine.connect() as conn:
        assert conn.execute(text("SELECT workpiece_id FROM paths")).scalar_one() == 1
        assert conn.execute(text("SELECT count(*) FROM job_transitions")).scalar_one() == 1
        assert conn.execute(text("SELECT path_version, cell FROM jobs")).one() == (1, "sim")
        assert conn.execute(text("PRAGMA foreign_keys")).scalar_one() == 1
    assert _schema_diff(engine) == []


def test_engine_creates_the_data_dir(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'a' / 'b' / 'c.sqlite3'}"
    eng = make_engine(url)
    try:
        with eng.connect():
            pass
    finally:
        eng.dispose()
    assert (tmp_path / "a" / "b" / "c.sqlite3").is_file()


def test_sqlite_pragmas_on_a_new_connection(engine: Engine) -> None:
    with engine.connect() as conn:
        pragma = {
            name: conn.exec_driver_sql(f"PRAGMA {name}").scalar()
            for name in ("journal_mode", "foreign_keys", "synchronous", "busy_timeout")
        }
    assert pragma == {
        "journal_mode": "wal",
        "foreign_keys": 1,
        "synchronous": 2,
        "busy_timeout": 5000,
    }


# --- constraints ------------------------------------------------------------------------------


def _user(name: str = "ada", role: str = "operator") -> User:
    return User(username=name, role=role, password_hash="x")


def _path(session: Session, n_waypoints: int = 0) -> TaughtPath:
    path = TaughtPath(name="blade")
    for i in range(n_waypoints):
        path.waypoints.append(
            Waypoint(index=i, x=1.0 * i, y=0.0, z=0.0, rx=0.0, ry=3.14, rz=0.0, source="typed")
        )
    session.add(path)
    session.flush()
    return path


def _recipe_version(session: Session) -> RecipeVersion:
    rv = RecipeVersion(
        recipe=Recipe(name="P240 finish"),
        version=1,
        force_n=10.0,
        v_max_mm_per_s=50.0,
        t_acc_s=1.0,
        t_dec_s=1.0,
        abrasive_grit=240,
        air_pressure_bar=4.0,
        tool_speed_rpm=6000.0,
        controller="polishcell",
        controller_gains={"kp": 0.002, "ki": 0.0},
        ke_nominal_n_per_m=5000.0,
        approach_speed_mm_per_s=5.0,
        contact_threshold_n=2.0,
        force_ramp_s=0.5,
        retract_mm=20.0,
    )
    session.add(rv)
    session.flush()
    return rv


def test_rows_round_trip_with_aware_utc_timestamps_and_json(migrated: Engine) -> None:
    with session_scope(migrated) as s:
        rv = _recipe_version(s)
        job = Job(
            path_id=_path(s, 3).id,
            path_version=1,
            waypoints=[[0.0] * 6],
            plan_options={},
            recipe_version_id=rv.id,
            metrics={"rms": 0.1},
        )
        job.transitions.append(JobTransition(from_state=None, to_state="draft"))
        s.add(job)
    with session_scope(migrated) as s:
        job = s.scalars(select(Job)).one()
        assert job.state == "draft"
        assert job.metrics == {"rms": 0.1}
        assert job.created_at.tzinfo is not None
        assert job.created_at.utcoffset().total_seconds() == 0  # type: ignore[union-attr]
        assert [w.index for w in s.get_one(TaughtPath, job.path_id).waypoints] == [0, 1, 2]
        assert s.scalars(select(RecipeVersion)).one().controller_gains["kp"] == 0.002


def test_path_version_increments_on_update(migrated: Engine) -> None:
    with session_scope(migrated) as s:
        path = _path(s)
        assert path.version == 1
        path.name = "blade, rev B"
        s.flush()
        assert path.version == 2


def test_duplicate_username_is_refused(migrated: Engine) -> None:
    with pytest.raises(IntegrityError, match="UNIQUE"), session_scope(migrated) as s:
        s.add_all([_user("ada"), _user("ada", "admin")])


def test_bad_role_is_refused(migrated: Engine) -> None:
    with pytest.raises(IntegrityError, match="ck_users_role"), session_scope(migrated) as s:
        s.add(_user(role="root"))


def test_duplicate_waypoint_index_in_a_path_is_refused(migrated: Engine) -> None:
    with session_scope(migrated) as s:
        other = _path(s, 2)
        path = _path(s, 2)
    with session_scope(migrated) as s:
        # The same index in another path is fine.
        s.add(Waypoint(path_id=other.id, index=2, x=0, y=0, z=0, rx=0, ry=0, rz=0, source="typed"))
    with pytest.raises(IntegrityError, match="UNIQUE"), session_scope(migrated) as s:
        s.add(Waypoint(path_id=path.id, index=1, x=0, y=0, z=0, rx=0, ry=0, rz=0, source="typed"))


def test_bad_waypoint_source_is_refused(migrated: Engine) -> None:
    with session_scope(migrated) as s:
        path = _path(s)
    with pytest.raises(IntegrityError, match="ck_waypoints_source"), session_scope(migrated) as s:
        s.add(Waypoint(path_id=path.id, index=0, x=0, y=0, z=0, rx=0, ry=0, rz=0, source="psychic"))


def test_bad_job_state_is_refused(migrated: Engine) -> None:
    with session_scope(migrated) as s:
        path_id, rv_id = _path(s).id, _recipe_version(s).id
    with pytest.raises(IntegrityError, match="ck_jobs_state"), session_scope(migrated) as s:
        s.add(
            Job(
                path_id=path_id,
                path_version=1,
                waypoints=[],
                plan_options={},
                recipe_version_id=rv_id,
                state="paused",
            )
        )


def test_foreign_keys_are_enforced(migrated: Engine) -> None:
    with pytest.raises(IntegrityError, match="FOREIGN KEY"), session_scope(migrated) as s:
        s.add(Waypoint(path_id=999, index=0, x=0, y=0, z=0, rx=0, ry=0, rz=0, source="typed"))


def test_deleting_a_path_deletes_its_waypoints_in_the_database(migrated: Engine) -> None:
    with session_scope(migrated) as s:
        keep, gone = _path(s, 2), _path(s, 3)
    with migrated.begin() as conn:  # the database's ON DELETE CASCADE, not the ORM's
        conn.execute(text("DELETE FROM paths WHERE id = :id"), {"id": gone.id})
    with session_scope(migrated) as s:
        left = s.scalars(select(Waypoint.path_id)).all()
    assert left == [keep.id, keep.id]


def test_naive_timestamps_are_refused(migrated: Engine) -> None:
    with pytest.raises(Exception, match="naive"), session_scope(migrated) as s:
        s.add(
            User(username="ada", role="admin", password_hash="x", created_at=datetime(2026, 1, 1))
        )


# --- audit log ----------------------------------------------------------------------------------


def _audit(engine: Engine) -> int:
    with session_scope(engine) as s:
        user = _user("eve", "engineer")
        s.add(user)
        s.flush()
        row = AuditLog(
            actor_id=user.id,
            action="recipe.create",
            object_type="recipe",
            object_id="1",
            before=None,
            after={"name": "P240"},
            at=datetime.now(UTC),
        )
        s.add(row)
        s.flush()
        return row.id


def test_audit_log_rows_cannot_be_updated(migrated: Engine) -> None:
    row_id = _audit(migrated)
    with pytest.raises(DBAPIError, match="append-only"), migrated.begin() as conn:
        conn.execute(text("UPDATE audit_log SET action = 'x' WHERE id = :id"), {"id": row_id})
    with session_scope(migrated) as s:
        assert s.get_one(AuditLog, row_id).action == "recipe.create"


def test_audit_log_rows_cannot_be_deleted(migrated: Engine) -> None:
    row_id = _audit(migrated)
    with pytest.raises(DBAPIError, match="append-only"), migrated.begin() as conn:
        conn.execute(text("DELETE FROM audit_log"))
    with session_scope(migrated) as s:
        assert s.get(AuditLog, row_id) is not None


def test_audit_log_accepts_inserts(migrated: Engine) -> None:
    _audit(migrated)
    _audit_second = AuditLog(action="login", object_type="user", at=datetime.now(UTC))
    with session_scope(migrated) as s:
        s.add(_audit_second)
    with session_scope(migrated) as s:
        assert len(s.scalars(select(AuditLog)).all()) == 2


# --- polishcell db ------------------------------------------------------------------------------


def test_cli_db_upgrade(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    url = _url(tmp_path)
    assert cli.main(["db", "upgrade", "--database-url", url]) == 0
    assert f"at revision {HEAD}" in capsys.readouterr().err
    eng = make_engine(url)
    try:
        assert _schema_diff(eng) == []
    finally:
        eng.dispose()
    assert cli.main(["db", "downgrade", "base", "--database-url", url]) == 0
    assert "at revision base" in capsys.readouterr().err


def test_cli_db_upgrade_honours_the_data_dir(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.delenv("POLISHCELL_DATABASE_URL", raising=False)
    monkeypatch.setenv("POLISHCELL_DATA_DIR", str(tmp_path / "cell"))
    assert cli.main(["db", "upgrade"]) == 0
    assert (tmp_path / "cell" / "polishcell.sqlite3").is_file()
    assert f"at revision {HEAD}" in capsys.readouterr().err


@pytest.mark.parametrize("url", ["not a url", "nosuchdialect://x/y"])
def test_cli_db_upgrade_malformed_url_exits_2_with_one_line(
    url: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["db", "upgrade", "--database-url", url]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith("polishcell db: error: --database-url:")


def test_cli_db_refuses_production_settings_in_one_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("POLISHCELL_ENVIRONMENT", "production")
    monkeypatch.delenv("POLISHCELL_SECRET_KEY", raising=False)
    assert cli.main(["db", "upgrade"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "secret_key" in err


# --- PostgreSQL (CI provides the server) --------------------------------------------------------


@pytest.mark.postgres
def test_postgresql_migrations_and_audit_log() -> None:
    """Against the real server .ci/run starts; required in CI, skipped only where none runs."""
    url = postgres_url()
    empty_postgres(url)
    eng = make_engine(url)
    try:
        assert schema.upgrade(eng) == HEAD
        assert _schema_diff(eng) == []
        row_id = _audit(eng)
        for statement in ("UPDATE audit_log SET action = 'x'", "DELETE FROM audit_log"):
            with pytest.raises(DBAPIError, match="append-only"), eng.begin() as conn:
                conn.execute(text(statement))
        with session_scope(eng) as s:
            assert s.get(AuditLog, row_id) is not None
        assert schema.downgrade(eng, "base") is None
        assert _tables(eng) == {"alembic_version"}
        assert schema.upgrade(eng) == HEAD
        assert schema.downgrade(eng, "base") is None
    finally:
        eng.dispose()


# --- one writer at a time, queued in the process -------------------------------------------


def _writer(engine: Engine) -> Engine:
    return engine.execution_options(**{WRITE_OPTION: True})


def test_a_write_transaction_holds_the_writer_turn_until_commit(migrated: Engine) -> None:
    turn = writer_turn(_writer(migrated))
    assert turn is not None and turn is writer_turn(migrated)
    with Session(_writer(migrated)) as session:
        session.add(TaughtPath(name="p"))
        session.flush()
        assert turn.held
        session.commit()
        assert not turn.held
    # A read transaction does not take it.
    with Session(migrated) as session:
        session.scalar(select(TaughtPath.id))
        assert not turn.held


def test_rollback_close_and_invalidation_give_the_turn_back(migrated: Engine) -> None:
    turn = writer_turn(migrated)
    assert turn is not None
    with Session(_writer(migrated)) as session:
        session.add(TaughtPath(name="rolled back"))
        session.flush()
        session.rollback()
        assert not turn.held
    session = Session(_writer(migrated))
    session.add(TaughtPath(name="left open"))
    session.flush()
    assert turn.held
    session.close()  # the pool rolls the connection back as it takes it
    assert not turn.held
    conn = _writer(migrated).connect()
    conn.begin()
    assert turn.held
    conn.invalidate()  # the DBAPI connection is closed, not rolled back
    assert not turn.held
    conn.close()
    with Session(migrated) as session:
        assert session.scalars(select(TaughtPath.name)).all() == []


def test_the_next_writer_waits_its_turn_and_a_timeout_changes_nothing(
    migrated: Engine,
) -> None:
    turn = writer_turn(migrated)
    assert turn is not None
    turn.timeout_s = 0.2
    first = Session(_writer(migrated))
    first.add(TaughtPath(name="first"))
    first.flush()
    second = Session(_writer(migrated))
    second.add(TaughtPath(name="second"))
    with pytest.raises(DBAPIError, match="database is locked"):
        second.flush()
    second.rollback()
    second.close()
    assert turn.held  # still the first writer's
    done = threading.Event()

    def third() -> None:
        with Session(_writer(migrated)) as session:
            session.add(TaughtPath(name="third"))
            session.commit()
        done.set()

    turn.timeout_s = 5.0
    thread = threading.Thread(target=third)
    thread.start()
    assert not done.wait(0.1)  # waiting for the first writer
    first.commit()
    first.close()
    assert done.wait(5.0)
    thread.join()
    with Session(migrated) as session:
        assert session.scalars(select(TaughtPath.name).order_by(TaughtPath.id)).all() == [
            "first",
            "third",
        ]
    assert not turn.held


def test_a_failed_begin_gives_the_turn_back(migrated: Engine, tmp_path: Path) -> None:
    """Another process's writer (here a raw connection) holds SQLite's own lock past the
    busy timeout: BEGIN IMMEDIATE fails, and this process's next writer is not blocked."""
    turn = writer_turn(migrated)
    assert turn is not None
    other = sqlite3.connect(tmp_path / "data" / "polishcell.sqlite3", isolation_level=None)
    other.execute("BEGIN IMMEDIATE")
    try:
        with migrated.connect() as conn:
            conn.exec_driver_sql("PRAGMA busy_timeout=50")
            conn.commit()
        session = Session(_writer(migrated))
        session.add(TaughtPath(name="refused"))
        with pytest.raises(DBAPIError, match="locked"):
            session.flush()
        session.close()
        assert not turn.held
    finally:
        other.rollback()
        other.close()


def test_postgresql_engines_have_no_writer_turn() -> None:
    engine = make_engine("postgresql+psycopg://u@127.0.0.1:1/none")
    assert writer_turn(engine) is None
    engine.dispose()
