"""The supervisor against stand-in worker processes: answers, deaths, restarts, shutdown."""

from __future__ import annotations

import sys
import threading
import time
from typing import Any

import pytest

from app.worker.commands import Acknowledged, Event, Shutdown, WorkerExited, ZeroSensor
from app.worker.process import WorkerSpec
from app.worker.supervisor import WorkerSupervisor, WorkerUnavailableError, exit_description

SPEC = WorkerSpec(cell_config="sim", database_url="sqlite://")


def exit_at_once(spec: WorkerSpec, commands: Any, events: Any) -> None:
    events.put(WorkerExited("no robot answered", time.monotonic()))
    sys.exit(3)


def echo(spec: WorkerSpec, commands: Any, events: Any) -> None:
    while True:
        command = commands.get()
        if isinstance(command, Shutdown):
            events.put(WorkerExited(command.reason, time.monotonic()))
            return
        if getattr(command, "request_id", 0):
            events.put(Acknowledged(type(command).__name__, command.request_id, time.monotonic()))


class Recorder:
    def __init__(self) -> None:
        self.events: list[Event] = []
        self.exits: list[tuple[int | None, str]] = []
        self.changed = threading.Condition()

    def on_event(self, event: Event) -> None:
        with self.changed:
            self.events.append(event)
            self.changed.notify_all()

    def on_exit(self, code: int | None, reason: str) -> None:
        with self.changed:
            self.exits.append((code, reason))
            self.changed.notify_all()

    def wait(self, predicate: Any, timeout_s: float = 30.0) -> None:
        with self.changed:
            assert self.changed.wait_for(predicate, timeout_s), (self.events, self.exits)


def test_a_dying_worker_is_reported_with_its_reason_and_restarted_with_back_off() -> None:
    rec = Recorder()
    sup = WorkerSupervisor(
        SPEC, rec.on_event, rec.on_exit, restart_delays_s=(0.05, 0.3), target=exit_at_once
    )
    t0 = time.monotonic()
    sup.start()
    try:
        rec.wait(lambda: len(rec.exits) >= 3)
    finally:
        sup.close(5.0)
    code, reason = rec.exits[0]
    assert code == 3
    assert reason == "no robot answered (exit code 3)"
    assert sup.starts >= 3
    # Back-off: the second and later restarts waited 0.3 s each.
    assert time.monotonic() - t0 >= 0.05 + 0.3
    assert not sup.alive


def test_requests_are_answered_by_id_and_close_shuts_down_in_order() -> None:
    rec = Recorder()
    sup = WorkerSupervisor(SPEC, rec.on_event, rec.on_exit, restart=False, target=echo)
    sup.start()
    try:
        answer = sup.request(lambda rid: ZeroSensor(request_id=rid)).result(30.0)
        assert isinstance(answer, Acknowledged) and answer.command == "ZeroSensor"
        again = sup.request(lambda rid: ZeroSensor(request_id=rid)).result(5.0)
        assert isinstance(again, Acknowledged) and again.request_id == answer.request_id + 1
    finally:
        sup.close(10.0)
    assert rec.exits == [(0, "the service is stopping")]
    with pytest.raises(WorkerUnavailableError):
        sup.send(ZeroSensor())


def test_exit_descriptions() -> None:
    assert exit_description(-9) == "killed by signal 9 (SIGKILL)"
    assert exit_description(0) == "exit code 0"
    assert exit_description(None) == "still running"


def test_close_sends_the_reason_the_service_stops_for() -> None:
    rec = Recorder()
    sup = WorkerSupervisor(SPEC, rec.on_event, rec.on_exit, restart=False, target=echo)
    sup.start()
    sup.shutdown_reason = "the service was shut down (SIGTERM)"
    sup.close(10.0)
    assert rec.exits == [(0, "the service was shut down (SIGTERM)")]


def test_a_sigterm_to_the_worker_process_ramps_its_job_down_and_leaves(
    db: Any, tmp_path: Any
) -> None:
    """The real worker process on the simulated cell, a job polishing, SIGTERM to the worker
    itself (a service manager stopping the whole group): the job ends ``stopped`` after its
    ramp-down and retract, and the process exits 0."""
    import os
    import signal
    from pathlib import Path

    import numpy as np

    from app.worker.commands import JobFinished, PhaseChanged
    from tests.worker.conftest import plan_path, sqlite_url, start_job

    cell = Path(__file__).parents[1] / "fixtures" / "cells" / "sim-ci.toml"
    spec = WorkerSpec(cell_config=str(cell), database_url=sqlite_url(tmp_path))
    rec = Recorder()
    sup = WorkerSupervisor(spec, rec.on_event, rec.on_exit, restart=False)
    sup.start()
    try:
        rec.wait(lambda: any(getattr(e, "reason", "") == "worker started" for e in rec.events), 90)
        # The arm rests at the cell file's 300 mm: a path 10 mm below it, the part on it.
        trajectory = plan_path(start=(0.40, -0.10, 0.29))
        sup.send(start_job(trajectory, depth=np.zeros(trajectory.n_samples)))
        rec.wait(
            lambda: (
                any(isinstance(e, PhaseChanged) and e.phase == "polish" for e in rec.events)
                or any(isinstance(e, JobFinished) for e in rec.events)
            ),
            90,
        )
        assert not any(isinstance(e, JobFinished) for e in rec.events), rec.events
        pid = sup.pid
        assert pid is not None
        os.kill(pid, signal.SIGTERM)
        rec.wait(lambda: bool(rec.exits), 30)
    finally:
        sup.close(10.0)
    finished = [e for e in rec.events if isinstance(e, JobFinished)]
    assert [(e.state, e.reason) for e in finished] == [("stopped", "the worker was sent SIGTERM")]
    phases = [e.phase for e in rec.events if isinstance(e, PhaseChanged)]
    assert phases[-2:] == ["retract", "done"]
    assert rec.exits[0][0] == 0
