"""A browser that leaves a page while the live feed authenticates is not an error.

Every page navigation closes the page's ``/cell/live`` websocket, often before the endpoint
has accepted it: uvicorn then fails the accept's send, Starlette raises
``WebSocketDisconnect(1006)``, and an endpoint that let it escape had uvicorn log a 40-line
traceback per navigation (issue 19).
"""

from __future__ import annotations

import asyncio
import logging
from types import SimpleNamespace
from typing import Any

import pytest
from starlette.websockets import WebSocketDisconnect

from app.api import cell as cell_api
from app.live import LiveHub


class LeftBeforeAccept:
    """The websocket of a page that was already left: accepting it fails as uvicorn's does."""

    def __init__(self) -> None:
        runtime = SimpleNamespace(live=LiveHub(), snapshot=None, status=dict)
        self.app = SimpleNamespace(state=SimpleNamespace(cell=runtime))
        self.query_params: dict[str, str] = {}
        self.sent: list[Any] = []

    async def accept(self) -> None:
        raise WebSocketDisconnect(code=1006)

    async def send_text(self, text: str) -> None:
        self.sent.append(text)

    async def close(self, code: int = 1000, reason: str | None = None) -> None:
        self.sent.append(("close", code))


def test_a_client_gone_before_the_accept_ends_the_feed_quietly(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    user = SimpleNamespace(username="op", role="operator")
    monkeypatch.setattr(cell_api, "_authenticate", lambda websocket: user)
    ws = LeftBeforeAccept()
    with caplog.at_level(logging.DEBUG):
        asyncio.run(cell_api.live(ws))  # type: ignore[arg-type]
    assert ws.sent == []  # nothing sent to a client that is gone
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]
