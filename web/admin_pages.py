"""The admin's pages: users and their API tokens (``/users``), the audit log (``/audit``).

Both are rendered here with what their forms need (the roles, each role's scopes in words);
their scripts (``web/static/js/users.js``, ``audit.js``) read and change everything through
the API (``/api/v1/users``, ``/api/v1/audit``), which checks and audits each change like any
client's. Password rules are the service's: a refused password shows the service's reason.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Request
from fastapi.responses import HTMLResponse, Response

from app.api.routing import api_router
from app.models import ROLES
from app.scopes import ROLE_SCOPES
from app.security import MIN_PASSWORD_CHARS
from web.pages import PageContext, page, render

router = api_router(include_in_schema=False)

Admin = Annotated[
    PageContext,
    page("admin", why="it manages who may use the cell and reads what everyone did"),
]

#: The roles as the users page names them: short (the table), and with what each may do.
ROLE_NAMES = {
    "operator": "operator",
    "engineer": "process engineer",
    "admin": "admin",
    "mes": "MES (tokens only)",
}
ROLE_LABELS = {
    "operator": "operator: teaches, runs jobs, moves the robot",
    "engineer": "process engineer: recipes, limits, reports",
    "admin": "admin: everything, and users",
    "mes": "MES: a machine, API tokens only",
}

_RESOURCE_WORDS = {
    "paths": "paths",
    "workpieces": "workpieces",
    "recipes": "recipes",
    "limits": "cell limits",
    "jobs": "jobs",
    "cell": "the cell",
    "reports": "reports",
    "users": "users and tokens",
}
_EXTRA_WORDS = {
    "cell:drill": "rehearse faults on the simulated cell",
    "audit:read": "read the audit log",
}


def scope_words(scope: str) -> str:
    """``jobs:write`` → ``change jobs``; the extra scopes by what they allow."""
    if scope in _EXTRA_WORDS:
        return _EXTRA_WORDS[scope]
    resource, _, action = scope.partition(":")
    verb = "read" if action == "read" else "change"
    return f"{verb} {_RESOURCE_WORDS.get(resource, resource)}"


@router.get("/users", response_class=HTMLResponse)
def users_page(request: Request, ctx: Admin) -> Response:
    return render(
        request,
        "users.html",
        ctx,
        roles=[(r, ROLE_NAMES[r], ROLE_LABELS[r]) for r in ROLES],
        # Pairs, not a mapping: tojson would sort a mapping's keys.
        role_scopes={r: [(s, scope_words(s)) for s in ROLE_SCOPES[r]] for r in ROLES},
        min_password_chars=MIN_PASSWORD_CHARS,
    )


@router.get("/audit", response_class=HTMLResponse)
def audit_page(request: Request, ctx: Admin) -> Response:
    return render(request, "audit.html", ctx)
