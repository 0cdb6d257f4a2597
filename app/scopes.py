"""API token scopes: ``<resource>:read`` and ``<resource>:write``.

A request authenticated by a token needs both a role the route admits and the route's scope
among the token's scopes; a browser session has every scope of its user's role. The scope of a
route is its resource (the first path segment under ``/api/v1``) and ``read`` for GET/HEAD,
``write`` otherwise, unless the route says otherwise (planning is a read sent as POST).
A token can only hold scopes its user's role could use. One scope is not a resource's read or
write: ``cell:drill``, fault drills on the simulated cell (engineers and admins), so that no
token made for something else can fake a fault on a running cell.
"""

from __future__ import annotations

from collections.abc import Iterable

from app.models import ROLES

RESOURCES = ("paths", "workpieces", "recipes", "limits", "jobs", "cell", "reports", "users")
READ_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
#: Paths under /api/v1 that any authenticated caller may use whatever its scopes (who am I,
#: log out): they act on the caller's own credentials.
UNSCOPED = frozenset({"auth"})

#: Scopes beyond ``<resource>:read|write``, and the roles that may hold each.
EXTRA_SCOPES: dict[str, tuple[str, ...]] = {
    "cell:drill": ("engineer", "admin"),
    "audit:read": ("admin",),
}

SCOPES = tuple(f"{r}:{a}" for r in RESOURCES for a in ("read", "write")) + tuple(EXTRA_SCOPES)

_WRITE_BY_ROLE = {
    "operator": ("paths", "workpieces", "jobs", "cell", "reports"),
    "engineer": ("workpieces", "recipes", "limits", "reports"),
    "admin": RESOURCES,
    "mes": ("jobs",),
}
_READ_BY_ROLE = {
    "operator": ("paths", "workpieces", "recipes", "limits", "jobs", "cell", "reports"),
    "engineer": ("paths", "workpieces", "recipes", "limits", "jobs", "cell", "reports"),
    "admin": RESOURCES,
    "mes": ("paths", "workpieces", "recipes", "limits", "jobs", "cell", "reports"),
}

#: The scopes each role may hold (a new token gets all of them unless narrowed).
ROLE_SCOPES: dict[str, tuple[str, ...]] = {
    role: tuple(
        s
        for s in SCOPES
        if (s.endswith(":read") and s.split(":")[0] in _READ_BY_ROLE[role])
        or (s.endswith(":write") and s.split(":")[0] in _WRITE_BY_ROLE[role])
        or role in EXTRA_SCOPES.get(s, ())
    )
    for role in ROLES
}


class ScopeError(ValueError):
    """A scope that does not exist or that the role may not hold; one line naming it."""


def check_scopes(role: str, scopes: Iterable[str]) -> tuple[str, ...]:
    """``scopes`` in canonical order; raises :class:`ScopeError` naming the first bad one."""
    wanted = list(dict.fromkeys(scopes))
    for scope in wanted:
        if scope not in SCOPES:
            raise ScopeError(f"scope: {scope!r} is not one of {', '.join(SCOPES)}")
        if scope not in ROLE_SCOPES[role]:
            raise ScopeError(f"scope: role {role!r} may not hold {scope!r}")
    return tuple(s for s in SCOPES if s in wanted)


def route_scope(path: str, method: str, prefix: str = "/api/v1") -> str | None:
    """The scope a request needs: ``"jobs:write"`` for ``POST /api/v1/jobs``; None if unscoped."""
    # Split rather than strip: behind a proxy the path may carry a root path before the prefix.
    rest = path.split(prefix, 1)[-1].strip("/")
    resource = rest.split("/", 1)[0]
    if resource in UNSCOPED:
        return None
    action = "read" if method.upper() in READ_METHODS else "write"
    return f"{resource}:{action}"
