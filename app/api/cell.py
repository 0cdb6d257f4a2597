"""``/api/v1/cell``: the served cell's state, moving it by hand, and its live data.

Everyone signed in reads the cell and may press stop (``POST /cell/stop``: stopping is always
safe; it reaches the worker before anything else, see :func:`stop`) or halt (``/cell/abort``,
the same path). Operators and admins jog
(hold-to-run: ``/cell/jog`` starts, ``/cell/jog/refresh`` every ~100 ms keeps it going, it
stops 200 ms after the last one), switch freedrive, record the current pose into a path,
zero the sensor, reset a latched fault (``/cell/fault/reset``, once the robot and the tool are
free) and back the tool off the part (``/cell/back-off``). Every change is audited, except jog
refreshes (:mod:`app.services.cell`).

``/api/v1/cell/live`` is a websocket: a ``hello`` with the cell's status, then JSON messages —
``snapshot`` (≤ 30 Hz, or the ``hz`` the client asks for), ``phase``, ``job_finished``,
``fault``, ``mode``, ``worker``, ``refused``, ``metrics`` (a job's metrics are stored),
``stop`` (the worker's answer to a stop) and ``gap`` (the client fell behind and missed that
many events). It authenticates like any request: the session cookie (and then the ``Origin``
must be this host: a page elsewhere cannot borrow the cookie) or a bearer token with
``cell:read``.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections.abc import Callable
from typing import Annotated, Any

from fastapi import Depends, Request, Response, WebSocket
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool
from starlette.websockets import WebSocketDisconnect, WebSocketState

from app.api.cell_schemas import BackOffBody, CellStatus, FreedriveBody, JogBody, RecordBody
from app.api.credential_cache import TTL_S, Credential, read_credential
from app.api.deps import (
    SESSION_ID,
    CurrentUser,
    SessionDep,
    StopUser,
    request_arrival_ns,
    require_roles,
    require_stop_roles,
    websocket_session_user,
)
from app.api.path_schemas import WaypointPublic
from app.api.problems import PROBLEM_JSON
from app.api.routing import api_router
from app.api.stop_gate import posted_stop
from app.db import session_scope
from app.models import User
from app.security import authenticate_token, authenticate_web_session, hash_token, token_scopes
from app.services import cell as svc
from app.services.jobs import READ_ROLES

router = api_router(prefix="/cell", tags=["cell"])

READ = require_roles(*READ_ROLES)
# Read scope: whoever may watch the cell may stop it (stopping is always safe), the MES too.
STOP = require_stop_roles(*svc.STOP_ROLES, scope="cell:read")
CONTROL = require_roles(*svc.CONTROL_ROLES)

#: How often a live connection re-checks that its credential is still valid (a logout or a
#: revoked token ends the feed within this time).
REAUTH_S = 10.0
#: How often the feed reads its credential into the cache for a STOP (below its TTL).
WARM_S = TTL_S * 0.6
MAX_LIVE_HZ = 30.0


def _problem(description: str, detail: str, status: int) -> dict[str, Any]:
    title = {409: "Conflict", 503: "Service Unavailable", 404: "Not Found"}[status]
    return {
        "description": description,
        "content": {
            PROBLEM_JSON: {
                "schema": {"$ref": "#/components/schemas/Problem"},
                "example": {"title": title, "status": status, "detail": detail},
            }
        },
    }


_503 = _problem(
    "the cell's worker is not running (it restarts by itself) or did not answer",
    "cannot jog: the cell's worker is restarting (the worker process died (killed by signal 9))",
    503,
)
_409 = _problem(
    "the cell is busy (a job, a jog, freedrive) and refused",
    "the cell refused: the cell is in job",
    409,
)


def get_runtime(request: Request) -> svc.CellRuntime:
    runtime: svc.CellRuntime = request.app.state.cell
    return runtime


Runtime = Annotated[svc.CellRuntime, Depends(get_runtime)]


@router.get("", dependencies=[READ])
def get_cell(runtime: Runtime, user: CurrentUser) -> CellStatus:
    """The cell, its worker, and the latest live snapshot (pose, force, mode, safety state)."""
    return CellStatus.model_validate(runtime.status())


@router.post("/stop", dependencies=[STOP], responses={503: _503})
async def stop(request: Request, user: StopUser) -> CellStatus:
    """Stop whatever moves: a job ramps its force down and retracts, a jog stops.

    Reaches the worker before anything else (no request slot, no writer, no database, no
    threadpool step: docs/api.md "Stops"); the audit row follows.
    """
    runtime: svc.CellRuntime = request.app.state.cell
    touches = getattr(request.state, "touches", None)
    status = runtime.stop_now(user, request_arrival_ns(request), touches, posted_stop(request))
    return CellStatus.model_validate(status)


@router.post("/abort", dependencies=[STOP], responses={503: _503})
async def abort(request: Request, user: StopUser) -> CellStatus:
    """Halt whatever moves now: no ramp-down, no retract; the tool stays where it is (it may
    still press on the part). A job ends ``stopped`` ("aborted"). The same path as a stop."""
    runtime: svc.CellRuntime = request.app.state.cell
    touches = getattr(request.state, "touches", None)
    status = runtime.abort_now(user, request_arrival_ns(request), touches, posted_stop(request))
    return CellStatus.model_validate(status)


@router.post("/jog", dependencies=[CONTROL], responses={409: _409, 503: _503})
def jog(body: JogBody, runtime: Runtime, user: CurrentUser, session: SessionDep) -> CellStatus:
    """Start or change a hold-to-run jog; 422 above the cell's jog speed limits."""
    request = svc.JogRequest(body.linear_mm_per_s, body.angular_rad_per_s, body.frame)
    return CellStatus.model_validate(runtime.jog(session, user, request))


@router.post("/jog/refresh", status_code=204, dependencies=[CONTROL], responses={503: _503})
def jog_refresh(runtime: Runtime, user: CurrentUser) -> Response:
    """Keep the jog going (the button is still held); not audited."""
    runtime.jog_refresh(user)
    return Response(status_code=204)


@router.post("/jog/stop", dependencies=[CONTROL], responses={503: _503})
def jog_stop(runtime: Runtime, user: CurrentUser, session: SessionDep) -> CellStatus:
    """End the jog now (the button was released)."""
    return CellStatus.model_validate(runtime.jog_stop(session, user))


@router.post("/freedrive", dependencies=[CONTROL], responses={409: _409, 503: _503})
def freedrive(
    body: FreedriveBody, runtime: Runtime, user: CurrentUser, session: SessionDep
) -> CellStatus:
    """Hand-guiding on or off; refused (409) while a job or a jog runs."""
    return CellStatus.model_validate(runtime.freedrive(session, user, body.on))


@router.post(
    "/record",
    status_code=201,
    dependencies=[CONTROL],
    responses={
        404: _problem("no such path", "no path 3", 404),
        409: _409,
        503: _503,
    },
)
def record(
    body: RecordBody, runtime: Runtime, user: CurrentUser, session: SessionDep
) -> WaypointPublic:
    """Append the robot's actual TCP pose to a path as a hand-guided waypoint."""
    return WaypointPublic.model_validate(runtime.record(session, user, body.path_id))


@router.post("/zero-sensor", dependencies=[CONTROL], responses={409: _409, 503: _503})
def zero_sensor(runtime: Runtime, user: CurrentUser, session: SessionDep) -> CellStatus:
    """Bias the force sensor at its current load; refused (409) during a job."""
    return CellStatus.model_validate(runtime.zero_sensor(session, user))


_409_RESET = _problem(
    "the fault may not be reset yet: the answer names every condition not met",
    "the cell refused: cannot reset the fault yet: the robot is in protective stop: clear it "
    "on the robot first; the tool presses on the part with 10.2 N (more than the contact "
    "threshold of 2 N): back it off first",
    409,
)


@router.post("/fault/reset", dependencies=[CONTROL], responses={409: _409_RESET, 503: _503})
def reset_fault(runtime: Runtime, user: CurrentUser, session: SessionDep) -> CellStatus:
    """Acknowledge and clear the latched fault (audited: who and when). Allowed only when the
    cell idles, the robot's link is up and it is not stopped, and the tool is off the part
    (force at most ``contact_threshold_n``); nothing resumes by itself."""
    return CellStatus.model_validate(runtime.reset_fault(session, user))


@router.post("/back-off", dependencies=[CONTROL], responses={409: _409, 503: _503})
def back_off(
    body: BackOffBody, runtime: Runtime, user: CurrentUser, session: SessionDep
) -> CellStatus:
    """The idle tool backs off ``distance_mm`` straight along minus its own axis (at the
    cell's fault retract speed), then holds; refused (409) while anything moves or when the
    robot cannot move. A stop ends it where it is."""
    return CellStatus.model_validate(runtime.back_off(session, user, body.distance_mm))


# --- the live feed ----------------------------------------------------------------------------


def _authenticate(websocket: WebSocket) -> User | None:
    """The user behind a websocket's credential (as :func:`app.api.deps.current_user`)."""
    engine = websocket.app.state.engine
    header = websocket.headers.get("authorization")
    with session_scope(engine) as session:
        if header is not None:
            scheme, _, token = header.partition(" ")
            if scheme.lower() != "bearer" or not token.strip():
                return None
            found = authenticate_token(session, token.strip())
            if found is None or "cell:read" not in token_scopes(found[1]):
                return None
            user = found[0]
        else:
            found_user = websocket_session_user(websocket, session)
            if found_user is None:
                return None
            user = found_user
        if user.role not in READ_ROLES:
            return None
        session.expunge(user)
        return user


def _read_for_stops(websocket: WebSocket) -> tuple[tuple[str, str], Credential] | None:
    """The websocket's credential as the HTTP routes cache it (key and entry), or None.

    An operator's page holds the live feed open and may send nothing else for minutes; its
    STOP would then find the session's cache entry expired and be read on the stop path's
    threads before it reaches the worker. The feed reads it again more often than the cache
    forgets it (:data:`WARM_S`), so that STOP finds it cached and the stop gate writes it
    before routing (app/api/stop_gate.py). Only reads; the feed's own check stays
    :func:`_authenticate`.
    """
    header = websocket.headers.get("authorization")
    authenticate: Callable[[Session, str], Any]
    if header is not None:
        scheme, _, secret = header.partition(" ")
        secret = secret.strip()
        if scheme.lower() != "bearer" or not secret:
            return None
        kind, authenticate = "token", authenticate_token
    else:
        sid = websocket.session.get(SESSION_ID) if "session" in websocket.scope else None
        if not isinstance(sid, str) or not sid:
            return None
        kind, secret, authenticate = "session", sid, authenticate_web_session
    with session_scope(websocket.app.state.engine) as session:
        found = read_credential(authenticate, session, secret)
    return None if found is None else ((kind, hash_token(secret)), found)


async def _keep_fresh_for_stops(websocket: WebSocket) -> None:
    fresh = await run_in_threadpool(_read_for_stops, websocket)
    if fresh is not None:
        # On the event loop: the cache is the loop's (app/api/credential_cache.py).
        websocket.app.state.credentials.put(*fresh)


def _hz(websocket: WebSocket) -> float:
    try:
        hz = float(websocket.query_params.get("hz", MAX_LIVE_HZ))
    except ValueError:
        return MAX_LIVE_HZ
    return min(max(hz, 0.2), MAX_LIVE_HZ) if hz == hz else MAX_LIVE_HZ


@router.websocket("/live")
async def live(websocket: WebSocket) -> None:
    """The live feed (module docstring); closes with 1008 without a valid credential."""
    user = await run_in_threadpool(_authenticate, websocket)
    if user is None:
        await websocket.close(code=1008, reason="not authenticated")
        return
    runtime: svc.CellRuntime = websocket.app.state.cell
    hub = runtime.live
    try:
        await websocket.accept()
    except (WebSocketDisconnect, RuntimeError):
        # The page was left while its credential was read (every navigation does this): a
        # client leaving is not an error, and uvicorn would log the escape as a traceback.
        return
    period = 1.0 / _hz(websocket)
    seq = hub.seq
    hello = {"type": "hello", "user": user.username, "role": user.role, **runtime.status()}
    checked = warmed = time.monotonic()
    closed = asyncio.Event()

    async def watch_close() -> None:
        # Reading is the only way to learn that the client went away while nothing is sent.
        try:
            while True:
                message = await websocket.receive()
                if message["type"] == "websocket.disconnect":
                    break
        except (WebSocketDisconnect, RuntimeError):
            pass
        closed.set()

    watcher = asyncio.create_task(watch_close())
    try:
        await websocket.send_text(json.dumps(hello, default=str))
        last_snapshot = 0.0
        while not closed.is_set():
            seq, messages, missed = await hub.wait(seq, 1.0)
            if missed:
                await websocket.send_text(json.dumps({"type": "gap", "missed": missed}))
            now = time.monotonic()
            for message in messages:
                if message.get("type") == "snapshot":
                    if now - last_snapshot < period * 0.9:
                        continue
                    last_snapshot = now
                await websocket.send_text(json.dumps(message, allow_nan=False))
            if now - warmed > WARM_S:
                warmed = now
                await _keep_fresh_for_stops(websocket)
            if now - checked > REAUTH_S:
                checked = now
                if await run_in_threadpool(_authenticate, websocket) is None:
                    await websocket.close(code=1008, reason="credential revoked or expired")
                    return
            # At most ``hz`` wake-ups a second: a 30 Hz snapshot stream to a 5 Hz client
            # costs 5 sends, not 30 skipped wake-ups.
            await asyncio.sleep(min(period, 0.2) if runtime.snapshot is not None else 0)
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        watcher.cancel()
        if websocket.application_state != WebSocketState.DISCONNECTED:
            with contextlib.suppress(RuntimeError):
                await websocket.close()
