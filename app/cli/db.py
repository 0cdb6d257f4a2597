"""``polishcell db upgrade|downgrade``: bring the database schema to a migration revision.

The URL is ``--database-url``, else ``POLISHCELL_DATABASE_URL``, else the SQLite file under
``POLISHCELL_DATA_DIR``. The resulting revision goes to stderr.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from alembic.util.exc import CommandError
from pydantic import ValidationError
from sqlalchemy.engine import make_url
from sqlalchemy.exc import ArgumentError, DBAPIError, NoSuchModuleError

from app.cli.errors import UsageError
from app.config.settings import Settings
from app.db import make_engine
from app.schema import downgrade, upgrade


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "db",
        help="migrate the database schema",
        description="Migrate the service's database schema (Alembic revisions).",
    )
    actions = p.add_subparsers(dest="action", required=True, parser_class=type(p))
    up = actions.add_parser("upgrade", help="upgrade to the newest revision")
    down = actions.add_parser("downgrade", help="downgrade to REV ('base': empty schema)")
    down.add_argument("revision", metavar="REV")
    for q in (up, down):
        q.add_argument(
            "--database-url",
            metavar="URL",
            help="SQLAlchemy URL (default: POLISHCELL_DATABASE_URL or the SQLite file under "
            "POLISHCELL_DATA_DIR)",
        )
    up.set_defaults(func=run, revision="head")
    down.set_defaults(func=run)


def _database_url(args: argparse.Namespace) -> str:
    if args.database_url is not None:
        return str(args.database_url)
    try:
        return Settings().database_url
    except ValidationError as exc:
        first = exc.errors()[0]
        message = str(first["msg"]).removeprefix("Value error, ")
        field = ".".join(str(x) for x in first["loc"])
        raise UsageError(f"{field}: {message}" if field else message) from None


def run(args: argparse.Namespace) -> int:
    url = _database_url(args)
    option = "--database-url" if args.database_url is not None else "database_url"
    try:
        shown = make_url(url).render_as_string(hide_password=True)
        engine = make_engine(url)
    except (ArgumentError, NoSuchModuleError, ValueError) as exc:
        raise UsageError(f"{option}: cannot use {url!r}: {exc}") from None
    except OSError as exc:
        raise UsageError(f"{option}: {exc.strerror or exc}") from None
    try:
        if args.action == "upgrade":
            revision = upgrade(engine, args.revision)
        else:
            revision = downgrade(engine, args.revision)
    except DBAPIError as exc:
        raise UsageError(f"{option}: {shown}: {exc.orig}") from None
    except CommandError as exc:
        raise UsageError(f"{args.action}: {exc}") from None
    finally:
        engine.dispose()
    print(f"database {shown} at revision {revision or 'base'}", file=sys.stderr)
    return 0
