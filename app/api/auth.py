"""``/api/v1/auth``: log in (session cookie + CSRF token), log out, who am I.

A login creates a server-side session (:class:`app.models.WebSession`); the cookie carries only
its random id. ``mes`` accounts are machines: they authenticate with API tokens only.

Failed logins are throttled per account and per client address (:mod:`app.api.login_throttle`):
a locked login answers 429 with ``Retry-After`` before its password is checked, so it costs no
hash and writes nothing. Each failure is audited (``login.failed``, with the address and the
lock it started); a refused attempt is not, or a guesser would grow the audit log at will.
"""

from __future__ import annotations

from typing import Any

from fastapi import HTTPException, Request, Response

from app.api.deps import SESSION_ID, CurrentUser, SessionDep, authenticated, public
from app.api.login_throttle import client_key, login_throttle
from app.api.problems import PROBLEM_JSON
from app.api.routing import api_router
from app.api.schemas import LoginIn, LoginOut, MeOut, UserOut
from app.models import WebSession, utcnow
from app.security import (
    TOKEN_ONLY_ROLES,
    audit,
    create_web_session,
    hash_password,
    password_needs_rehash,
    user_by_name,
    verify_password,
)

router = api_router(prefix="/auth", tags=["auth"])

_THROTTLED: dict[int | str, dict[str, Any]] = {
    429: {
        "description": "too many failed logins for this account or from this address; "
        "Retry-After says in how many seconds to try again",
        "headers": {"Retry-After": {"schema": {"type": "integer"}, "description": "seconds"}},
        "content": {PROBLEM_JSON: {"schema": {"$ref": "#/components/schemas/Problem"}}},
    }
}


def _client(request: Request) -> str:
    return client_key(request.client.host) if request.client is not None else "unknown"


def _throttled(wait_s: int) -> HTTPException:
    return HTTPException(
        429,
        f"too many failed logins: try again in {wait_s} s",
        headers={"Retry-After": str(wait_s)},
    )


@router.post("/login", dependencies=[public()], responses=_THROTTLED)
def login(body: LoginIn, request: Request, session: SessionDep) -> LoginOut:
    """Log in with a password: sets the session cookie and returns the CSRF token.

    After repeated failures the account or the address is locked for a while (429 with
    ``Retry-After``); during the lock the right password is refused too."""
    throttle = login_throttle(request.app)
    attempt = throttle.begin(body.username, _client(request))
    if attempt.retry_after_s > 0:
        raise _throttled(attempt.retry_after_s)
    user = user_by_name(session, body.username)
    ok = verify_password(user.password_hash if user else None, body.password)
    if user is None or not ok or not user.active:
        throttle.failed(attempt)
        audit(
            session,
            "login.failed",
            "user",
            user.id if user else None,
            after={
                "username": body.username,
                "client": attempt.client,
                "failures": attempt.account_failures,
                "locked_for_s": attempt.locked_for_s,
            },
        )
        session.commit()
        raise HTTPException(
            401, "wrong username or password", headers={"WWW-Authenticate": "Bearer"}
        )
    if user.role in TOKEN_ONLY_ROLES:
        audit(session, "login.refused", "user", user.id, after={"reason": "token-only role"})
        session.commit()
        raise HTTPException(403, f"role {user.role!r} authenticates with API tokens, not a login")
    throttle.succeeded(attempt)
    if password_needs_rehash(user.password_hash):
        user.password_hash = hash_password(body.password)
    row, sid = create_web_session(session, user)
    request.session.clear()
    request.session[SESSION_ID] = sid
    audit(session, "login", "user", user.id, actor_id=user.id, after={"session": row.id})
    return LoginOut(user=UserOut.model_validate(user), csrf_token=row.csrf_token)


@router.post("/logout", status_code=204, dependencies=[authenticated()])
def logout(request: Request, user: CurrentUser, session: SessionDep) -> Response:
    """End this browser session: the cookie stops working everywhere it was copied."""
    web_session_id = getattr(request.state, "web_session_id", None)
    if web_session_id is not None:
        row = session.get(WebSession, web_session_id)
        if row is not None and row.revoked_at is None:
            row.revoked_at = utcnow()
    audit(
        session,
        "logout",
        "user",
        user.id,
        actor_id=user.id,
        after={"session": web_session_id},
    )
    request.session.clear()
    return Response(status_code=204)


@router.get("/me", dependencies=[authenticated()])
def me(request: Request, user: CurrentUser) -> MeOut:
    """The caller: user, role and how it authenticated (``session`` or ``token``)."""
    scopes = sorted(getattr(request.state, "token_scopes", ()))
    return MeOut(user=UserOut.model_validate(user), auth=request.state.auth, scopes=scopes)
