"""The stop word (app/worker/stop_word.py): a stop or abort in shared memory, read at the start
of the worker's next tick and answered with its seq; across a spawned process too."""

from __future__ import annotations

import time
from typing import Any

import pytest

from app.worker.commands import (
    Acknowledged,
    CommandRefused,
    Event,
    Shutdown,
    WorkerExited,
)
from app.worker.process import WorkerSpec
from app.worker.stop_word import StopWord, StopWordReader, local_word
from app.worker.supervisor import WorkerSupervisor, WorkerUnavailableError
from core.planner import Trajectory
from tests.worker.conftest import Rig, make_rig, start_job
from tests.worker.test_supervisor import Recorder, echo
from tests.worker.test_worker_sim import finished, run_job_to_phase


def test_a_stop_is_read_once_with_its_fields() -> None:
    word = local_word()
    writer, reader = StopWord(word), StopWordReader(word)
    assert reader.poll() is None
    writer.post(7, "stop", 3, "stopped by ada", 123_456)
    got = reader.poll()
    assert got is not None
    assert (got.seq, got.kind, got.job_id, got.arrival_ns, got.reason) == (
        7,
        "stop",
        3,
        123_456,
        "stopped by ada",
    )
    assert reader.poll() is None  # read once
    reader.applied(7)
    assert writer.applied_seq == 7


def test_a_stop_written_before_the_last_was_read_is_merged_not_lost() -> None:
    word = local_word()
    writer, reader = StopWord(word), StopWordReader(word)
    writer.post(1, "abort", 5, "aborted", 100)
    writer.post(2, "stop", 5, "stopped by bob", 200)
    got = reader.poll()
    assert got is not None
    # The abort is not weakened by the stop behind it; the earliest arrival is kept.
    assert (got.seq, got.kind, got.job_id, got.arrival_ns) == (2, "abort", 5, 100)
    reader.applied(2)
    writer.post(3, "stop", 5, "x", 300)
    writer.post(4, "stop", 6, "y", 400)
    got = reader.poll()
    assert got is not None and got.job_id == 0  # two jobs: whatever moves


def test_a_stop_not_applied_before_the_reader_started_is_read_but_not_an_applied_one() -> None:
    word = local_word()
    writer = StopWord(word)
    writer.post(9, "abort", 0, "written while the worker started", 1)
    first = StopWordReader(word)
    got = first.poll()
    assert got is not None and got.seq == 9
    first.applied(9)
    assert StopWordReader(word).poll() is None


def _rig_with_word() -> tuple[Rig, StopWord]:
    word = local_word()
    rig = make_rig()
    rig.worker._stop_word = StopWordReader(word)
    rig.worker.open()
    rig.tick(3)
    return rig, StopWord(word)


def _answers(rig: Rig) -> list[Event]:
    return [e for e in rig.drain() if isinstance(e, Acknowledged | CommandRefused)]


def test_a_stop_word_is_in_the_stop_phase_on_the_next_tick(trajectory: Trajectory) -> None:
    rig, word = _rig_with_word()
    try:
        run_job_to_phase(rig, trajectory, "polish")
        rig.tick(100)
        word.post(11, "stop", 1, "stopped by ada", 0)
        t_tick = rig.vt.now_s
        rig.tick()
        assert rig.phase() == "retract"
        (ack,) = _answers(rig)
        assert isinstance(ack, Acknowledged)
        assert (ack.command, ack.request_id) == ("Stop", 11)
        assert ack.t == pytest.approx(t_tick)
        rig.tick_until(lambda: bool(finished(rig)), max_s=10.0)
        event = finished(rig)[0]
        assert (event.state, event.reason) == ("stopped", "stopped by ada")
    finally:
        rig.worker.close()


def test_an_abort_word_stops_the_robot_on_the_next_tick(trajectory: Trajectory) -> None:
    rig, word = _rig_with_word()
    try:
        run_job_to_phase(rig, trajectory, "polish")
        word.post(12, "abort", 0, "aborted", 0)
        t_tick = rig.vt.now_s
        rig.tick()
        assert rig.robot.stops and rig.robot.stops[0] == pytest.approx(t_tick)
        event = finished(rig)[0]
        assert (event.state, event.reason) == ("stopped", "aborted")
        assert [type(a).__name__ for a in _answers(rig)] == ["Acknowledged"]
    finally:
        rig.worker.close()


def test_a_stop_word_for_another_job_changes_nothing(trajectory: Trajectory) -> None:
    rig, word = _rig_with_word()
    try:
        run_job_to_phase(rig, trajectory, "polish")
        word.post(13, "abort", 99, "aborted", 0)
        rig.tick(5)
        assert rig.phase() == "polish" and not finished(rig)
        (refused,) = _answers(rig)
        assert isinstance(refused, CommandRefused) and refused.request_id == 13
        assert "job 99 is not running here" in refused.reason
    finally:
        rig.worker.close()


def test_a_job_stopped_before_its_start_arrived_never_moves(trajectory: Trajectory) -> None:
    rig, word = _rig_with_word()
    try:
        word.post(14, "stop", 1, "stopped by ada", 0)
        rig.tick()
        servoed = len(rig.robot.servoed)
        rig.send(start_job(trajectory, job_id=1))
        rig.tick(50)
        event = finished(rig)[0]
        assert (event.job_id, event.state, event.reason) == (1, "stopped", "stopped by ada")
        assert len(rig.robot.servoed) == servoed and rig.worker.mode == "idle"
    finally:
        rig.worker.close()


# --- across the process boundary -------------------------------------------------------------


def stop_echo(spec: WorkerSpec, commands: Any, events: Any, stop_word: Any = None) -> None:
    """A stand-in worker that answers stop words (and Shutdown from the queue)."""
    reader = StopWordReader(stop_word)
    while True:
        stop = reader.poll()
        if stop is not None:
            events.put(Acknowledged(stop.reason, stop.seq, time.monotonic()))
            reader.applied(stop.seq)
        try:
            command = commands.get(timeout=0.002)
        except Exception:
            continue
        if isinstance(command, Shutdown):
            events.put(WorkerExited(command.reason, time.monotonic()))
            return


def test_the_supervisor_posts_stops_to_a_spawned_worker_through_shared_memory() -> None:
    rec = Recorder()
    sup = WorkerSupervisor(
        WorkerSpec("sim", "sqlite://"), rec.on_event, rec.on_exit, restart=False, target=stop_echo
    )
    with pytest.raises(WorkerUnavailableError):
        sup.post_stop("stop", 0, "before start", time.monotonic_ns())
    sup.start()
    try:
        seq, future = sup.post_stop("stop", 0, "stopped by ada", time.monotonic_ns())
        answer = future.result(30.0)
        assert isinstance(answer, Acknowledged)
        assert (answer.request_id, answer.command) == (seq, "stopped by ada")
    finally:
        sup.close(10.0)
    assert rec.exits == [(0, "the service is stopping")]


def test_a_worker_that_reads_no_stop_word_is_refused_not_silently_ignored() -> None:
    rec = Recorder()
    sup = WorkerSupervisor(
        WorkerSpec("sim", "sqlite://"), rec.on_event, rec.on_exit, restart=False, target=echo
    )
    sup.start()
    try:
        with pytest.raises(WorkerUnavailableError, match="no stop word"):
            sup.post_stop("abort", 0, "aborted", 0)
    finally:
        sup.close(10.0)
