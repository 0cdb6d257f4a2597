"""``/api/v1/users``: the user list (admins only)."""

from __future__ import annotations

from fastapi import APIRouter
from sqlalchemy import select

from app.api.deps import SessionDep, require_roles
from app.api.schemas import UserOut
from app.models import User

router = APIRouter(prefix="/users", tags=["users"])


@router.get("", dependencies=[require_roles("admin")])
def list_users(session: SessionDep) -> list[UserOut]:
    return [UserOut.model_validate(u) for u in session.scalars(select(User).order_by(User.id))]
