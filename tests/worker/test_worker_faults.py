"""More of the worker's edges, in virtual time: jobs refused before they move, the turn to the
plan's orientation, overruns, driver exceptions that are not a lost robot, and faults while
idle reported once."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
import pytest

from app.worker.commands import CommandRefused, Fault, JobFinished, JobPlan, Jog, RecordPose
from app.worker.limits import SafetyLimits
from app.worker.safety import _rotation_angle
from core.planner import Trajectory
from tests.worker.conftest import RATE_HZ, REST_POSE, Rig, make_rig, plan_path, start_job

PERIOD = 1.0 / RATE_HZ


def opened(**kw: object) -> Rig:
    rig = make_rig(**kw)  # type: ignore[arg-type]
    rig.worker.open()
    rig.tick(3)
    return rig


def failure(rig: Rig) -> str:
    rig.tick_until(lambda: bool(rig.events_of(JobFinished)), max_s=1.0)
    event = rig.events_of(JobFinished)[0]
    assert event.state == "failed"
    return event.reason


def test_a_plan_at_another_rate_is_refused(rig: Rig) -> None:
    slow = plan_path()
    job = start_job(slow)
    every_other = JobPlan(
        *(
            np.asarray(getattr(job.plan, f))[::2]
            for f in ("t_s", "p_base_m", "rotvec_base_tcp", "tool_axis_base", "v_m_per_s")
        )
    )
    rig.send(replace(job, plan=every_other))
    assert "sampled every 4.0000 ms" in failure(rig)
    assert rig.robot.servoed == []


def test_a_plan_outside_the_workspace_is_refused(rig: Rig, trajectory: Trajectory) -> None:
    limits = SafetyLimits(workspace_min_m=(0.42, -1.0, -0.2))
    rig.worker.limits = limits
    rig.send(start_job(trajectory))
    assert "outside the workspace box" in failure(rig)
    assert rig.robot.servoed == []


def test_a_bad_recipe_or_gains_are_refused_by_name(rig: Rig, trajectory: Trajectory) -> None:
    from core.job import JobRecipe

    rig.send(start_job(trajectory, recipe=JobRecipe(force_n=10.0, contact_speed_m_per_s=0.05)))
    assert "recipe.contact_speed_m_per_s" in failure(rig)
    rig.seen.clear()
    rig.send(start_job(trajectory, job_id=2, gains={"no_such_gain": 1.0}))
    assert "gains" in failure(rig)


def test_the_tool_turns_to_the_plan_in_place_before_the_approach(trajectory: Trajectory) -> None:
    tilted = (*REST_POSE[:3], 0.0, math.pi - 0.2, 0.0)  # 0.2 rad off the plan's orientation
    rig = opened(rest_pose=tilted)
    rig.send(start_job(trajectory))
    rig.tick_until(lambda: rig.phase() == "contact")
    poses = np.array([p for _, p in rig.robot.servoed])
    cap = SafetyLimits().jog_max_angular_speed_rad_per_s * PERIOD
    turns = [_rotation_angle(a[3:], b[3:]) for a, b in itertools.pairwise(poses)]
    assert max(turns) <= cap + 1e-9
    n_turn = math.ceil(0.2 / cap)
    np.testing.assert_allclose(poses[:n_turn, :3], np.tile(tilted[:3], (n_turn, 1)))
    assert _rotation_angle(poses[n_turn - 1][3:], np.array(trajectory.rotvec_base_tcp[0])) < 1e-9
    assert np.linalg.norm(poses[n_turn + 5, :3] - tilted[:3]) > 0  # then it moves
    rig.worker.close()


def test_repeated_overruns_fail_a_job(rig: Rig, trajectory: Trajectory) -> None:
    rig.send(start_job(trajectory))
    rig.tick_until(lambda: rig.phase() == "ramp")
    n = SafetyLimits().max_consecutive_overruns
    for _ in range(n + 1):
        rig.vt.advance(2 * PERIOD)  # this tick's work took three periods
        rig.tick()
        if rig.events_of(JobFinished):
            break
    reason = rig.events_of(JobFinished)[0].reason
    assert f"overran {n} periods in a row" in reason
    assert "the tool backs off" in reason  # the robot can still move: it does
    assert rig.worker.mode == "retract"


def test_one_overrun_does_not(rig: Rig, trajectory: Trajectory) -> None:
    rig.send(start_job(trajectory))
    rig.tick_until(lambda: rig.phase() == "ramp")
    rig.vt.advance(3 * PERIOD)
    rig.tick(20)
    assert rig.events_of(JobFinished) == [] and rig.phase() in ("ramp", "polish")
    assert rig.worker.stats.overruns == 1


def test_a_robot_exception_that_is_not_a_lost_link_fails_the_job_and_the_worker_goes_on(
    rig: Rig, trajectory: Trajectory
) -> None:
    rig.send(start_job(trajectory))
    rig.tick_until(lambda: rig.phase() == "contact")
    original = rig.cell.servo

    def refuse(pose: object) -> None:
        raise ValueError("servo() refused: something odd")

    rig.cell.servo = refuse  # type: ignore[method-assign]
    rig.tick()
    event = rig.events_of(JobFinished)[0]
    assert event.state == "failed" and "servo failed: ValueError" in event.reason
    # A robot that refused a command is not commanded again to back off: it says so.
    assert event.reason.endswith("the tool may still be in contact with the part")
    rig.cell.servo = original  # type: ignore[method-assign]
    servoed = len(rig.robot.servoed)
    rig.tick(10)
    assert rig.worker.exit_reason is None and rig.worker.mode == "idle"
    assert len(rig.robot.servoed) == servoed
    rig.send(RecordPose())
    rig.tick()
    assert rig.events_of(CommandRefused) == []


def test_a_sensor_exception_is_a_fault_not_the_end(rig: Rig, trajectory: Trajectory) -> None:
    rig.send(start_job(trajectory))
    rig.tick_until(lambda: rig.phase() == "contact")
    sensor = rig.cell.sensor

    def broken() -> None:
        raise OSError("cable")

    sensor.latest = broken  # type: ignore[method-assign, assignment]
    rig.tick()
    event = rig.events_of(JobFinished)[0]
    assert event.state == "failed" and "force sensor failed: OSError: cable" in event.reason
    rig.tick(100)
    # The same fault while idle is reported once, not every tick.
    assert len([f for f in rig.events_of(Fault) if "cable" in f.reason]) == 1
    assert rig.worker.exit_reason is None


def test_an_idle_fault_is_reported_once_per_reason(rig: Rig) -> None:
    rig.cell.surface_shift_m = 0.003 + 160.0 / 5000.0  # the part presses 160 N on a resting tool
    rig.tick(50)
    faults = rig.events_of(Fault)
    assert len(faults) == 1 and "absolute cap" in faults[0].reason and faults[0].job_id is None
    rig.cell.surface_shift_m = 0.0
    rig.tick(5)
    rig.cell.surface_shift_m = 0.003 + 160.0 / 5000.0
    rig.tick(5)
    assert len(rig.events_of(Fault)) == 2  # cleared, then again


def test_jog_velocity_in_the_tool_frame_follows_the_tool(rig: Rig) -> None:
    # The tool points down (rotated π about y): its +x is the base's -x.
    rig.send(Jog(linear_m_per_s=(0.01, 0.0, 0.0), frame="tool"))
    rig.tick(11)
    poses = np.array([p for _, p in rig.robot.servoed])
    step = poses[-1, :3] - poses[0, :3]
    np.testing.assert_allclose(step, [-0.01 * 10 * PERIOD, 0.0, 0.0], atol=1e-12)


def test_a_worker_at_another_rate_than_its_robot_is_refused() -> None:
    import queue

    from app.worker.runner import Worker

    rig = make_rig()
    with pytest.raises(ValueError, match="rate_hz: 125 Hz, but the robot runs at 500 Hz"):
        Worker(rig.cell, rig.cell.sensor, SafetyLimits(), 125.0, queue.Queue(), queue.Queue())
