"""Resetting a latched fault and backing the tool off by hand (issue 19): a reset only clears
the latch, and only once the cell idles, the robot can move and the tool is off the part; an
asked-for back-off moves straight off the part and a stop ends it; the progress a stop leaves
is where the polish got to."""

from __future__ import annotations

import numpy as np
import pytest

from app.worker.commands import (
    Abort,
    BackOffTool,
    CommandRefused,
    JobFinished,
    ResetFault,
    Snapshot,
    Stop,
)
from core.planner import Trajectory
from tests.worker.conftest import Rig, start_job

THRESHOLD_N = 2.0


def _refusals(rig: Rig, command: str) -> list[str]:
    return [r.reason for r in rig.events_of(CommandRefused) if r.command == command]


def _to_polish(rig: Rig, traj: Trajectory) -> None:
    rig.send(start_job(traj))
    rig.tick_until(lambda: rig.worker.job is not None and rig.worker.job.phase == "polish")
    rig.tick(200)


def test_a_reset_waits_for_a_free_robot_and_a_free_tool_and_resumes_nothing(
    rig: Rig, trajectory: Trajectory
) -> None:
    rig.send(ResetFault(THRESHOLD_N))
    rig.tick()
    assert _refusals(rig, "ResetFault") == ["there is no fault to reset"]

    _to_polish(rig, trajectory)
    rig.cell.arm.safety = "protective_stop"  # the arm cannot move: the tool stays pressing
    rig.tick_until(lambda: bool(rig.events_of(JobFinished)), max_s=1.0)
    assert rig.worker.last_fault is not None and rig.cell.force_true_n > 5.0

    rig.send(ResetFault(THRESHOLD_N))
    rig.send(BackOffTool(0.01))
    rig.tick()
    reset, backoff = _refusals(rig, "ResetFault")[1], _refusals(rig, "BackOffTool")[0]
    assert "protective stop: clear it on the robot first" in reset
    assert "more than the contact threshold of 2 N): back it off first" in reset
    assert backoff == "the robot cannot move (its state: protective stop)"

    rig.cell.arm.safety = "normal"
    rig.tick(2)
    rig.send(ResetFault(THRESHOLD_N))
    rig.tick()
    reset = _refusals(rig, "ResetFault")[2]
    assert "protective stop" not in reset and "back it off first" in reset
    assert rig.worker.last_fault is not None

    z0 = rig.cell.state().pose_base_tcp[2]
    rig.send(BackOffTool(0.01))
    rig.tick()
    assert rig.worker.mode == "retract"
    rig.tick_until(lambda: rig.worker.mode == "idle", max_s=3.0)
    # Straight up (the tool points down), the whole 10 mm, off the part.
    assert rig.cell.state().pose_base_tcp[2] == pytest.approx(z0 + 0.01, abs=0.5e-3)
    assert rig.cell.force_true_n == 0.0

    rig.send(ResetFault(THRESHOLD_N))
    rig.tick(3)
    assert len(_refusals(rig, "ResetFault")) == 3  # accepted
    assert rig.worker.last_fault is None
    snaps = rig.events_of(Snapshot)
    rig.tick(20)
    assert rig.events_of(Snapshot)[len(snaps) :][-1].fault is None
    servoed = len(rig.robot.servoed)
    rig.tick(100)
    assert len(rig.robot.servoed) == servoed, "a reset moved the robot"
    assert rig.worker.mode == "idle"


def test_a_stop_ends_an_asked_back_off_where_it_is(rig: Rig) -> None:
    rig.send(BackOffTool(0.05))
    rig.tick(50)
    assert rig.worker.mode == "retract"
    rig.send(Stop())
    rig.tick()
    assert rig.worker.mode == "idle" and rig.worker.backoff is None
    servoed = len(rig.robot.servoed)
    rig.tick(20)
    assert len(rig.robot.servoed) == servoed
    rig.send(BackOffTool(0.06))
    rig.send(BackOffTool(float("nan")))
    rig.tick()
    assert _refusals(rig, "BackOffTool") == [
        "distance: must be above 0 and at most 50 mm",
        "distance: must be above 0 and at most 50 mm",
    ]


def test_a_stop_mid_polish_leaves_the_progress_where_the_polish_got_to(
    rig: Rig, trajectory: Trajectory
) -> None:
    _to_polish(rig, trajectory)
    job = rig.worker.job
    assert job is not None
    at_stop = job.progress
    assert 0.05 < at_stop < 0.9
    rig.send(Stop())
    rig.tick_until(lambda: rig.worker.job is None or rig.worker.job.phase == "done", max_s=5)
    progress = [e.progress for e in rig.events_of(Snapshot) if e.job_id == 1]
    assert max(progress) == pytest.approx(at_stop, abs=0.05)
    assert max(progress) < 0.95
    (end,) = rig.events_of(JobFinished)
    assert end.state == "stopped" and end.progress == pytest.approx(at_stop, abs=0.05)


def test_abort_leaves_the_tool_pressing_and_a_back_off_frees_it(
    rig: Rig, trajectory: Trajectory
) -> None:
    _to_polish(rig, trajectory)
    rig.send(Abort())
    rig.tick(5)
    assert rig.cell.force_true_n > 5.0
    rig.send(BackOffTool(0.01))
    rig.tick_until(lambda: rig.worker.mode == "idle" and rig.cell.force_true_n == 0.0, max_s=3)
    assert not np.isnan(rig.cell.state().pose_base_tcp).any()
