"""viser's own start-up banner, kept off the service's log.

viser prints its address in a box (``HTTP http://127.0.0.1:PORT``) whatever ``verbose`` says,
and "(viser) Server stopped" when it stops, both through rich's process-wide console. That
address is the loopback one behind the login: a person reading the log takes it for the one to
open, gets a 3D view without the application and without its login. The application's address
is the only one the log gives (uvicorn's "Uvicorn running on …").
"""

from __future__ import annotations

import rich


def silence_viser_banner() -> None:
    """Quieten rich's global console, which only viser prints through in the service (the
    application's own messages go through logging and ``print`` to stderr, never rich)."""
    rich.get_console().quiet = True
