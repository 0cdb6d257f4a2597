"""A stand-in for :class:`app.worker.supervisor.WorkerSupervisor`: an idle cell in-process.

For the API tests that are about the API (the role × route matrix, schemathesis, the OpenAPI
document), not about motion: spawning a real worker for each of hundreds of apps would cost
seconds apiece. It has the supervisor's interface and answers as an idle worker would, on a
thread of its own like the real pump: a snapshot at start, ``Acknowledged`` for a command with
a ``request_id``, ``PoseRecorded`` for ``RecordPose``, mode changes for jog and freedrive, and
a ``StartJob`` ends ``failed`` ("this fake worker runs no job"), and a ``SimFault`` is carried
out on a simulated cell of its own, as the worker would. The real worker process is what
tests/app/test_cell_jobs.py drives.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

import numpy as np

from app.worker.commands import (
    Abort,
    Acknowledged,
    CommandRefused,
    Event,
    Freedrive,
    JobFinished,
    Jog,
    JogStop,
    Mode,
    ModeChanged,
    PoseRecorded,
    RecordPose,
    SimFault,
    Snapshot,
    StartJob,
    Stop,
)
from app.worker.loop import LoopStats
from app.worker.sim_faults import answer_sim_fault
from app.worker.supervisor import WorkerUnavailableError
from drivers.sim.devices import SimCell

POSE = (0.4, -0.1, 0.3, 0.0, math.pi, 0.0)


class FakeSupervisor:
    def __init__(
        self,
        spec: Any,
        on_event: Callable[[Event], None],
        on_exit: Callable[[int | None, str], None],
        **_: Any,
    ) -> None:
        self.spec = spec
        self._on_event = on_event
        self._on_exit = on_exit
        self._events: queue.Queue[Event | None] = queue.Queue()
        self._waiting: dict[int, Future[Event]] = {}
        self._next = 0
        self._alive = False
        self._mode: Mode = "idle"
        self._thread: threading.Thread | None = None
        self.sent: list[Any] = []
        self._cell: SimCell | None = None
        #: ``(seq, kind, job_id, reason, arrival_ns)`` of every stop posted to the stop word.
        self.stops: list[tuple[int, str, int, str, int]] = []
        self.starts = 0
        self.last_exit: str | None = None

    @property
    def cell(self) -> SimCell:
        """The simulated cell drills run on (made on first use: the suite builds many apps)."""
        if self._cell is None:
            self._cell = SimCell()
        return self._cell

    @property
    def pid(self) -> int | None:
        return 1 if self._alive else None

    @property
    def alive(self) -> bool:
        return self._alive

    def start(self) -> None:
        self._alive = True
        self.starts += 1
        self._thread = threading.Thread(target=self._pump, daemon=True)
        self._thread.start()
        self._snapshot()

    def close(self, timeout_s: float = 5.0) -> None:
        self._alive = False
        self._events.put(None)
        if self._thread is not None:
            self._thread.join(timeout_s)

    def _pump(self) -> None:
        while True:
            event = self._events.get()
            if event is None:
                return
            request_id = getattr(event, "request_id", 0)
            future = self._waiting.pop(request_id, None) if request_id else None
            if future is not None:
                future.set_result(event)
            self._on_event(event)

    def _snapshot(self) -> None:
        stats = LoopStats(0, 0.002, 0.002, 0.002, 0.002, 0, 0.002)
        self._events.put(
            Snapshot(
                t=time.monotonic(),
                mode=self._mode,
                phase=None,
                job_id=None,
                progress=0.0,
                force_desired_n=0.0,
                force_measured_n=0.0,
                pose_cmd=None,
                pose_act=np.array(POSE),
                safety="normal",
                fault=None,
                loop=stats,
            )
        )

    def _mode_to(self, mode: Mode) -> None:
        if mode != self._mode:
            self._mode = mode
            self._events.put(ModeChanged(mode, "fake", time.monotonic()))
            self._snapshot()

    def send(self, command: Any) -> None:
        if not self._alive:
            raise WorkerUnavailableError("the fake worker is not running")
        self.sent.append(command)
        now = time.monotonic()
        if isinstance(command, StartJob):
            self._events.put(
                JobFinished(command.job_id, "failed", "this fake worker runs no job", now)
            )
        elif isinstance(command, Jog):
            self._mode_to("jog")
        elif isinstance(command, JogStop | Stop | Abort):
            self._mode_to("idle")
        elif isinstance(command, Freedrive):
            self._mode_to("freedrive" if command.on else "idle")
        request_id = getattr(command, "request_id", 0)
        if not request_id:
            return
        if isinstance(command, RecordPose):
            self._events.put(PoseRecorded(POSE, now, command.path_id, request_id))
        elif isinstance(command, SimFault):
            answer = answer_sim_fault(self.cell, command, now)
            if isinstance(answer, str):
                answer = CommandRefused("SimFault", answer, now, request_id)
            self._events.put(answer)
        else:
            self._events.put(Acknowledged(type(command).__name__, request_id, now))

    def post_stop(
        self, kind: str, job_id: int, reason: str, arrival_ns: int
    ) -> tuple[int, Future[Event]]:
        """The stop word: applied at once (an idle fake), answered on the pump thread."""
        if not self._alive:
            raise WorkerUnavailableError("the fake worker is not running")
        seq = self.next_request_id()
        future: Future[Event] = Future()
        self._waiting[seq] = future
        self.stops.append((seq, kind, job_id, reason, arrival_ns))
        self._mode_to("idle")
        name = "Abort" if kind == "abort" else "Stop"
        self._events.put(Acknowledged(name, seq, time.monotonic()))
        return seq, future

    def next_request_id(self) -> int:
        self._next += 1
        return self._next

    def request(self, make: Callable[[int], Any]) -> Future[Event]:
        request_id = self.next_request_id()
        future: Future[Event] = Future()
        self._waiting[request_id] = future
        self.send(make(request_id))
        return future

    def forget(self, future: Future[Event]) -> None:
        for key, value in list(self._waiting.items()):
            if value is future:
                self._waiting.pop(key, None)
