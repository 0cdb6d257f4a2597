"""The 3D scene through the app: viser's page and its websocket, behind the user's session.

viser has no login of its own, so its server listens on loopback only and the browser reaches
it through these routes:

- ``GET /scene/`` (the cell) and ``GET /scene/{kind}/{id}/`` (a focus: ``workpiece``,
  ``path``, ``plan``, ``job``; a plan may add ``recipe-version/{n}/``) serve viser's client
  page from the installed package. The short forms ``/scene/?path=3`` and
  ``/scene/?plan=3&recipe_version=5`` redirect to ``/scene/path/3/`` and
  ``/scene/plan/3/recipe-version/5/``. Without a session the browser
  is sent to ``/login?next=…``; a script may use a bearer token with ``cell:read``.
- viser's client takes its websocket URL from the page URL: the page's address without the
  query and without the final slash (``getDefaultServerFromUrl`` in the client's
  ``App.tsx``), so ``/scene/path/3/`` connects to ``ws://host/scene/path/3``. That is why the
  focus is in the path: the query never reaches the websocket. The websocket authenticates
  the session cookie like ``/api/v1/cell/live`` (a live browser session, and an ``Origin``
  that is this host when there is one) and is closed with 1008 otherwise; no bearer tokens
  (a token's scopes could not be honoured by edits made in the scene). It then opens the
  upstream connection with a one-time ticket naming the user and the focus
  (:meth:`web.scene.server.SceneServer.admit`), relays frames both ways, re-checks the
  session every 10 s, and drops the client's share-URL requests (a public tunnel would
  bypass the login).

The page is sent with ``Content-Security-Policy: frame-ancestors 'self'; connect-src 'self'
data: blob:``: only this app may frame it, and the client's ``?websocket=`` parameter cannot
point it at another server. It carries one script of ours before viser's
(:data:`SESSION_GUARD`): once the app closed the connection because the session ended, it
stops viser's client from reconnecting every second (each attempt would be refused at the
handshake, a console error) and tells the embedding page.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import json
import logging
from collections.abc import AsyncIterator
from functools import cache
from typing import Annotated, Any
from urllib.parse import quote

import msgspec
import websockets
from fastapi import Depends, FastAPI, HTTPException, Request, WebSocket
from fastapi.responses import RedirectResponse, Response
from starlette.concurrency import run_in_threadpool
from starlette.websockets import WebSocketDisconnect, WebSocketState
from websockets.asyncio.client import ClientConnection, connect
from websockets.typing import Subprotocol

from app.api.deps import PERMISSION_ATTR, SESSION_ID, SessionDep, websocket_session_user
from app.api.routing import api_router
from app.config.settings import Settings
from app.db import session_scope
from app.models import User
from app.security import authenticate_token, authenticate_web_session, token_scopes
from app.services.jobs import READ_ROLES
from web.scene.edits import Focus, Viewer
from web.scene.server import SceneServer
from web.scene.viser_internals import SUBPROTOCOL_PREFIX, client_index_html

log = logging.getLogger("polishcell.scene")

__all__ = [
    "REAUTH_S",
    "SESSION_ENDED",
    "SESSION_GUARD",
    "install_scene",
    "router",
    "viser_index_html",
]

#: How often a scene connection re-checks its session (a logout ends it within this time).
REAUTH_S = 10.0
#: Client messages never relayed: a share URL opens a public tunnel past the login.
BLOCKED_MESSAGES = frozenset({"ShareUrlRequest", "ShareUrlDisconnect"})
_CSP = "frame-ancestors 'self'; connect-src 'self' data: blob:"


#: The close reason of a scene connection whose session ended (logged out, expired, revoked):
#: the page's guard (:data:`SESSION_GUARD`) stops viser's client reconnecting when it sees it.
SESSION_ENDED = "session ended: log in again"

#: Put before viser's own script in its page. viser's client reconnects every second while its
#: frame has the focus, for ever; after a logout each attempt would be refused at the handshake
#: (an HTTP 403, which Chromium logs as a console error). Its websocket lives in a web worker
#: the page talks to with ``{type: "retry"}`` messages and that answers ``{type: "closed",
#: closeReason}`` (viser's ``WebsocketInterface.tsx`` and ``WebsocketClientWorker.ts``): once
#: a connection was closed with :data:`SESSION_ENDED`, the guard drops the retries and tells
#: the embedding page ``{source: "polishcell-scene", type: "session-ended"}`` (same origin),
#: which can send the operator to the login. tests/browser/test_scene_browser.py pins it.
_GUARD_JS = """<script>
"use strict";
(() => {
  const ENDED = "@ENDED@";
  const Native = window.Worker;
  if (typeof Native !== "function") return;
  window.Worker = class extends Native {
    constructor(...args) {
      super(...args);
      this.polishcellEnded = false;
      this.addEventListener("message", (event) => {
        const d = event.data;
        if (this.polishcellEnded || !d || d.type !== "closed" || d.closeReason !== ENDED) return;
        this.polishcellEnded = true;
        window.polishcellSessionEnded = true;
        try {
          window.parent.postMessage(
            { source: "polishcell-scene", type: "session-ended" }, location.origin);
        } catch (_) { /* no parent to tell */ }
      });
    }
    postMessage(message, transfer) {
      if (this.polishcellEnded && message && message.type === "retry") return;
      if (transfer === undefined) return super.postMessage(message);
      return super.postMessage(message, transfer);
    }
  };
})();
</script>
"""
SESSION_GUARD = _GUARD_JS.replace('"@ENDED@"', json.dumps(SESSION_ENDED)).encode()


@cache
def viser_index_html() -> bytes:
    """viser's built client, a single self-contained page, with :data:`SESSION_GUARD` before
    its first script."""
    page = client_index_html()
    at = page.find(b"<script")
    if at < 0:
        raise RuntimeError("viser's page has no script: cannot put the session guard before it")
    return page[:at] + SESSION_GUARD + page[at:]


@cache
def _etag() -> str:
    return '"' + hashlib.sha256(viser_index_html()).hexdigest()[:32] + '"'


# --- who may open the page --------------------------------------------------------------------


def _page_user(request: Request, session: SessionDep) -> User | None:
    """The user behind a page request: a bearer token with ``cell:read`` or the session
    cookie; None without a credential (the page then redirects to the login)."""
    header = request.headers.get("authorization")
    if header is not None:
        scheme, _, token = header.partition(" ")
        found = authenticate_token(session, token.strip()) if scheme.lower() == "bearer" else None
        if found is None:
            raise HTTPException(401, "invalid, expired or revoked API token")
        if "cell:read" not in token_scopes(found[1]):
            raise HTTPException(403, "this API token lacks the scope 'cell:read'")
        user = found[0]
    else:
        sid = request.session.get(SESSION_ID)
        live = authenticate_web_session(session, sid) if isinstance(sid, str) and sid else None
        if live is None:
            return None
        user = live[0]
    if user.role not in READ_ROLES:
        raise HTTPException(403, f"role {user.role!r} may not open the scene")
    return user


setattr(_page_user, PERMISSION_ATTR, tuple(READ_ROLES))
PageUser = Annotated[User | None, Depends(_page_user)]


def _login(request: Request) -> Response:
    target = request.url.path + (f"?{request.url.query}" if request.url.query else "")
    return RedirectResponse(f"/login?next={quote(target, safe='')}", status_code=303)


def _page(request: Request) -> Response:
    headers = {
        "ETag": _etag(),
        "Cache-Control": "private, no-cache",
        "Content-Security-Policy": _CSP,
        "X-Frame-Options": "SAMEORIGIN",
        "X-Content-Type-Options": "nosniff",
        "Referrer-Policy": "same-origin",
    }
    if request.headers.get("if-none-match") == _etag():
        return Response(status_code=304, headers=headers)
    return Response(viser_index_html(), media_type="text/html; charset=utf-8", headers=headers)


@contextlib.asynccontextmanager
async def _lifespan(app: FastAPI) -> AsyncIterator[None]:
    scene: SceneServer = app.state.scene
    # POLISHCELL_SCENE=false: the routes stay (and refuse the websocket), no viser server
    # starts. The API test suite builds hundreds of apps; a viser server costs each ~0.5 s.
    if not app.state.settings.scene:
        yield
        return
    await run_in_threadpool(scene.start)
    try:
        yield
    finally:
        await run_in_threadpool(scene.stop)


router = api_router(include_in_schema=False, lifespan=_lifespan)


@router.get("/scene/")
def scene_page(request: Request, user: PageUser) -> Response:
    """The scene of the cell, or (``?path=3`` …) a redirect to a focus's page."""
    if user is None:
        return _login(request)
    try:
        focus = Focus.from_query(request.query_params)
    except ValueError as exc:
        raise HTTPException(404, str(exc)) from None
    if focus.id is not None:
        return RedirectResponse(focus.page_path, status_code=307)
    return _page(request)


@router.get("/scene/{kind}/{ident}/")
def scene_focus_page(request: Request, kind: str, ident: str, user: PageUser) -> Response:
    """The scene of one workpiece, path (teach), plan (preview) or job (run)."""
    return _focus_page(request, user, kind, ident, None)


@router.get("/scene/{kind}/{ident}/recipe-version/{version}/")
def scene_plan_page(
    request: Request, kind: str, ident: str, version: str, user: PageUser
) -> Response:
    """The plan of a path with the speeds of a recipe version (preview)."""
    return _focus_page(request, user, kind, ident, version)


@router.get("/scene/{kind}/{ident}/fit/{fit}/")
def scene_fit_page(request: Request, kind: str, ident: str, fit: str, user: PageUser) -> Response:
    """The plan of a path with another fit (preview)."""
    return _focus_page(request, user, kind, ident, None, fit)


@router.get("/scene/{kind}/{ident}/recipe-version/{version}/fit/{fit}/")
def scene_plan_fit_page(
    request: Request, kind: str, ident: str, version: str, fit: str, user: PageUser
) -> Response:
    """The plan of a path with a recipe version's speeds and another fit (preview)."""
    return _focus_page(request, user, kind, ident, version, fit)


def _focus_page(
    request: Request,
    user: User | None,
    kind: str,
    ident: str,
    version: str | None,
    fit: str | None = None,
) -> Response:
    if user is None:
        return _login(request)
    try:
        focus = Focus.parse(kind, ident, version, fit)
    except ValueError as exc:
        raise HTTPException(404, str(exc)) from None
    if focus.page_path != request.url.path:  # /scene/path/3/recipe-version/5/ is a plan
        return RedirectResponse(focus.page_path, status_code=307)
    return _page(request)


# --- the websocket ----------------------------------------------------------------------------


def _session_user(websocket: WebSocket) -> tuple[int, str, str] | None:
    """``(id, username, role)`` behind the websocket's session cookie, or None."""
    with session_scope(websocket.app.state.engine) as session:
        user = websocket_session_user(websocket, session)
        if user is None or user.role not in READ_ROLES:
            return None
        return user.id, user.username, user.role


def _relayed(frame: bytes) -> bool:
    """Whether a client frame goes on to viser (not a blocked message, decodable)."""
    try:
        message = msgspec.msgpack.decode(frame)
    except msgspec.DecodeError:
        return False
    return isinstance(message, dict) and message.get("type") not in BLOCKED_MESSAGES


async def _browser_to_viser(websocket: WebSocket, upstream: ClientConnection) -> None:
    while True:
        message = await websocket.receive()
        if message["type"] == "websocket.disconnect":
            return
        frame = message.get("bytes")
        if frame is not None and _relayed(frame):
            await upstream.send(frame)


async def _viser_to_browser(websocket: WebSocket, upstream: ClientConnection) -> None:
    async for frame in upstream:
        if isinstance(frame, bytes):
            await websocket.send_bytes(frame)
        else:
            await websocket.send_text(frame)


async def _watch_session(websocket: WebSocket) -> str:
    while True:
        await asyncio.sleep(REAUTH_S)
        if await run_in_threadpool(_session_user, websocket) is None:
            return SESSION_ENDED


async def _scene_socket(
    websocket: WebSocket,
    kind: str | None,
    ident: str | None,
    version: str | None = None,
    fit: str | None = None,
) -> None:
    who = await run_in_threadpool(_session_user, websocket)
    if who is None:
        await websocket.close(code=1008, reason="not authenticated")
        return
    try:
        focus = Focus.parse(kind, ident, version, fit)
    except ValueError as exc:
        await websocket.close(code=1008, reason=str(exc)[:120])
        return
    scene: SceneServer | None = getattr(websocket.app.state, "scene", None)
    if scene is None or not scene.running:
        await websocket.close(code=1011, reason="the scene is not running")
        return
    ticket = scene.admit(Viewer(*who, focus))
    offered = [
        p for p in websocket.scope.get("subprotocols", []) if p.startswith(SUBPROTOCOL_PREFIX)
    ]
    try:
        upstream = await connect(
            scene.upstream_url(ticket),
            subprotocols=[Subprotocol(p) for p in offered[:1]] or None,
            compression=None,
            max_size=None,
            open_timeout=5.0,
        )
    except (OSError, TimeoutError, websockets.exceptions.WebSocketException) as exc:
        scene.forget(ticket)
        log.warning("scene: cannot reach the viser server: %s", exc)
        await websocket.close(code=1011, reason="the scene is not reachable")
        return
    close_code: int = 1000
    close_reason: str = ""
    tasks: list[asyncio.Task[Any]] = []
    try:
        await websocket.accept(subprotocol=upstream.subprotocol)
        tasks = [
            asyncio.create_task(_browser_to_viser(websocket, upstream)),
            asyncio.create_task(_viser_to_browser(websocket, upstream)),
            asyncio.create_task(_watch_session(websocket)),
        ]
        done, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        for task in pending:
            task.cancel()
        await asyncio.gather(*pending, return_exceptions=True)
        if tasks[2] in done and not tasks[2].cancelled() and tasks[2].exception() is None:
            close_code, close_reason = 1008, str(tasks[2].result())
        elif tasks[1] in done and upstream.close_code is not None:
            close_code, close_reason = upstream.close_code, upstream.close_reason or ""
        for task in done:
            if not task.cancelled() and task.exception() is not None:
                error = task.exception()
                if not isinstance(
                    error, WebSocketDisconnect | websockets.exceptions.ConnectionClosed
                ):
                    log.warning("scene: relay ended: %r", error)
    finally:
        for task in tasks:  # still running if this handler itself was cancelled
            task.cancel()
        scene.forget(ticket)
        await upstream.close()
        if websocket.application_state != WebSocketState.DISCONNECTED:
            with contextlib.suppress(RuntimeError, WebSocketDisconnect):
                await websocket.close(code=_sendable(close_code), reason=close_reason[:120])


def _sendable(code: int) -> int:
    """A close code a server may send (1005/1006/1015 are reserved for reporting)."""
    return 1000 if code in (1005, 1006, 1015) else code


@router.websocket("/scene")
async def scene_socket(websocket: WebSocket) -> None:
    """viser's websocket for ``/scene/`` (the cell)."""
    await _scene_socket(websocket, None, None)


@router.websocket("/scene/{kind}/{ident}")
async def scene_focus_socket(websocket: WebSocket, kind: str, ident: str) -> None:
    """viser's websocket for ``/scene/{kind}/{ident}/``."""
    await _scene_socket(websocket, kind, ident)


@router.websocket("/scene/{kind}/{ident}/recipe-version/{version}")
async def scene_plan_socket(websocket: WebSocket, kind: str, ident: str, version: str) -> None:
    """viser's websocket for ``/scene/plan/{ident}/recipe-version/{version}/``."""
    await _scene_socket(websocket, kind, ident, version)


@router.websocket("/scene/{kind}/{ident}/fit/{fit}")
async def scene_fit_socket(websocket: WebSocket, kind: str, ident: str, fit: str) -> None:
    """viser's websocket for ``/scene/plan/{ident}/fit/{fit}/``."""
    await _scene_socket(websocket, kind, ident, None, fit)


@router.websocket("/scene/{kind}/{ident}/recipe-version/{version}/fit/{fit}")
async def scene_plan_fit_socket(
    websocket: WebSocket, kind: str, ident: str, version: str, fit: str
) -> None:
    """viser's websocket for ``/scene/plan/{ident}/recipe-version/{version}/fit/{fit}/``."""
    await _scene_socket(websocket, kind, ident, version, fit)


# --- installing -------------------------------------------------------------------------------


def install_scene(app: FastAPI, settings: Settings, **options: Any) -> SceneServer:
    """Add the scene to ``app`` (built by :func:`app.main.create_app`): the server as
    ``app.state.scene``, these routes, and its start and stop in the app's lifespan (inside
    the cell runtime's: the scene starts after it and stops before it). ``options`` go to
    :class:`SceneServer` (``max_hz``, ``poll_s``)."""
    scene = SceneServer(app.state.cell, app.state.engine, settings.data_dir, **options)
    app.state.scene = scene
    app.include_router(router)
    return scene
