"""Passwords and API tokens, and the audited creation of users and tokens.

Passwords are hashed with argon2id (argon2-cffi's defaults). An API token is
``secrets.token_urlsafe(32)``: it is shown once and only its SHA-256 hex digest is stored, so a
leaked database does not leak usable tokens. A token carries scopes, may expire and may be
revoked.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import re
import secrets
import threading
from datetime import datetime, timedelta
from functools import lru_cache
from typing import Any, TypeVar

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError
from sqlalchemy import func, select, update
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session, contains_eager

from app.models import ROLES, ApiToken, AuditLog, User, WebSession, utcnow
from app.scopes import ROLE_SCOPES, ScopeError, check_scopes
from app.services.common import has_control_characters

USERNAME_RE = re.compile(r"[A-Za-z0-9_.-]{1,64}")
MIN_PASSWORD_CHARS = 12
MAX_PASSWORD_CHARS = 1024
#: zxcvbn's score a password needs (0–4): 3 is "safely unguessable", about 10⁸ guesses and more
#: (the login throttle lets an online guesser about 300 a day per account,
#: benchmarks/bench_login.py; argon2 slows an offline one).
MIN_PASSWORD_SCORE = 3
#: zxcvbn refuses longer input (its matching is quadratic): a password strong in its first 72
#: characters is strong.
PASSWORD_CHECKED_CHARS = 72
TOKEN_BYTES = 32
#: Roles of machines: they authenticate with API tokens only, never with a browser session.
TOKEN_ONLY_ROLES = ("mes",)
MAX_TOKEN_DAYS = 3650
SESSION_LIFETIME = timedelta(hours=12)  # one shift
# last_used_at / last_seen_at are refreshed at most this often: a write on every authenticated
# read would serialise readers behind SQLite's single writer for a timestamp nobody needs to
# the second.
TOUCH_INTERVAL = timedelta(seconds=60)
#: ``execution_options`` key of a statement that writes only last-use times: it changes no
#: credential, so it does not end the cached ones (``app.api.credential_cache``).
TOUCH_ONLY = "polishcell_touch_only"

_hasher = PasswordHasher()
log = logging.getLogger("polishcell.security")
# zxcvbn keeps the user inputs of a call in a module-wide dictionary: one call at a time.
_zxcvbn_lock = threading.Lock()


class SecurityError(ValueError):
    """Bad input for a user or a token: the message is one line naming the field."""


def hash_password(password: str) -> str:
    return _hasher.hash(password)


@lru_cache(maxsize=1)
def _dummy_hash() -> str:
    return _hasher.hash(secrets.token_urlsafe(16))


def verify_password(password_hash: str | None, password: str) -> bool:
    """Whether ``password`` matches; with no hash (unknown user) it spends the same time."""
    try:
        return _hasher.verify(password_hash or _dummy_hash(), password) and bool(password_hash)
    except (VerificationError, InvalidHashError):
        return False


def password_needs_rehash(password_hash: str) -> bool:
    return _hasher.check_needs_rehash(password_hash)


def hash_token(token: str) -> str:
    """The stored form of an API token: its SHA-256 hex digest."""
    return hashlib.sha256(token.encode("utf-8")).hexdigest()


def new_token() -> tuple[str, str]:
    """A fresh token and its stored hash."""
    token = secrets.token_urlsafe(TOKEN_BYTES)
    return token, hash_token(token)


def check_username(username: str) -> str:
    if not USERNAME_RE.fullmatch(username):
        raise SecurityError(
            f"username: {username!r} must be 1–64 characters of letters, digits, '_', '.', '-'"
        )
    return username


def password_guess_estimate(password: str, user_inputs: tuple[str, ...] = ()) -> dict[str, Any]:
    """zxcvbn's estimate of ``password``'s first :data:`PASSWORD_CHECKED_CHARS` characters
    (``score`` 0–4, ``guesses_log10``, ``feedback``); ``user_inputs`` count as known words."""
    from zxcvbn import zxcvbn  # 30 ms of dictionaries: only where a password is set

    with _zxcvbn_lock:
        result: dict[str, Any] = zxcvbn(
            password[:PASSWORD_CHECKED_CHARS], user_inputs=list(user_inputs)
        )
    return result


def check_password(password: str, username: str | None = None) -> str:
    """``password`` if it is long enough and hard to guess (never echoed in the message)."""
    if not MIN_PASSWORD_CHARS <= len(password) <= MAX_PASSWORD_CHARS:
        raise SecurityError(
            f"password: must be {MIN_PASSWORD_CHARS}–{MAX_PASSWORD_CHARS} characters, "
            f"got {len(password)}"
        )
    inputs = ("polishcell", "polish", "cell") + (() if username is None else (username,))
    estimate = password_guess_estimate(password, inputs)
    if int(estimate["score"]) < MIN_PASSWORD_SCORE:
        feedback = estimate.get("feedback") or {}
        hints = [str(feedback.get("warning") or "")] + [
            str(s) for s in feedback.get("suggestions") or ()
        ]
        why = " ".join(h.rstrip(".") + "." for h in hints if h) or "Add another word or two."
        raise SecurityError(f"password: too easy to guess (common or patterned). {why}")
    return password


def check_role(role: str) -> str:
    if role not in ROLES:
        raise SecurityError(f"role: {role!r} is not one of {', '.join(ROLES)}")
    return role


def audit(
    session: Session,
    action: str,
    object_type: str,
    object_id: Any = None,
    *,
    actor_id: int | None = None,
    after: dict[str, Any] | None = None,
) -> None:
    """Add an audit row to ``session``: it commits (or not) with the change it records."""
    session.add(
        AuditLog(
            actor_id=actor_id,
            action=action,
            object_type=object_type,
            object_id=None if object_id is None else str(object_id),
            after=after,
            at=utcnow(),
        )
    )


def user_by_name(session: Session, username: str) -> User | None:
    return session.scalars(select(User).where(User.username == username)).one_or_none()


def count_users(session: Session) -> int:
    return int(session.scalar(select(func.count()).select_from(User)) or 0)


def create_user(
    session: Session, username: str, role: str, password: str, *, actor_id: int | None = None
) -> User:
    """A new user with an argon2 password hash, audited in the same transaction."""
    check_username(username)
    check_role(role)
    check_password(password, username)
    if user_by_name(session, username) is not None:
        raise SecurityError(f"username: {username!r} already exists")
    user = User(username=username, role=role, password_hash=hash_password(password))
    session.add(user)
    session.flush()
    audit(
        session,
        "user.create",
        "user",
        user.id,
        actor_id=actor_id,
        after={"username": username, "role": role},
    )
    return user


def create_token(
    session: Session,
    user: User,
    name: str,
    *,
    days: int | None = None,
    scopes: tuple[str, ...] | None = None,
    actor_id: int | None = None,
    now: datetime | None = None,
) -> tuple[ApiToken, str]:
    """A new API token for ``user``; returns the row and the token (shown once, never stored).

    ``scopes`` None gives every scope the user's role may hold (:data:`app.scopes.ROLE_SCOPES`);
    an explicit tuple narrows it (and must not be empty).
    """
    name = name.strip()
    if not name or len(name) > 128:
        raise SecurityError("name: must be 1–128 characters")
    if has_control_characters(name):
        raise SecurityError("name: must not contain control characters")
    if days is not None and not 1 <= days <= MAX_TOKEN_DAYS:
        raise SecurityError(f"days: must be 1–{MAX_TOKEN_DAYS}, got {days}")
    if scopes is None:
        scopes = ROLE_SCOPES[user.role]
    elif not scopes:
        raise SecurityError("scope: give at least one, or none at all for the role's full set")
    try:
        scopes = check_scopes(user.role, scopes)
    except ScopeError as exc:
        raise SecurityError(str(exc)) from None
    expires = None if days is None else (now or utcnow()) + timedelta(days=days)
    token, digest = new_token()
    row = ApiToken(
        user_id=user.id,
        name=name,
        token_hash=digest,
        scopes=" ".join(scopes),
        expires_at=expires,
    )
    session.add(row)
    session.flush()
    audit(
        session,
        "token.create",
        "api_token",
        row.id,
        actor_id=actor_id,
        after={
            "user": user.username,
            "name": name,
            "scopes": list(scopes),
            "expires_at": None if expires is None else expires.isoformat(),
        },
    )
    return row, token


def revoke_token(
    session: Session, row: ApiToken, *, actor_id: int | None = None, now: datetime | None = None
) -> None:
    row.revoked_at = now or utcnow()
    audit(session, "token.revoke", "api_token", row.id, actor_id=actor_id)


def authenticate_token(
    session: Session, token: str, *, now: datetime | None = None
) -> tuple[User, ApiToken] | None:
    """The active user and token row for a presented bearer token, or None.

    The lookup is by the token's SHA-256 digest (a timing difference there reveals nothing
    about the token itself); the final comparison is constant-time anyway.
    """
    digest = hash_token(token)
    # One query for the token and its user: every bearer request starts here.
    row = session.scalars(
        select(ApiToken)
        .join(ApiToken.user)
        .options(contains_eager(ApiToken.user))
        .where(ApiToken.token_hash == digest)
    ).one_or_none()
    if row is None or not hmac.compare_digest(row.token_hash, digest):
        return None
    at = now or utcnow()
    if row.revoked_at is not None or (row.expires_at is not None and row.expires_at <= at):
        return None
    user = row.user
    if not user.active:
        return None
    return user, row


def touch_due(last: datetime | None, now: datetime | None = None) -> bool:
    """Whether a last-used timestamp is old enough to be written again."""
    return last is None or (now or utcnow()) - last >= TOUCH_INTERVAL


def touch_later(engine: Any, request: Any) -> None:
    """Write the last-use times noted in ``request.state.touches`` (``(model, id)`` pairs), in
    a transaction of their own and on a best-effort basis: a timestamp must never fail (or
    lock) the request that used the credential, so a read stays a read and a busy database
    just skips this touch."""
    touches = getattr(request.state, "touches", None)
    if not touches:
        return
    request.state.touches = []
    at = utcnow()
    try:
        with Session(engine) as session, session.begin():
            for model, row_id in touches:
                column = model.last_used_at if model is ApiToken else model.last_seen_at
                session.execute(
                    update(model).where(model.id == row_id).values({column: at}),
                    execution_options={TOUCH_ONLY: True},
                )
    except OperationalError as exc:
        log.info("last-use touch skipped: %s", exc.orig)


def token_scopes(row: ApiToken) -> frozenset[str]:
    return frozenset(row.scopes.split())


# --- browser sessions -------------------------------------------------------------------------


def create_web_session(
    session: Session, user: User, *, now: datetime | None = None
) -> tuple[WebSession, str]:
    """A new login; returns the row and the session id for the cookie (only its hash is kept)."""
    sid, digest = new_token()
    at = now or utcnow()
    row = WebSession(
        user_id=user.id,
        session_hash=digest,
        csrf_token=secrets.token_urlsafe(32),
        created_at=at,
        expires_at=at + SESSION_LIFETIME,
        last_seen_at=at,
    )
    session.add(row)
    session.flush()
    return row, sid


def authenticate_web_session(
    session: Session, sid: str, *, now: datetime | None = None
) -> tuple[User, WebSession] | None:
    """The active user and session row for a cookie's session id, or None (revoked, expired)."""
    digest = hash_token(sid)
    # One query for the session and its user: every browser request starts here.
    found = session.execute(
        select(WebSession, User)
        .join(User, User.id == WebSession.user_id)
        .where(WebSession.session_hash == digest)
    ).one_or_none()
    at = now or utcnow()
    if found is None:
        return None
    row, user = found
    if row.revoked_at is not None or row.expires_at <= at:
        return None
    # A token-only role never holds a session, however it came to have one.
    if not user.active or user.role in TOKEN_ONLY_ROLES:
        return None
    return user, row


def revoke_user_sessions(session: Session, user: User, *, now: datetime | None = None) -> int:
    """Revoke every open browser session of ``user`` (a new password or role, deactivation)."""
    return _revoke_all(session, WebSession, user, now)


def revoke_user_tokens(session: Session, user: User, *, now: datetime | None = None) -> int:
    """Revoke every live API token of ``user`` (a new role: its scopes were the old role's)."""
    return _revoke_all(session, ApiToken, user, now)


_Revocable = TypeVar("_Revocable", WebSession, ApiToken)


def _revoke_all(session: Session, model: type[_Revocable], user: User, now: datetime | None) -> int:
    at = now or utcnow()
    rows = session.scalars(
        select(model).where(model.user_id == user.id, model.revoked_at.is_(None))
    ).all()
    for row in rows:
        row.revoked_at = at
    return len(rows)
