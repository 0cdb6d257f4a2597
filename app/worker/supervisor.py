"""The main process's side of the worker: start it, hear from it, restart it when it dies.

:class:`WorkerSupervisor` spawns :func:`app.worker.process.worker_main` with a command queue
and an event queue of its own (new ones for every start: a child killed while writing leaves
half a message in its pipe). One pump thread reads the events and hands each to
``on_event``; it also answers :meth:`request` (a command with a ``request_id``, answered by
the worker's ``Acknowledged``, ``CommandRefused`` or ``PoseRecorded`` with that id), and
watches the process. When the child is gone, for whatever reason, the pump reads what it
managed to send, calls ``on_exit`` with its exit code and reason, and starts a new one after a
back-off (a worker that keeps dying at start-up is retried less and less often).

Stops and aborts do not take the command queue: :meth:`post_stop` writes them to a stop word
in shared memory (:mod:`app.worker.stop_word`), synchronously, with no pipe and no feeder
thread in between, and the worker reads it at the start of its next tick.

A new worker starts idle: whatever ran before is over (the service marks it failed), and
nothing resumes by itself.
"""

from __future__ import annotations

import inspect
import itertools
import logging
import multiprocessing
import queue
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from typing import Any

from app.worker.commands import (
    Acknowledged,
    Command,
    CommandRefused,
    Event,
    PoseRecorded,
    Shutdown,
    WorkerExited,
)
from app.worker.process import EVENT_QUEUE_SIZE, WorkerSpec, drain, worker_main
from app.worker.stop_word import StopKind, StopWord, new_shared_word

__all__ = ["RESTART_DELAYS_S", "WorkerSupervisor", "WorkerUnavailableError"]

log = logging.getLogger("polishcell.supervisor")

#: Wait this long before the n-th restart in a row; a worker that stayed up for
#: :data:`STABLE_AFTER_S` starts the sequence again.
RESTART_DELAYS_S = (0.5, 1.0, 2.0, 5.0, 10.0, 30.0)
STABLE_AFTER_S = 60.0
#: How long a Shutdown may take before the child is terminated (the loop ramps a job down and
#: retracts for up to 5 s, flushes telemetry for up to 10 s and closes the devices).
SHUTDOWN_TIMEOUT_S = 15.0


class WorkerUnavailableError(RuntimeError):
    """The worker is not running (starting, restarting, or stopped)."""


def exit_description(exitcode: int | None) -> str:
    """``exit code 1``, ``killed by signal 9 (SIGKILL)``."""
    if exitcode is None:
        return "still running"
    if exitcode < 0:
        import signal

        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = "?"
        return f"killed by signal {-exitcode} ({name})"
    return f"exit code {exitcode}"


class WorkerSupervisor:
    """Owns the worker process of one cell; see the module docstring.

    Parameters
    ----------
    spec : WorkerSpec
    on_event : callable
        Called on the pump thread with every event, in order (snapshots included). It must not
        block for long: events queue behind it.
    on_exit : callable
        ``(exitcode, reason)`` on the pump thread once a worker is gone and its last events
        have been handed to ``on_event``; ``reason`` is its own ``WorkerExited`` reason if it
        sent one, else how it died.
    restart : bool
        Start a new worker when one dies (False: tests that look at a dead one).
    restart_delays_s : sequence of float
    target : callable
        The child's entry point (tests pass a stand-in).
    """

    def __init__(
        self,
        spec: WorkerSpec,
        on_event: Callable[[Event], None],
        on_exit: Callable[[int | None, str], None],
        *,
        restart: bool = True,
        restart_delays_s: Sequence[float] = RESTART_DELAYS_S,
        target: Callable[..., None] = worker_main,
    ) -> None:
        self.spec = spec
        self._on_event = on_event
        self._on_exit = on_exit
        self._restart = restart
        self._delays = tuple(restart_delays_s)
        self._target = target
        self._ctx = multiprocessing.get_context("spawn")
        self._lock = threading.Lock()
        self._process: Any = None
        self._commands: Any = None
        self._events: Any = None
        self._exit_reason: str | None = None
        self._started_at = 0.0
        self._failures = 0
        self._next_start = 0.0
        self._closing = threading.Event()
        self._pump: threading.Thread | None = None
        self._ids = itertools.count(1)
        self._waiting: dict[int, Future[Event]] = {}
        # One stop word for every worker this supervisor starts (a new one reads what is
        # there as already done); given to a target that takes it.
        self._stop_word = StopWord(new_shared_word(self._ctx))
        self._stops: dict[int, Future[Event]] = {}
        self._target_takes_stop_word = "stop_word" in inspect.signature(target).parameters
        self.starts = 0
        self.last_exit: str | None = None

    # -- lifetime ----------------------------------------------------------------------------

    def start(self) -> None:
        """Start the worker and the pump thread."""
        self._spawn()
        self._pump = threading.Thread(target=self._run, name="worker-pump", daemon=True)
        self._pump.start()

    #: Why the service is stopping, for the running job's record (``polishcell serve`` sets
    #: it from the signal it got: "the service was shut down (SIGTERM)").
    shutdown_reason: str | None = None

    def close(self, timeout_s: float = SHUTDOWN_TIMEOUT_S) -> None:
        """Shut the worker down in order (a ``Shutdown``: a running job ramps down, retracts
        and ends ``stopped`` with :attr:`shutdown_reason`), terminate it if it does not go."""
        self._closing.set()
        with self._lock:
            process, commands = self._process, self._commands
        if process is not None and process.is_alive():
            reason = self.shutdown_reason or "the service is stopping"
            try:
                commands.put(Shutdown(reason), timeout=1.0)
            except Exception:
                log.exception("could not send Shutdown")
            process.join(timeout_s)
            if process.is_alive():
                log.error("worker did not stop within %g s: terminating it", timeout_s)
                process.terminate()
                process.join(5.0)
                if process.is_alive():
                    process.kill()
                    process.join(5.0)
        if self._pump is not None:
            self._pump.join(timeout_s)
        self._fail_waiting("the service is stopping")

    @property
    def pid(self) -> int | None:
        process = self._process
        return None if process is None else process.pid

    @property
    def alive(self) -> bool:
        process = self._process
        return process is not None and process.is_alive()

    # -- commands ----------------------------------------------------------------------------

    def send(self, command: Command) -> None:
        """Queue a command for the worker; :class:`WorkerUnavailableError` if it is not up."""
        with self._lock:
            process, commands = self._process, self._commands
        if process is None or not process.is_alive() or self._closing.is_set():
            raise WorkerUnavailableError("the cell's worker is not running (it restarts by itself)")
        try:
            commands.put(command, timeout=1.0)
        except Exception as e:
            raise WorkerUnavailableError(f"the cell's worker cannot be reached: {e}") from e

    def post_stop(
        self, kind: StopKind, job_id: int, reason: str, arrival_ns: int
    ) -> tuple[int, Future[Event]]:
        """Write a stop (``job_id`` 0: whatever moves) or an abort to the stop word now.

        Returns its seq and a future that resolves with the worker's ``Acknowledged`` (it was
        applied; its ``t`` is the tick's) or ``CommandRefused`` carrying that seq.
        :class:`WorkerUnavailableError` if no worker runs. Shares no lock, queue or thread
        with anything but other stops.
        """
        process = self._process
        if process is None or not process.is_alive() or self._closing.is_set():
            raise WorkerUnavailableError("the cell's worker is not running (it restarts by itself)")
        if not self._target_takes_stop_word:
            raise WorkerUnavailableError("this worker reads no stop word")
        seq = self.next_request_id()
        future: Future[Event] = Future()
        self._stops[seq] = future
        self._stop_word.post(seq, kind, job_id, reason, arrival_ns)
        return seq, future

    def next_request_id(self) -> int:
        return next(self._ids)

    def request(self, make: Callable[[int], Command]) -> Future[Event]:
        """Send ``make(request_id)``; the future resolves with the worker's answer to it."""
        request_id = self.next_request_id()
        future: Future[Event] = Future()
        self._waiting[request_id] = future
        try:
            self.send(make(request_id))
        except BaseException:
            self._waiting.pop(request_id, None)
            raise
        return future

    def forget(self, future: Future[Event]) -> None:
        """Stop waiting for an answer (a timed-out request)."""
        for waiting in (self._waiting, self._stops):
            for key, value in list(waiting.items()):
                if value is future:
                    waiting.pop(key, None)

    # -- the pump ----------------------------------------------------------------------------

    def _spawn(self) -> None:
        commands = self._ctx.Queue()
        events = self._ctx.Queue(maxsize=EVENT_QUEUE_SIZE)
        kwargs = {"stop_word": self._stop_word.word} if self._target_takes_stop_word else {}
        process = self._ctx.Process(
            target=self._target,
            args=(self.spec, commands, events),
            kwargs=kwargs,
            name="polishcell-worker",
            daemon=False,
        )
        process.start()
        with self._lock:
            self._process, self._commands, self._events = process, commands, events
        self._exit_reason = None
        self._started_at = time.monotonic()
        self.starts += 1
        log.info("worker started (pid %s)", process.pid)

    def _run(self) -> None:
        while True:
            with self._lock:
                process, events = self._process, self._events
            if process is None:
                if self._closing.is_set():
                    return
                if time.monotonic() >= self._next_start:
                    try:
                        self._spawn()
                    except Exception:
                        log.exception("could not start the worker")
                        self._schedule_restart()
                else:
                    time.sleep(0.05)
                continue
            try:
                event = events.get(timeout=0.1)
            except queue.Empty:
                if not process.is_alive():
                    self._gone(process, events)
                continue
            except (OSError, EOFError, ValueError):
                process.join(1.0)
                self._gone(process, events)
                continue
            except Exception:
                log.exception("unreadable event from the worker")
                continue
            self._dispatch(event)

    def _dispatch(self, event: Event) -> None:
        if isinstance(event, WorkerExited):
            self._exit_reason = event.reason
        request_id = getattr(event, "request_id", 0)
        if request_id in self._stops and isinstance(event, Acknowledged | CommandRefused):
            # The answer to a stop answers every earlier one merged into it.
            for seq in [s for s in self._stops if s <= request_id]:
                stop = self._stops.pop(seq, None)
                if stop is not None and not stop.done():
                    stop.set_result(event)
        elif request_id and isinstance(event, Acknowledged | CommandRefused | PoseRecorded):
            future = self._waiting.pop(request_id, None)
            if future is not None and not future.done():
                future.set_result(event)
        try:
            self._on_event(event)
        except Exception:
            log.exception("handling %s failed", type(event).__name__)

    def _gone(self, process: Any, events: Any) -> None:
        process.join(1.0)
        for event in drain(events):
            self._dispatch(event)
        how = exit_description(process.exitcode)
        reason = self._exit_reason or f"the worker process died ({how})"
        if self._exit_reason is not None and process.exitcode != 0:
            reason = f"{reason} ({how})"
        self.last_exit = reason
        log.log(
            logging.INFO if process.exitcode == 0 else logging.ERROR,
            "worker (pid %s) gone: %s",
            process.pid,
            reason,
        )
        with self._lock:
            self._process = self._commands = self._events = None
        self._fail_waiting(f"the worker stopped: {reason}")
        try:
            self._on_exit(process.exitcode, reason)
        except Exception:
            log.exception("handling the worker's exit failed")
        if self._closing.is_set() or not self._restart:
            self._closing.set()
            return
        if time.monotonic() - self._started_at >= STABLE_AFTER_S:
            self._failures = 0
        self._schedule_restart()

    def _schedule_restart(self) -> None:
        delay = self._delays[min(self._failures, len(self._delays) - 1)] if self._delays else 0.0
        self._failures += 1
        self._next_start = time.monotonic() + delay
        log.info("restarting the worker in %g s", delay)

    def _fail_waiting(self, reason: str) -> None:
        waiting, self._waiting = self._waiting, {}
        stops, self._stops = self._stops, {}
        for future in [*waiting.values(), *stops.values()]:
            if not future.done():
                future.set_exception(WorkerUnavailableError(reason))
