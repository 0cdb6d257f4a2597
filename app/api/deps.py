"""Dependencies: the database session, the current user and every route's permission marker.

A request authenticates with a bearer API token (``Authorization: Bearer …``) or with the
session cookie set at login. The cookie (signed) carries only a random session id; the session
itself is a database row (:class:`app.models.WebSession`), so logging out, a password change or
deactivating the user revokes every copy of the cookie. A credential that authenticated is
remembered for a few seconds (:mod:`app.api.credential_cache`); any such change ends that at
once. A mutating request authenticated by the cookie must carry the session's CSRF token in
``X-CSRF-Token``; bearer requests are exempt, a browser never adds that header on its own.

Every route declares its permission with :func:`public`, :func:`require_roles` or
:func:`require_stop_roles`; the app refuses to start with a route that has none
(:func:`unmarked_routes`). A token must also hold the route's scope (:mod:`app.scopes`).

The stop routes authenticate with :func:`stop_user`: the same credentials, CSRF and roles,
but no request session, no threadpool step and no shared connection (docs/api.md, "Stops").
"""

from __future__ import annotations

import functools
import hmac
import inspect
from collections.abc import AsyncIterator, Awaitable, Callable, Iterable, Iterator
from contextvars import ContextVar
from typing import Annotated, Any

import fastapi.routing
from fastapi import Depends, FastAPI, HTTPException, Request, WebSocket
from fastapi.concurrency import run_in_threadpool
from fastapi.dependencies.models import Dependant
from fastapi.routing import APIRoute
from sqlalchemy.orm import Session

from app.api.concurrency import arrival_ns
from app.api.credential_cache import Credential, CredentialCache, read_credential
from app.db import WRITE_OPTION, SessionLocal
from app.models import ROLES, User
from app.scopes import route_scope
from app.security import (
    authenticate_token,
    authenticate_web_session,
    hash_token,
    touch_later,
)

PERMISSION_ATTR = "__polishcell_permission__"
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
CSRF_HEADER = "X-CSRF-Token"
#: The key of the session id in the signed cookie.
SESSION_ID = "sid"
_BEARER = {"WWW-Authenticate": "Bearer"}


class RequestDb:
    """The request's database session and who finishes it.

    FastAPI runs each sync dependency and the sync endpoint in a threadpool step of its own,
    and a step costs a thread switch and a GIL hand-off each way (0.4-0.5 ms of CPU here,
    more under load). So the session is made on the event loop (no I/O: it connects on first
    use) and finished in the endpoint's own step by :func:`finishing`; only a request whose
    endpoint did not run to its end (an error, an async endpoint) pays a step for it here.
    """

    __slots__ = ("done", "request", "session")

    def __init__(self, session: Session, request: Request) -> None:
        self.session = session
        self.request = request
        self.done = False

    def finish(self, ok: bool) -> None:
        """Commit (``ok``) or roll back, close, then write the credential's last-use time."""
        if self.done:
            return
        self.done = True
        try:
            if ok:
                self.session.commit()
            else:
                self.session.rollback()
        except BaseException:
            self.session.rollback()
            raise
        finally:
            self.session.close()
        if ok:
            touch_later(self.request.app.state.engine, self.request)


#: The current request's :class:`RequestDb` (each request runs in a task, so a context, of its
#: own; the threadpool runs a step in a copy of it, so the endpoint's step sees it too).
_request_db: ContextVar[RequestDb | None] = ContextVar("polishcell_request_db", default=None)


async def get_session(request: Request) -> AsyncIterator[Session]:
    """A session on the app's engine: committed when the endpoint returns, else rolled back.

    A mutating request's transaction is a write transaction from its start (on SQLite:
    ``BEGIN IMMEDIATE``), so it never fails half-way upgrading a read lock.
    """
    engine = request.app.state.engine
    if request.method not in SAFE_METHODS:
        engine = engine.execution_options(**{WRITE_OPTION: True})
    db = RequestDb(SessionLocal(bind=engine), request)
    _request_db.set(db)
    try:
        yield db.session
    except BaseException:
        if not db.done:
            await run_in_threadpool(db.finish, False)
        raise
    finally:
        _request_db.set(None)
    if not db.done:
        await run_in_threadpool(db.finish, True)


def finishing(endpoint: Callable[..., Any]) -> Callable[..., Any]:
    """A sync ``endpoint`` as an async one that runs it and finishes the request's session in
    one threadpool step (see :class:`RequestDb`). Being async also spares the step FastAPI
    takes to validate a sync endpoint's return value against its response model. An async
    endpoint is returned as it is."""
    if inspect.iscoroutinefunction(endpoint) or not inspect.isfunction(endpoint):
        return endpoint

    def call_and_finish(args: tuple[Any, ...], kwargs: dict[str, Any]) -> Any:
        result = endpoint(*args, **kwargs)
        db = _request_db.get()
        if db is not None:
            db.finish(True)
        return result

    @functools.wraps(endpoint)
    async def run(*args: Any, **kwargs: Any) -> Any:
        return await run_in_threadpool(call_and_finish, args, kwargs)

    return run


# scope="function": a session its endpoint did not finish is finished before the response is
# sent, not after.
SessionDep = Annotated[Session, Depends(get_session, scope="function")]


def _unauthorized(detail: str) -> HTTPException:
    return HTTPException(401, detail, headers=_BEARER)


#: Reads an uncached credential: ``(authenticate, secret) → Credential | None``.
CredentialReader = Callable[[Callable[[Session, str], Any], str], Awaitable[Credential | None]]


async def _credential(request: Request, read: CredentialReader) -> Credential:
    """The request's credential (bearer token first, then the session cookie with its CSRF
    header on a mutating request), from ``app.state.credentials`` when it authenticated a
    moment ago (:mod:`app.api.credential_cache`), else by ``read`` (and kept); else 401/403."""
    cache: CredentialCache = request.app.state.credentials

    async def cached(key: tuple[str, str], authenticate: Any, secret: str) -> Credential | None:
        found = cache.get(key)
        if found is None:
            found = await read(authenticate, secret)
            if found is not None:
                cache.put(key, found)
        return found

    header = request.headers.get("authorization")
    if header is not None:
        scheme, _, token = header.partition(" ")
        token = token.strip()
        if scheme.lower() != "bearer" or not token:
            raise _unauthorized("Authorization must be 'Bearer <token>'")
        found = await cached(("token", hash_token(token)), authenticate_token, token)
        if found is None:
            raise _unauthorized("invalid, expired or revoked API token")
        request.state.auth = "token"
        request.state.token_scopes = found.scopes
    else:
        sid = request.session.get(SESSION_ID)
        if not isinstance(sid, str) or not sid:
            raise _unauthorized("not authenticated")
        found = await cached(("session", hash_token(sid)), authenticate_web_session, sid)
        if found is None:
            request.session.clear()
            raise _unauthorized("session expired or revoked: log in again")
        if request.method not in SAFE_METHODS:
            sent = request.headers.get(CSRF_HEADER, "")
            if not hmac.compare_digest((found.csrf_token or "").encode(), sent.encode()):
                raise HTTPException(403, f"missing or wrong {CSRF_HEADER} header")
        request.state.auth = "session"
        request.state.web_session_id = found.row_id
    found.note_touch(request)
    return found


async def current_user(request: Request, session: SessionDep) -> User:
    """The authenticated user (bearer token first, then the session cookie), else 401.

    A credential that authenticated a moment ago comes from ``app.state.credentials``
    (:mod:`app.api.credential_cache`) with no query and no threadpool step; any other is read
    in one step. The user is the request session's own copy (``merge(load=False)``: no query).
    """

    async def read(authenticate: Callable[[Session, str], Any], secret: str) -> Credential | None:
        return await run_in_threadpool(read_credential, authenticate, session, secret)

    found = await _credential(request, read)
    return session.merge(found.user, load=False)


CurrentUser = Annotated[User, Depends(current_user)]


async def stop_user(request: Request) -> User:
    """:func:`current_user` for the stop routes, with nothing that can queue behind other work.

    A cached credential needs no query; an uncached one is read on the stop path's own
    threads and engine (:class:`app.services.stop_path.StopReads`), never the request
    threadpool, the shared pool or, on SQLite, the write transaction every other mutating
    request opens. The rules are :func:`current_user`'s (the same function checks them). The
    user is the cached detached copy (the stop path only reads it); the credential's last-use
    time goes with the stop's audit row (``request.state.touches``).
    """
    reads = request.app.state.cell.stop_reads

    async def read(authenticate: Callable[[Session, str], Any], secret: str) -> Credential | None:
        found: Credential | None = await reads.run(_read_credential, authenticate, secret)
        return found

    return (await _credential(request, read)).user


def _read_credential(
    session: Session, authenticate: Callable[[Session, str], Any], secret: str
) -> Credential | None:
    return read_credential(authenticate, session, secret)


StopUser = Annotated[User, Depends(stop_user)]


class _NotCachedError(Exception):
    pass


async def cached_credential(request: Request) -> Credential | None:
    """The request's credential if the cache holds it, reading nothing; else None.

    The stop gate's (:mod:`app.api.stop_gate`): 401/403 as :func:`_credential` for a
    credential it refuses (a wrong CSRF token), None where the route would have to read.
    """

    async def not_cached(authenticate: Callable[[Session, str], Any], secret: str) -> None:
        raise _NotCachedError

    try:
        return await _credential(request, not_cached)
    except _NotCachedError:
        return None


def _check_stop(user: User, request: Request, roles: tuple[str, ...], scope: str | None) -> None:
    # The stop path's user is the cached copy: refuse one deactivated since (a 403 as for a
    # role, like before the check was shared).
    if not user.active:
        raise HTTPException(403, f"role {user.role!r} may not do this")
    _authorize(user, request, roles, scope)


def stop_allowed(user: User, request: Request, roles: tuple[str, ...]) -> bool:
    """Whether :func:`require_stop_roles` with ``roles`` (and the route's scope) admits
    ``user``: the stop gate asks before it writes the stop word."""
    try:
        _check_stop(user, request, roles, None)
    except HTTPException:
        return False
    return True


def request_arrival_ns(request: Request) -> int:
    """When the request reached the app (CLOCK_MONOTONIC, ns; :mod:`app.api.concurrency`)."""
    return arrival_ns(request.scope)


def websocket_session_user(websocket: WebSocket, session: Session) -> User | None:
    """The user behind a websocket's session cookie, or None.

    A browser sends cookies with a websocket handshake to any page's request, so the
    ``Origin`` must be this host: a page on another site cannot borrow the cookie (a client
    that is not a browser sends no Origin and has no cookie to borrow).
    """
    sid = websocket.session.get(SESSION_ID) if "session" in websocket.scope else None
    if not isinstance(sid, str) or not sid:
        return None
    origin = websocket.headers.get("origin")
    if origin is not None and origin.split("://", 1)[-1].rstrip("/") != websocket.headers.get(
        "host", ""
    ):
        return None
    live = authenticate_web_session(session, sid)
    return None if live is None else live[0]


def _mark(fn: Callable[..., Any], permission: object) -> Callable[..., Any]:
    setattr(fn, PERMISSION_ATTR, permission)
    return fn


def public() -> Any:
    """The marker of a route anyone may call (health, login)."""

    # async: no I/O, so no threadpool hop (each costs a thread switch per request).
    async def _public() -> None:
        return None

    return Depends(_mark(_public, "public"))


def require_roles(*roles: str, scope: str | None = None) -> Any:
    """A dependency that admits an authenticated user with one of ``roles`` (else 403).

    A token must also hold ``scope``, by default the one :func:`app.scopes.route_scope` derives
    from the request (``jobs:write`` for ``POST /api/v1/jobs``).
    """
    _known_roles("require_roles", roles)

    # async: a check on values already loaded; a sync one would cost a threadpool hop.
    async def _require(user: CurrentUser, request: Request) -> User:
        _authorize(user, request, roles, scope)
        return user

    return Depends(_mark(_require, tuple(roles)))


def _known_roles(name: str, roles: tuple[str, ...]) -> None:
    unknown = [r for r in roles if r not in ROLES]
    if not roles or unknown:
        raise ValueError(f"{name}: unknown or no roles {unknown or roles}")


def _authorize(user: User, request: Request, roles: tuple[str, ...], scope: str | None) -> None:
    """403 unless ``user`` has one of ``roles`` and a token holds ``scope`` (by default the
    one :func:`app.scopes.route_scope` derives from the request)."""
    if user.role not in roles:
        raise HTTPException(403, f"role {user.role!r} may not do this")
    if getattr(request.state, "auth", None) == "token":
        needed = scope or route_scope(request.url.path, request.method)
        if needed is not None and needed not in request.state.token_scopes:
            raise HTTPException(403, f"this API token lacks the scope {needed!r}")


def require_stop_roles(*roles: str, scope: str | None = None) -> Any:
    """:func:`require_roles` on :func:`stop_user`: the same roles and scopes, for the routes
    that stop the cell (nothing on their way may queue behind other requests)."""
    _known_roles("require_stop_roles", roles)

    async def _require_stop(user: StopUser, request: Request) -> User:
        _check_stop(user, request, roles, scope)
        return user

    return Depends(_mark(_require_stop, tuple(roles)))


def authenticated() -> Any:
    """Any signed-in user, whatever the role."""
    return require_roles(*ROLES)


def _permissions(dependant: Dependant) -> list[object]:
    found = []
    for dep in dependant.dependencies:
        if dep.call is not None and hasattr(dep.call, PERMISSION_ATTR):
            found.append(getattr(dep.call, PERMISSION_ATTR))
        found.extend(_permissions(dep))
    return found


def api_routes(app: FastAPI) -> Iterator[tuple[str, set[str], Dependant]]:
    """``(path, methods, dependant)`` of every API route as served, included routers resolved.

    Newer FastAPI keeps included routers as nodes in ``app.routes``
    (``fastapi.routing.iter_route_contexts`` resolves them, with the router-level
    dependencies); older versions copy the routes flat into ``app.routes``.
    """
    iterate = getattr(fastapi.routing, "iter_route_contexts", None)
    contexts: Iterable[Any] = iterate(app.routes) if iterate is not None else app.routes
    for ctx in contexts:
        if isinstance(getattr(ctx, "original_route", ctx), APIRoute):
            yield str(ctx.path), set(ctx.methods or ()), ctx.dependant


def route_permissions(app: FastAPI) -> dict[str, list[object]]:
    """``METHOD path`` → the permission markers of that route (empty: none declared)."""
    return {
        f"{','.join(sorted(methods))} {path}": _permissions(dependant)
        for path, methods, dependant in api_routes(app)
    }


def unmarked_routes(app: FastAPI) -> list[str]:
    """``METHOD path`` of every API route that declares no permission."""
    return [route for route, marks in route_permissions(app).items() if not marks]
