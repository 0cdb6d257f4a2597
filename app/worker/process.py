"""The worker as a process of its own: what ``polishcell serve`` starts for its cell.

:func:`worker_main` is the child's whole life: read the cell file, build the devices, open a
database engine for the telemetry writer, run :class:`app.worker.runner.Worker` until a
``Shutdown`` (or the robot is gone), and leave. Commands arrive on one
``multiprocessing.Queue``, events leave on another (:mod:`app.worker.supervisor` owns both);
stops and aborts arrive in the shared stop word instead (:mod:`app.worker.stop_word`).

Why a process and not a thread of the service: the loop then has an interpreter of its own.
The service's requests, JSON encoding and garbage never hold the loop's GIL, a crash of either
side leaves the other running, and the loop can ask for ``SCHED_FIFO`` without lending it to
uvicorn. It is started with the ``spawn`` method: forking a process that runs threads (uvicorn,
the SQLite pool, the event pump) copies locks held by threads that do not exist in the child.

If the service dies without a word (``kill -9``), the worker must not keep a job running
with nobody listening: a thread waits on the parent's sentinel and sends the loop a
``Shutdown``, which stops motion and releases the devices.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import multiprocessing.connection
import os
import queue
import signal
import sys
import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from app.worker.commands import Event, ModeChanged, Shutdown, WorkerExited

if TYPE_CHECKING:
    from app.config.cell import CellSpec
    from app.worker.runner import Worker
    from app.worker.stop_word import StopWordReader
    from app.worker.telemetry import TelemetrySink
    from drivers.base import ForceSensor, Robot

__all__ = ["WorkerSpec", "drain", "worker_main"]

log = logging.getLogger("polishcell.worker")

#: Events wait here when the main process reads slowly; a full queue drops snapshots only.
EVENT_QUEUE_SIZE = 1000


@dataclass(frozen=True)
class WorkerSpec:
    """What the child needs to build its cell: plain values (they are pickled to it).

    Attributes
    ----------
    cell_config : str
        A built-in cell's name or a TOML file (:func:`app.config.cell.resolve_cell_config`).
    database_url : str
        Where the telemetry goes (the service's own database).
    realtime_priority : int or None
        ``SCHED_FIFO`` priority to ask for; None: the normal scheduler.
    log_level : str
    """

    cell_config: str
    database_url: str
    realtime_priority: int | None = 50
    log_level: str = "INFO"


def _watch_parent(commands: Any) -> None:
    """Send the loop a Shutdown once the parent process is gone."""
    parent = multiprocessing.parent_process()
    if parent is None:
        return

    def wait() -> None:
        multiprocessing.connection.wait([parent.sentinel])
        log.error("the service process is gone: shutting the worker down")
        try:
            commands.put(Shutdown("the service process is gone"), timeout=1.0)
        except Exception:  # the queue's pipe may be broken too: no loop to tell, so leave now
            os._exit(3)

    threading.Thread(target=wait, name="parent-watch", daemon=True).start()


def _exited(events: Any, reason: str) -> None:
    with contextlib.suppress(queue.Full, OSError, ValueError):
        events.put(WorkerExited(reason, time.monotonic()), timeout=1.0)


def worker_for_cell(
    cell: CellSpec,
    commands: Any,
    events: Any,
    telemetry_sink: TelemetrySink | None,
    realtime_priority: int | None,
    stop_word: StopWordReader | None = None,
    *,
    devices: tuple[Robot, ForceSensor] | None = None,
    **loop_options: Any,
) -> Worker:
    """The loop on a cell file's devices: what ``serve``'s worker process, ``polishcell
    worker`` and the offline simulation (:mod:`app.sim.runner`) all run (the devices, the
    cell's limits, rate, contact-force hook and sensor rate).

    ``devices`` are the cell's, built already (the offline run builds them on its virtual
    clock); ``loop_options`` go to :class:`~app.worker.runner.Worker` as they are (its clock,
    sleep, spin and preparation for virtual time).
    """
    from app.config.cell import build_devices
    from app.worker.contact import contact_force_for
    from app.worker.runner import Worker

    robot, sensor = build_devices(cell) if devices is None else devices
    return Worker(
        robot,
        sensor,
        cell.limits,
        cell.robot.rate_hz,
        commands,
        events,
        telemetry_sink,
        realtime_priority=realtime_priority,
        contact_force=contact_force_for(cell),
        sensor_rate_hz=cell.sensor_rate_hz,
        stop_word=stop_word,
        **loop_options,
    )


def worker_main(spec: WorkerSpec, commands: Any, events: Any, stop_word: Any = None) -> None:
    """The child process: build the cell, run the loop, return (exit code 0) when told to.

    An error before the loop runs (a bad cell file, a robot that does not answer) is sent as
    :class:`~app.worker.commands.WorkerExited` with the reason, and the process exits 1.
    ``commands``/``events`` are ``multiprocessing.Queue``s; any object with the
    ``queue.Queue`` methods works (``polishcell worker`` passes plain queues). ``stop_word``
    is the shared stop word (:mod:`app.worker.stop_word`) the supervisor writes stops to.
    """
    logging.basicConfig(
        level=spec.log_level, format="%(asctime)s worker %(levelname)s %(name)s: %(message)s"
    )
    # Ctrl-C in a terminal reaches the whole process group: the service shuts the worker
    # down in order (a Shutdown command) instead of the worker dying mid-tick.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # Until the loop exists a SIGTERM ends the process (nothing moves yet); then see below.
    _watch_parent(commands)
    engine = None
    try:
        from app.config.cell import load_cell_config, resolve_cell_config
        from app.db import make_engine
        from app.worker.stop_word import StopWordReader
        from app.worker.telemetry import db_telemetry_sink

        cell = load_cell_config(resolve_cell_config(spec.cell_config))
        # A small pool: one writer thread per job, and a finished job's writer may still be
        # committing its last chunks while the next job's starts.
        engine = make_engine(spec.database_url, pool_size=2, max_overflow=2)
        worker = worker_for_cell(
            cell,
            commands,
            events,
            db_telemetry_sink(engine),
            spec.realtime_priority,
            None if stop_word is None else StopWordReader(stop_word),
        )
    except Exception as e:
        log.exception("the worker could not be set up")
        _exited(events, f"worker set-up failed: {type(e).__name__}: {e}")
        if engine is not None:
            engine.dispose()
        sys.exit(1)

    # A SIGTERM to the worker itself (a service manager stopping the whole group, or the
    # supervisor's terminate()): the job ramps down and retracts as on a Shutdown, bounded.
    def on_sigterm(_signum: int, _frame: object) -> None:
        worker.request_shutdown("the worker was sent SIGTERM")

    signal.signal(signal.SIGTERM, on_sigterm)
    # The event queue's feeder thread starts with its first put and inherits the policy of the
    # thread that makes it: put once now, before the loop takes SCHED_FIFO, or the feeder runs
    # at real-time priority beside the loop.
    events.put(ModeChanged("idle", "worker started", time.monotonic()))
    log.info(
        "cell %s: %s robot at %g Hz, %s sensor (pid %d)",
        cell.name,
        cell.robot.kind,
        cell.robot.rate_hz,
        cell.sensor.kind,
        os.getpid(),
    )
    try:
        reason = worker.run()
    except Exception:
        # run() has closed the devices and sent WorkerExited with the crash's reason.
        log.exception("the worker loop crashed")
        sys.exit(1)
    finally:
        engine.dispose()
    log.info("worker stopped: %s", reason)


def drain(events: Any) -> list[Event]:
    """Everything still in an event queue, without blocking."""
    out: list[Event] = []
    while True:
        try:
            out.append(events.get_nowait())
        except (queue.Empty, OSError, EOFError, ValueError):
            return out
        except Exception:  # a message the dead child wrote half of
            log.exception("unreadable event from the worker")
            return out
