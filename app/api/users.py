"""``/api/v1/users``: users and their API tokens (admins only).

A token is shown once, in the response that creates it; only its SHA-256 is stored. Revoking
is idempotent. Deactivating a user or changing the password revokes the user's browser
sessions; a new role revokes the sessions and the API tokens too (a token's scopes were chosen
for the old role, so the admin issues new ones for the new). The last active admin cannot be
demoted or deactivated (409): nobody could manage users any more.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Path, Request, Response
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.api.deps import CurrentUser, SessionDep, require_roles
from app.api.pagination import Limit, Offset, Page
from app.api.routing import api_router
from app.api.schemas import TokenCreate, TokenCreated, TokenOut, UserCreate, UserOut, UserUpdate
from app.models import ApiToken, User
from app.security import (
    SecurityError,
    check_password,
    check_role,
    create_token,
    create_user,
    hash_password,
    revoke_token,
    revoke_user_sessions,
    revoke_user_tokens,
    user_by_name,
)
from app.services.common import ConflictError, InvalidInputError, NotFoundError, page
from app.services.common import audit as audit_change

router = api_router(prefix="/users", tags=["users"])
ADMIN = require_roles("admin")
UserId = Annotated[int, Path(ge=1, le=2**31 - 1)]


def _invalid(exc: SecurityError) -> InvalidInputError:
    field = str(exc).split(":", 1)[0].strip().lower()
    return InvalidInputError([((field,), str(exc))])


def _user(session: Session, user_id: int) -> User:
    user = session.get(User, user_id)
    if user is None:
        raise NotFoundError(f"no user {user_id}")
    return user


def _state(user: User) -> dict[str, object]:
    return {"username": user.username, "role": user.role, "active": user.active}


def _active_admins(session: Session) -> int:
    query = select(func.count()).select_from(User).where(User.role == "admin", User.active)
    return int(session.scalar(query) or 0)


@router.get("", dependencies=[ADMIN])
def list_users(session: SessionDep, limit: Limit = 50, offset: Offset = 0) -> Page[UserOut]:
    """Every user, oldest first."""
    rows, total = page(session, select(User).order_by(User.id), limit=limit, offset=offset)
    return Page[UserOut](
        items=[UserOut.model_validate(u) for u in rows], total=total, limit=limit, offset=offset
    )


@router.post("", status_code=201, dependencies=[ADMIN])
def add_user(
    body: UserCreate, request: Request, response: Response, user: CurrentUser, session: SessionDep
) -> UserOut:
    """Create a user with a role and an initial password (argon2-hashed)."""
    if user_by_name(session, body.username) is not None:
        raise ConflictError(f"username: {body.username!r} already exists")
    try:
        created = create_user(session, body.username, body.role, body.password, actor_id=user.id)
    except SecurityError as exc:
        raise _invalid(exc) from None
    response.headers["Location"] = f"{request.url.path}/{created.id}"
    return UserOut.model_validate(created)


@router.get("/{user_id}", dependencies=[ADMIN])
def get_user(user_id: UserId, session: SessionDep) -> UserOut:
    """One user."""
    return UserOut.model_validate(_user(session, user_id))


@router.patch("/{user_id}", dependencies=[ADMIN])
def update_user(
    user_id: UserId, body: UserUpdate, actor: CurrentUser, session: SessionDep
) -> UserOut:
    """Change the role, activate or deactivate, or set a new password."""
    target = _user(session, user_id)
    before = _state(target)
    try:
        if body.role is not None:
            check_role(body.role)
        if body.password is not None:
            check_password(body.password, target.username)
    except SecurityError as exc:
        raise _invalid(exc) from None
    losing_admin = target.role == "admin" and target.active
    stays_admin = (body.role in (None, "admin")) and body.active is not False
    if losing_admin and not stays_admin and _active_admins(session) <= 1:
        raise ConflictError(f"user {target.username!r} is the last active admin")
    role_changed = body.role is not None and body.role != target.role
    if body.role is not None:
        target.role = body.role
    if body.active is not None:
        target.active = body.active
    revoked = tokens_revoked = 0
    if body.password is not None:
        target.password_hash = hash_password(body.password)
    if body.password is not None or body.active is False or role_changed:
        revoked = revoke_user_sessions(session, target)
    if role_changed:
        tokens_revoked = revoke_user_tokens(session, target)
    after: dict[str, object] = {
        **_state(target),
        "password_changed": body.password is not None,
        "sessions_revoked": revoked,
        "tokens_revoked": tokens_revoked,
    }
    # Neither side ever holds the password or its hash.
    audit_change(session, actor, "user.update", "user", target.id, before, after)
    return UserOut.model_validate(target)


@router.get("/{user_id}/tokens", dependencies=[ADMIN])
def list_tokens(
    user_id: UserId, session: SessionDep, limit: Limit = 50, offset: Offset = 0
) -> Page[TokenOut]:
    """The user's API tokens (never the token itself), oldest first."""
    _user(session, user_id)
    query = select(ApiToken).where(ApiToken.user_id == user_id).order_by(ApiToken.id)
    rows, total = page(session, query, limit=limit, offset=offset)
    return Page[TokenOut](
        items=[TokenOut.from_row(t) for t in rows], total=total, limit=limit, offset=offset
    )


@router.post("/{user_id}/tokens", status_code=201, dependencies=[ADMIN])
def add_token(
    user_id: UserId, body: TokenCreate, actor: CurrentUser, session: SessionDep
) -> TokenCreated:
    """A new API token; the response is the only time the token is shown."""
    target = _user(session, user_id)
    try:
        row, token = create_token(
            session,
            target,
            body.name,
            days=body.days,
            scopes=None if body.scopes is None else tuple(body.scopes),
            actor_id=actor.id,
        )
    except SecurityError as exc:
        raise _invalid(exc) from None
    return TokenCreated(**TokenOut.from_row(row).model_dump(), token=token)


@router.delete("/{user_id}/tokens/{token_id}", status_code=204, dependencies=[ADMIN])
def delete_token(
    user_id: UserId,
    token_id: Annotated[int, Path(ge=1, le=2**31 - 1)],
    actor: CurrentUser,
    session: SessionDep,
) -> Response:
    """Revoke a token at once (idempotent)."""
    row = session.get(ApiToken, token_id)
    if row is None or row.user_id != user_id:
        raise NotFoundError(f"user {user_id} has no token {token_id}")
    if row.revoked_at is None:
        revoke_token(session, row, actor_id=actor.id)
    return Response(status_code=204)
