"""The database schema's migrations: Alembic, with the revisions shipped in ``migrations/``.

The service migrates at start-up (:func:`upgrade`) and refuses a database newer than its code
(:func:`migration_head`); ``polishcell db`` (:mod:`app.cli.db`) runs the same functions.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Engine

import migrations

MIGRATIONS_DIR = Path(migrations.__file__).resolve().parent


def alembic_config(database_url: str | None = None) -> Config:
    """Alembic's configuration in code: the shipped ``migrations`` directory, no alembic.ini."""
    cfg = Config()
    cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
    # Through attributes, not set_main_option: a URL's %-escapes must not meet ConfigParser.
    cfg.attributes["database_url"] = database_url
    return cfg


def migration_head() -> str | None:
    """The newest revision the shipped migrations define."""
    return ScriptDirectory.from_config(alembic_config()).get_current_head()


def _migrate(engine: Engine, run: Callable[[Config], None]) -> str | None:
    """Run ``run`` on one connection in one transaction; returns the revision afterwards.

    SQLite alters a table by copying it and dropping the original. With foreign keys
    enforced, that DROP would cascade into the referencing tables (a path would lose its
    workpiece, a job its transitions), so they are off during the migration (the pragma only
    takes effect outside a transaction) and ``PRAGMA foreign_key_check`` must come back empty
    before the transaction commits.
    """
    sqlite = engine.dialect.name == "sqlite"
    with engine.connect() as conn:
        raw = conn.connection.driver_connection
        assert raw is not None
        if sqlite:
            # On the driver connection, before SQLAlchemy begins its transaction.
            raw.execute("PRAGMA foreign_keys=OFF")
        try:
            with conn.begin():
                cfg = alembic_config()
                cfg.attributes["connection"] = conn
                run(cfg)
                if sqlite:
                    broken = conn.exec_driver_sql("PRAGMA foreign_key_check").fetchall()
                    if broken:
                        raise RuntimeError(f"migration broke foreign keys: {broken[:5]}")
                revision = MigrationContext.configure(conn).get_current_revision()
            return revision
        finally:
            if sqlite:
                # Outside any transaction, or the pragma is silently ignored and the pooled
                # connection would go on without foreign keys.
                conn.rollback()
                raw.execute("PRAGMA foreign_keys=ON")
                if raw.execute("PRAGMA foreign_keys").fetchone() != (1,):
                    raise RuntimeError("could not turn SQLite foreign keys back on")


def upgrade(engine: Engine, revision: str = "head") -> str | None:
    """Migrate ``engine``'s database up to ``revision``; returns the revision it is at."""
    return _migrate(engine, lambda cfg: command.upgrade(cfg, revision))


def downgrade(engine: Engine, revision: str) -> str | None:
    """Migrate ``engine``'s database down to ``revision`` (``base``: no tables)."""
    return _migrate(engine, lambda cfg: command.downgrade(cfg, revision))
