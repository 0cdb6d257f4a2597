"""``polishcell serve``: migrate the database, create the first admin, run the HTTP service.

On the first start (no users at all) it creates the user ``admin`` with a random password and
prints that password once, to stderr.
"""

from __future__ import annotations

import argparse
import secrets
import signal
import sys
from pathlib import Path
from types import FrameType
from typing import Any

import uvicorn
from pydantic import ValidationError
from sqlalchemy import Engine
from sqlalchemy.exc import ArgumentError, DBAPIError, NoSuchModuleError

from app import schema
from app.cli.errors import UsageError
from app.config.settings import Settings
from app.db import make_engine, private_dir, session_scope
from app.malloc_tuning import tune_malloc
from app.security import SecurityError, check_password, count_users, create_user

ADMIN_USERNAME = "admin"
#: Random bytes of the first admin's password (24 characters of base64url).
ADMIN_PASSWORD_BYTES = 18


def add_parser(sub: Any) -> None:
    p = sub.add_parser(
        "serve",
        help="run the HTTP service",
        description="Apply the database migrations, then serve the API "
        "(defaults from POLISHCELL_HOST, POLISHCELL_PORT, POLISHCELL_DATA_DIR).",
    )
    p.add_argument("--host", metavar="H")
    p.add_argument("--port", type=int, metavar="P")
    p.add_argument("--data-dir", type=Path, metavar="D")
    p.set_defaults(func=run)


def settings_from(overrides: dict[str, Any]) -> Settings:
    """Settings with command-line overrides; a bad value is a one-line UsageError."""
    try:
        return Settings(**{k: v for k, v in overrides.items() if v is not None})
    except ValidationError as exc:
        first = exc.errors()[0]
        message = str(first["msg"]).removeprefix("Value error, ")
        field = ".".join(str(x) for x in first["loc"])
        option = f"--{field.replace('_', '-')}" if field in overrides else field
        raise UsageError(f"{option}: {message}" if option else message) from None


def open_engine(settings: Settings) -> Engine:
    try:
        return make_engine(settings.database_url)
    except (ArgumentError, NoSuchModuleError, ValueError) as exc:
        raise UsageError(f"database_url: cannot use it: {exc}") from None
    except OSError as exc:
        raise UsageError(f"--data-dir: {exc.strerror or exc}") from None


def bootstrap_admin(engine: Engine) -> str | None:
    """Create ``admin`` with a random password if there are no users; returns the password."""
    with session_scope(engine) as session:
        if count_users(session) > 0:
            return None
        password = first_admin_password()
        create_user(session, ADMIN_USERNAME, "admin", password)
        return password


def first_admin_password(attempts: int = 8) -> str:
    """A random password that passes :func:`app.security.check_password` (any 24 random
    characters all but always do; an unlucky draw, a word or a run, is drawn again)."""
    for _ in range(attempts):
        password = secrets.token_urlsafe(ADMIN_PASSWORD_BYTES)
        try:
            return check_password(password, ADMIN_USERNAME)
        except SecurityError:
            continue
    raise RuntimeError(f"no random password passed the password check in {attempts} draws")


def prepare(settings: Settings) -> Engine:
    """Migrate and bootstrap; prints the first admin password (once) to stderr.

    The data dir is created readable by the owner only, also when the database is elsewhere
    (it holds the meshes)."""
    try:
        private_dir(settings.data_dir)
    except OSError as exc:
        raise UsageError(f"--data-dir: {exc.strerror or exc}") from None
    engine = open_engine(settings)
    try:
        schema.upgrade(engine)
        password = bootstrap_admin(engine)
    except DBAPIError as exc:
        engine.dispose()
        raise UsageError(f"database: {exc.orig}") from None
    except BaseException:
        engine.dispose()
        raise
    if password is not None:
        print(
            f"polishcell serve: created user {ADMIN_USERNAME!r} with password {password} "
            "(shown only now)",
            file=sys.stderr,
        )
    return engine


def shutdown_reason(sig: int) -> str:
    """The stopped job's reason for a signal: ``the service was shut down (SIGTERM)``."""
    try:
        name = signal.Signals(sig).name
    except ValueError:
        name = f"signal {sig}"
    return f"the service was shut down ({name})"


class _Server(uvicorn.Server):
    """uvicorn's server, telling the cell's worker which signal stops the service: the job
    running then ramps down, retracts and is stored ``stopped`` with that reason."""

    def handle_exit(self, sig: int, frame: FrameType | None) -> None:
        note_shutdown_signal(self.config.app, sig)
        super().handle_exit(sig, frame)


def note_shutdown_signal(app: Any, sig: int) -> None:
    """The first signal's reason on the app's worker supervisor (``app.state.cell``)."""
    supervisor = getattr(getattr(getattr(app, "state", None), "cell", None), "supervisor", None)
    if supervisor is not None and getattr(supervisor, "shutdown_reason", None) is None:
        supervisor.shutdown_reason = shutdown_reason(sig)


def serve_app(app: Any, host: str, port: int) -> None:
    """Run ``app`` under uvicorn until SIGINT or SIGTERM (then its lifespan shuts the worker
    down: a job ramps down and retracts first)."""
    _Server(uvicorn.Config(app, host=host, port=port)).run()


def run(args: argparse.Namespace) -> int:
    from app.main import create_app

    settings = settings_from({"host": args.host, "port": args.port, "data_dir": args.data_dir})
    prepare(settings).dispose()
    tune_malloc()
    serve_app(create_app(settings), settings.host, settings.port)
    return 0
