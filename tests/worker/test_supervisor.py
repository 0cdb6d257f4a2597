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
