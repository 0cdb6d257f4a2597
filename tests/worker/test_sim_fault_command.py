"""The SimFault command through the worker: applied to a simulated cell in any mode and
answered once with the drills, refused (and nothing armed) for a bad drill or a robot
without fault injection; a drill during a job fails it with the fault's reason."""

from __future__ import annotations

import queue
import re

from app.worker.commands import (
    Acknowledged,
    Command,
    CommandRefused,
    Event,
    JobFinished,
    SimFault,
    SimFaultsReported,
)
from app.worker.limits import SafetyLimits
from app.worker.process import drain
from app.worker.runner import Worker
from app.worker.sim_faults import NOT_INJECTABLE
from core.planner import Trajectory
from drivers.base import InjectedFault
from drivers.sim.robot import SimRobot
from drivers.sim.sensor import SimForceSensor
from tests.worker.conftest import RATE_HZ, Rig, start_job


def answers(rig: Rig, request_id: int) -> list[Event]:
    return [e for e in rig.drain() if getattr(e, "request_id", 0) == request_id]


def test_an_injected_drill_is_answered_once_with_the_drills_and_the_true_force(rig: Rig) -> None:
    rig.send(SimFault("inject", "surface_shift", 0.004, request_id=7))
    rig.tick(3)
    (answer,) = answers(rig, 7)
    assert isinstance(answer, SimFaultsReported) and isinstance(answer, Acknowledged)
    assert answer.faults == (InjectedFault("surface_shift", 0.004, 0.0, True),)
    assert rig.cell.surface_shift_m == 0.004
    assert answer.force_true_n == 0.0  # the last cycle before it: 3 mm above the plane
    rig.send(SimFault("report", request_id=8))
    rig.tick()
    (report,) = answers(rig, 8)
    # The surface came 4 mm up, 1 mm into the tool: 5 N on 5000 N/m.
    assert isinstance(report, SimFaultsReported)
    assert report.force_true_n == rig.cell.force_true_n == 5.0
    rig.send(SimFault("clear", request_id=9))
    rig.tick()
    (cleared,) = answers(rig, 9)
    assert isinstance(cleared, SimFaultsReported) and cleared.faults == ()
    assert rig.cell.surface_shift_m == 0.0


def test_a_bad_drill_is_refused_by_field_and_arms_nothing(rig: Rig) -> None:
    rig.send(SimFault("inject", "sensor_rate", 900.0, request_id=3))
    rig.tick()
    (answer,) = answers(rig, 3)
    assert isinstance(answer, CommandRefused)
    assert answer.reason == "value: 900 Hz is not below the sensor's 500 Hz"
    assert rig.cell.injected() == []


def test_a_robot_without_fault_injection_refuses_the_drill() -> None:
    commands: queue.Queue[Command] = queue.Queue()
    events: queue.Queue[Event] = queue.Queue()
    worker = Worker(SimRobot(), SimForceSensor(), SafetyLimits(), RATE_HZ, commands, events)
    worker.open()
    try:
        commands.put(SimFault("inject", "link_lost", request_id=5))
        worker.tick()
    finally:
        worker.close()
    refused = [e for e in drain(events) if isinstance(e, CommandRefused)]
    assert [(e.reason, e.request_id) for e in refused] == [(NOT_INJECTABLE, 5)]


def test_a_drill_during_a_job_fails_it_with_the_faults_reason(
    rig: Rig, trajectory: Trajectory
) -> None:
    rig.send(start_job(trajectory))
    rig.tick_until(lambda: rig.phase() == "polish")
    rig.send(SimFault("inject", "sensor_nan"))
    rig.tick_until(lambda: bool(rig.events_of(JobFinished)), max_s=0.1)
    (end,) = rig.events_of(JobFinished)
    assert end.state == "failed"
    assert re.fullmatch(
        r"force sensor fault: non-finite wrench; the tool backs off \d+\.\d mm along its axis",
        end.reason,
    )
