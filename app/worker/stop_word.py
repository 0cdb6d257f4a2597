"""The stop word: a stop or an abort handed to the worker in shared memory, past every queue.

A command through the worker's ``multiprocessing.Queue`` is pickled and written to a pipe by
the queue's feeder thread, which needs the main process's GIL: behind a mesh upload or a CSV
import holding it, a Stop sat in the queue for seconds. The stop word is a few integers (and
the reason's text) in shared memory instead, written synchronously by the request's handler
and read by the worker at the start of every tick, where it becomes the loop's own ``Stop`` or
``Abort`` handling (:meth:`app.worker.runner.Worker.tick`). Nothing else goes this way.

Layout and protocol (a seqlock, so a reader never blocks and never takes a lock the writer
might hold):

- ``version`` is odd while the main process writes; the writer bumps it before and after.
  The reader reads ``version``, the fields, ``version`` again, and uses the fields only when
  both reads are the same even number (else it tries again, a few times, then next tick). This
  relies on stores and loads not being reordered among themselves, which x86-64 (every cell PC
  here) guarantees.
- ``seq`` is the request's id (the supervisor's request ids: the worker answers with an
  ``Acknowledged`` or ``CommandRefused`` carrying it); a seq the worker has not seen is a new
  stop.
- ``applied_seq`` is written by the worker once it applied ``seq``. A stop written while an
  earlier one is still unread is merged into it, not lost: the stronger kind wins (an abort
  over a stop) and two different jobs become "whatever moves".
- ``arrival_ns`` is the request's arrival on CLOCK_MONOTONIC (system-wide, so the worker's
  ``time.monotonic()`` is the same clock): the worker's answer says how long the stop took.
"""

from __future__ import annotations

import ctypes
import threading
from dataclasses import dataclass
from typing import Any, Literal

__all__ = [
    "KIND_ABORT",
    "KIND_STOP",
    "REASON_BYTES",
    "StopRequest",
    "StopWord",
    "StopWordReader",
    "new_shared_word",
]

KIND_STOP = 1
KIND_ABORT = 2
#: The reason's UTF-8 bytes kept; a longer one is cut (it is "stopped by <username>").
REASON_BYTES = 200
#: Reads retried within one tick while a write is under way (a write takes microseconds).
READ_TRIES = 4

StopKind = Literal["stop", "abort"]


class _Word(ctypes.Structure):
    _fields_ = (
        ("version", ctypes.c_int64),
        ("seq", ctypes.c_int64),
        ("kind", ctypes.c_int64),
        ("job_id", ctypes.c_int64),
        ("arrival_ns", ctypes.c_int64),
        ("reason_len", ctypes.c_int64),
        ("reason", ctypes.c_char * REASON_BYTES),
        ("applied_seq", ctypes.c_int64),
    )


def new_shared_word(ctx: Any) -> Any:
    """A zeroed stop word in shared memory from a multiprocessing context (``spawn``): pass it
    to the child in the Process's arguments."""
    return ctx.RawValue(_Word)


def local_word() -> Any:
    """A stop word in this process's memory (tests, ``polishcell worker``)."""
    return _Word()


@dataclass(frozen=True)
class StopRequest:
    """A stop as the worker read it; ``job_id`` 0 means whatever moves."""

    seq: int
    kind: StopKind
    job_id: int
    arrival_ns: int
    reason: str


class StopWord:
    """The main process's side: write a stop (any thread; a lock only among stop writers)."""

    def __init__(self, word: Any) -> None:
        self.word = word
        self._lock = threading.Lock()

    def post(self, seq: int, kind: StopKind, job_id: int, reason: str, arrival_ns: int) -> int:
        """Write stop ``seq``; returns the seq the worker will answer (``seq``: the word holds
        this one, merged with any still unread)."""
        w = self.word
        code = KIND_ABORT if kind == "abort" else KIND_STOP
        data = reason.encode("utf-8", "replace")[:REASON_BYTES]
        with self._lock:
            if w.seq > w.applied_seq:  # the last one is still unread: merge, do not lose it
                code = max(code, int(w.kind))
                if int(w.job_id) != job_id:
                    job_id = 0
                arrival_ns = min(arrival_ns, int(w.arrival_ns))
            w.version += 1
            w.kind = code
            w.job_id = job_id
            w.arrival_ns = arrival_ns
            w.reason_len = len(data)
            w.reason = data
            w.seq = seq
            w.version += 1
        return seq

    @property
    def applied_seq(self) -> int:
        return int(self.word.applied_seq)


class StopWordReader:
    """The worker's side: :meth:`poll` once a tick; never blocks, never raises."""

    def __init__(self, word: Any) -> None:
        self.word = word
        # A stop written and not applied before this worker read the word (it was starting,
        # or the last one died first) is applied now: to an idle worker it changes nothing,
        # and one for a job that is not running here is refused.
        self._seen = int(word.applied_seq)

    def poll(self) -> StopRequest | None:
        """The stop written since the last one read, or None (one field read when none)."""
        w = self.word
        if w.seq == self._seen:
            return None
        for _ in range(READ_TRIES):
            v1 = w.version
            if v1 & 1:
                continue
            seq, code, job_id, arrival_ns = w.seq, w.kind, w.job_id, w.arrival_ns
            n = max(0, min(int(w.reason_len), REASON_BYTES))
            raw = bytes(w.reason[:n])
            if w.version != v1:
                continue
            self._seen = int(seq)
            kind: StopKind = "abort" if code == KIND_ABORT else "stop"
            reason = raw.decode("utf-8", "replace") or "stopped"
            return StopRequest(int(seq), kind, int(job_id), int(arrival_ns), reason)
        return None

    def applied(self, seq: int) -> None:
        """Say that ``seq`` (and every stop merged into it) was carried out."""
        self.word.applied_seq = seq
