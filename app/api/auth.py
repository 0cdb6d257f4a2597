"""``/api/v1/auth``: log in (session cookie + CSRF token), log out, who am I."""

from __future__ import annotations

import secrets

from fastapi import APIRouter, HTTPException, Request, Response

from app.api.deps import SESSION_CSRF, SESSION_USER, CurrentUser, SessionDep, authenticated, public
from app.api.schemas import LoginIn, LoginOut, MeOut, UserOut
from app.security import (
    audit,
    hash_password,
    password_needs_rehash,
    user_by_name,
    verify_password,
)

router = APIRouter(prefix="/auth", tags=["auth"])


@router.post("/login", dependencies=[public()])
def login(body: LoginIn, request: Request, session: SessionDep) -> LoginOut:
    user = user_by_name(session, body.username)
    ok = verify_password(user.password_hash if user else None, body.password)
    if user is None or not ok or not user.active:
        audit(
            session,
            "login.failed",
            "user",
            user.id if user else None,
            after={"username": body.username},
        )
        session.commit()
        raise HTTPException(
            401, "wrong username or password", headers={"WWW-Authenticate": "Bearer"}
        )
    if password_needs_rehash(user.password_hash):
        user.password_hash = hash_password(body.password)
    csrf = secrets.token_urlsafe(32)
    request.session.clear()
    request.session.update({SESSION_USER: user.id, SESSION_CSRF: csrf})
    audit(session, "login", "user", user.id, actor_id=user.id)
    return LoginOut(user=UserOut.model_validate(user), csrf_token=csrf)


@router.post("/logout", status_code=204, dependencies=[authenticated()])
def logout(request: Request, user: CurrentUser, session: SessionDep) -> Response:
    audit(session, "logout", "user", user.id, actor_id=user.id)
    request.session.clear()
    return Response(status_code=204)


@router.get("/me", dependencies=[authenticated()])
def me(request: Request, user: CurrentUser) -> MeOut:
    return MeOut(user=UserOut.model_validate(user), auth=request.state.auth)
