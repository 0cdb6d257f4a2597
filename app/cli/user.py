"""``polishcell user create`` and ``polishcell token create``: accounts from the command line.

The password comes from stdin (never an argument: it would show in the process list). A new
API token is printed once to stdout; only its SHA-256 digest is stored.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from alembic.runtime.migration import MigrationContext
from sqlalchemy import Engine
from sqlalchemy.exc import DBAPIError

from app.cli.errors import UsageError
from app.cli.serve import open_engine, settings_from
from app.db import session_scope
from app.models import ROLES
from app.schema import migration_head
from app.security import SecurityError, create_token, create_user, user_by_name


def add_parsers(sub: Any) -> None:
    u = sub.add_parser("user", help="manage users")
    ua = u.add_subparsers(dest="action", required=True, parser_class=type(u))
    create = ua.add_parser("create", help="create a user (password read from stdin)")
    create.add_argument("username", metavar="USERNAME")
    create.add_argument("--role", required=True, choices=ROLES)
    create.add_argument(
        "--password-stdin", action="store_true", required=True, help="read the password on stdin"
    )
    create.add_argument("--data-dir", type=Path, metavar="D")
    create.set_defaults(func=run_user_create)

    t = sub.add_parser("token", help="manage API tokens")
    ta = t.add_subparsers(dest="action", required=True, parser_class=type(t))
    tc = ta.add_parser("create", help="create an API token (printed once)")
    tc.add_argument("username", metavar="USERNAME")
    tc.add_argument("--name", required=True, metavar="NAME")
    tc.add_argument("--days", type=int, metavar="N", help="expire after N days (default never)")
    tc.add_argument(
        "--scope",
        action="append",
        default=None,
        metavar="SCOPE",
        help="resource:read or resource:write, repeatable (default: all the role may hold)",
    )
    tc.add_argument("--data-dir", type=Path, metavar="D")
    tc.set_defaults(func=run_token_create)


def _migrated_engine(args: argparse.Namespace) -> Engine:
    engine = open_engine(settings_from({"data_dir": args.data_dir}))
    try:
        with engine.connect() as conn:
            current = MigrationContext.configure(conn).get_current_revision()
    except DBAPIError as exc:
        engine.dispose()
        raise UsageError(f"database: {exc.orig}") from None
    if current != migration_head():
        engine.dispose()
        raise UsageError(
            f"database at revision {current or 'base'}: run 'polishcell db upgrade' first"
        )
    return engine


def _read_password() -> str:
    password = sys.stdin.readline().removesuffix("\n").removesuffix("\r")
    if not password:
        raise UsageError("--password-stdin: no password on stdin")
    return password


def run_user_create(args: argparse.Namespace) -> int:
    password = _read_password()
    engine = _migrated_engine(args)
    try:
        with session_scope(engine) as session:
            user = create_user(session, args.username, args.role, password)
            user_id = user.id
    except SecurityError as exc:
        raise UsageError(str(exc)) from None
    finally:
        engine.dispose()
    print(f"created user {args.username!r} (id {user_id}, role {args.role})", file=sys.stderr)
    return 0


def run_token_create(args: argparse.Namespace) -> int:
    engine = _migrated_engine(args)
    try:
        with session_scope(engine) as session:
            user = user_by_name(session, args.username)
            if user is None:
                raise SecurityError(f"USERNAME: no user {args.username!r}")
            row, token = create_token(
                session,
                user,
                args.name,
                days=args.days,
                scopes=None if args.scope is None else tuple(args.scope),
            )
            expires = row.expires_at
            scopes = row.scopes
    except SecurityError as exc:
        raise UsageError(str(exc)) from None
    finally:
        engine.dispose()
    print(token)
    print(
        f"created token {args.name!r} for {args.username!r}, scopes {scopes}, "
        f"expires {expires.isoformat() if expires else 'never'} (shown only now)",
        file=sys.stderr,
    )
    return 0
