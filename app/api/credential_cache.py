"""Credentials that authenticated, remembered for a few seconds: a request whose token or
browser session is known needs no query and no threadpool step to learn who sent it.

Why: authentication was a threadpool step and a join of its own on every request, about a
sixth of a write's CPU (the service runs on one GIL). An MES polls with one token and an
operator's browser with one session, so nearly every request presents a credential seen a
moment before.

What keeps this correct:

- Only a credential that authenticated is kept, under the SHA-256 digest of the token or
  session id (never the secret). A bad one asks the database every time.
- Any committed change to a user, an API token or a browser session made in this process
  (revoke, logout, deactivate, a new role or password) ends every entry: mapper events mark
  the ORM session, and its commit bumps a process-wide generation that every entry must match.
  An entry records the generation from *before* its database read, so a read that raced such a
  commit is never used after it.
- The expiry of the token or session is checked on every use.
- A change this process cannot see (a second service on the same PostgreSQL, an edit by hand)
  is seen within :data:`TTL_S`. ``polishcell user``/``token`` only create, and a new credential
  is never in the cache.

The cache lives on the event loop (``app.state.credentials``); only the generation is touched
from other threads.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import event, inspect
from sqlalchemy.orm import ORMExecuteState, Session, make_transient_to_detached, object_session

from app.models import ApiToken, User, WebSession, utcnow
from app.security import TOUCH_ONLY, token_scopes, touch_due

#: How long an entry may be used without asking the database again, in seconds.
TTL_S = 5.0
#: Entries kept; the least recently used goes first.
MAX_ENTRIES = 4096

_AUTH_MODELS = (User, ApiToken, WebSession)
_AUTH_TABLES = frozenset(m.__tablename__ for m in _AUTH_MODELS)
_CHANGED = "polishcell_auth_changed"
_lock = threading.Lock()
_generation = 0


def generation() -> int:
    """The process-wide count of committed changes to users, tokens and browser sessions."""
    return _generation


def invalidate_all() -> None:
    """End every cached credential in this process."""
    global _generation
    with _lock:
        _generation += 1


@dataclass(slots=True)
class Credential:
    """An authenticated token or browser session, and its user as a detached copy.

    ``expires_at`` is the credential's own (UTC, None: never); ``last_used_at`` is the last
    use written or noted, so a cache hit notes a touch as rarely as a database read would.
    """

    model: type[ApiToken] | type[WebSession]
    row_id: int
    user: User
    scopes: frozenset[str]
    csrf_token: str | None
    expires_at: datetime | None
    last_used_at: datetime | None
    generation: int
    fresh_until: float

    def usable(self, now: datetime, now_mono: float) -> bool:
        return (
            self.generation == _generation
            and now_mono < self.fresh_until
            and (self.expires_at is None or now < self.expires_at)
        )

    def note_touch(self, request: Any) -> None:
        """Ask for the last-use time to be written, when it is due (see ``touch_later``)."""
        if touch_due(self.last_used_at):
            self.last_used_at = utcnow()
            touches = getattr(request.state, "touches", None)
            if touches is None:
                touches = request.state.touches = []
            touches.append((self.model, self.row_id))


def detached_copy(user: User) -> User:
    """A copy of ``user``'s columns that belongs to no session, for ``Session.merge(load=False)``
    in each request: the cached object itself is never attached, so requests cannot share it."""
    values = {attr.key: getattr(user, attr.key) for attr in inspect(User).column_attrs}
    copy = User(**values)
    make_transient_to_detached(copy)
    return copy


def read_credential(
    authenticate: Callable[[Session, str], tuple[User, ApiToken] | tuple[User, WebSession] | None],
    session: Session,
    secret: str,
) -> Credential | None:
    """``authenticate(session, secret)`` as a :class:`Credential` (None: refused).

    The generation is taken *before* the read: a change committed while it runs makes the
    entry stale at once (:meth:`CredentialCache.put` drops it, :meth:`~Credential.usable` too).
    """
    before = _generation
    found = authenticate(session, secret)
    if found is None:
        return None
    user, row = found
    if isinstance(row, ApiToken):
        scopes, csrf, last = token_scopes(row), None, row.last_used_at
    else:
        scopes, csrf, last = frozenset(), row.csrf_token, row.last_seen_at
    return Credential(
        type(row),
        row.id,
        detached_copy(user),
        scopes,
        csrf,
        row.expires_at,
        last,
        before,
        time.monotonic() + TTL_S,
    )


class CredentialCache:
    """Digest → :class:`Credential`, least recently used out first."""

    def __init__(self, max_entries: int = MAX_ENTRIES) -> None:
        self.max_entries = max_entries
        self._entries: OrderedDict[tuple[str, str], Credential] = OrderedDict()

    def __len__(self) -> int:
        return len(self._entries)

    def get(self, key: tuple[str, str]) -> Credential | None:
        entry = self._entries.get(key)
        if entry is None:
            return None
        if not entry.usable(utcnow(), time.monotonic()):
            del self._entries[key]
            return None
        self._entries.move_to_end(key)
        return entry

    def put(self, key: tuple[str, str], entry: Credential) -> None:
        """Keep ``entry`` unless a change committed since its read began (it is still good for
        the request that read it: that read saw the database as it was)."""
        if entry.generation != _generation:
            return
        self._entries[key] = entry
        self._entries.move_to_end(key)
        while len(self._entries) > self.max_entries:
            self._entries.popitem(last=False)


# --- invalidation: any committed change to a credential or a user ---------------------------


def _mark_row(_mapper: Any, _connection: Any, target: Any) -> None:
    session = object_session(target)
    if session is not None:
        session.info[_CHANGED] = True


def _mark_statement(state: ORMExecuteState) -> None:
    """An UPDATE or DELETE of a credential's table through a session, ORM or Core."""
    if not (state.is_update or state.is_delete):
        return
    table = getattr(state.statement, "table", None)
    if getattr(table, "name", None) in _AUTH_TABLES and not state.execution_options.get(
        TOUCH_ONLY, False
    ):
        state.session.info[_CHANGED] = True


def _end_transaction(session: Session) -> None:
    # A rollback ends them too (harmless): a mark never outlives its transaction.
    if session.info.pop(_CHANGED, False):
        invalidate_all()


for _model in _AUTH_MODELS:
    event.listen(_model, "after_update", _mark_row)
    event.listen(_model, "after_delete", _mark_row)
event.listen(Session, "do_orm_execute", _mark_statement)
event.listen(Session, "after_commit", _end_transaction)
event.listen(Session, "after_rollback", _end_transaction)
