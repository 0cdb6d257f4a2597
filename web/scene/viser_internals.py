"""Everything the scene uses of viser beyond its public API, in one place.

viser (the version the lock pins) gives no public way to see a client's upgrade request, to
serve its built client behind another page, or to keep its start-up banner off a log. Each of
those reaches past the API here, and only here; ``tests/app/test_scene.py`` pins each one
against the installed viser, so an upgrade that moves them fails there, by name, rather than
in a browser:

- :func:`live_connection`: ``ViserServer._websock_server._live_connections`` maps a client id
  to its raw websocket, whose ``request.path`` carries the proxy's one-time ticket.
- :func:`client_index_html`: the bundled client, ``viser/client/build/index.html``, a single
  self-contained page the proxy serves with its session guard.
- :data:`SUBPROTOCOL_PREFIX`: viser's websocket subprotocol is ``viser-v<version>``.
- :func:`silence_viser_banner`: viser prints its address in a box (``HTTP
  http://127.0.0.1:PORT``) whatever ``verbose`` says, and "(viser) Server stopped" when it
  stops, both through rich's process-wide console. That address is the loopback one behind
  the login: a person reading the log takes it for the one to open and gets a 3D view without
  the application and its login. The application's address is the only one the log gives
  (uvicorn's "Uvicorn running on …").
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import rich
import viser

#: viser's websocket subprotocols start with this (the version follows).
SUBPROTOCOL_PREFIX = "viser-v"


def live_connection(server: viser.ViserServer | None, client_id: int) -> Any | None:
    """The raw websocket connection behind viser client ``client_id`` (None when gone).

    ``Any``: it is the websockets library's server connection as viser keeps it; callers read
    its ``request.path`` and may ``close()`` it.
    """
    if server is None:
        return None
    connections: dict[int, Any] = server._websock_server._live_connections
    return connections.get(client_id)


def client_index_html() -> bytes:
    """viser's built client page, as installed."""
    return (Path(viser.__file__).resolve().parent / "client" / "build" / "index.html").read_bytes()


def silence_viser_banner() -> None:
    """Quieten rich's global console, which only viser prints through in the service (the
    application's own messages go through logging and ``print`` to stderr, never rich)."""
    rich.get_console().quiet = True
