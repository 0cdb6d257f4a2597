"""The worker against the simulated cell, in virtual time: a job end to end, stop, abort,
every kind of fault, nothing resuming, jog, freedrive, record pose, zero sensor."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np
import pytest
from sqlalchemy import Engine

from app.worker.commands import (
    Abort,
    CommandRefused,
    Fault,
    Freedrive,
    JobFinished,
    Jog,
    JogRefresh,
    JogStop,
    ModeChanged,
    PhaseChanged,
    PoseRecorded,
    RecordPose,
    Shutdown,
    Snapshot,
    Stop,
    TelemetryFlushed,
    WorkerExited,
    ZeroSensor,
)
from app.worker.limits import SafetyLimits
from app.worker.telemetry import db_telemetry_sink, job_metrics, phase_names, read_telemetry
from core.metrics import METRIC_NAMES
from core.planner import Trajectory
from tests.worker.conftest import (
    DOWN_ROTVEC,
    RATE_HZ,
    RECIPE,
    REST_POSE,
    START,
    Rig,
    make_rig,
    plan_path,
    start_job,
)

PERIOD = 1.0 / RATE_HZ


def finished(rig: Rig) -> list[JobFinished]:
    return rig.events_of(JobFinished)


def run_job_to_phase(rig: Rig, traj: Trajectory, phase: str, **kw: object) -> None:
    rig.send(start_job(traj, **kw))  # type: ignore[arg-type]
    rig.tick_until(lambda: rig.phase() == phase)


def test_a_job_runs_through_its_phases_records_telemetry_and_scores(
    trajectory: Trajectory, db: Engine
) -> None:
    rig = make_rig(sink=db_telemetry_sink(db))
    rig.worker.open()
    rig.tick(3)
    rig.send(start_job(trajectory))
    rig.tick_until(lambda: bool(finished(rig)))
    done = finished(rig)
    assert [(e.job_id, e.state) for e in done] == [(1, "done")], done
    phases = [e.phase for e in rig.events_of(PhaseChanged)]
    assert phases == ["approach", "contact", "ramp", "polish", "retract", "done"]
    assert rig.worker.mode == "idle"
    rig.tick_until(lambda: bool(rig.events_of(TelemetryFlushed)))
    flushed = rig.events_of(TelemetryFlushed)[0]
    assert flushed.dropped == 0 and flushed.errors == ()
    assert flushed.rows == done[0].telemetry_rows > 0

    cols = read_telemetry(db, 1)
    assert cols["t_s"].shape == (flushed.rows,)
    assert np.all(np.diff(cols["t_s"]) > 0)
    names = phase_names(cols["phase"])
    assert names[0] == "approach" and names[-1] == "done"
    polish = np.array([n == "polish" for n in names])
    error = cols["force_measured_n"][polish] - cols["force_desired_n"][polish]
    assert float(np.sqrt(np.mean(error**2))) < 1.0  # 0.5 N of sensor noise in it
    np.testing.assert_allclose(cols["loop_period_s"][1:], PERIOD, rtol=1e-9)

    metrics = job_metrics(
        db, 1, contact_threshold_n=RECIPE.contact_threshold_n, nominal_period_s=PERIOD
    )
    assert list(metrics) == list(METRIC_NAMES)
    assert metrics["samples"] == flushed.rows
    assert metrics["force_rms_error_n"] < 1.0
    assert metrics["contact_lost_s"] == 0.0
    assert metrics["overruns"] == 0
    # The arm trails the plan by its servo delay: 35 ms at 20 mm/s is 0.7 mm.
    assert metrics["path_rms_error_mm"] < 1.0
    rig.worker.close()
    assert isinstance(rig.non_snapshot_events()[-1], WorkerExited)


def test_the_job_presses_with_the_recipe_force(rig: Rig, trajectory: Trajectory) -> None:
    run_job_to_phase(rig, trajectory, "polish")
    rig.tick(500)
    assert rig.cell.force_true_n == pytest.approx(RECIPE.force_n, abs=1.0)
    assert rig.phase() == "polish"


def test_stop_mid_polish_ramps_down_retracts_and_ends_stopped(
    rig: Rig, trajectory: Trajectory
) -> None:
    run_job_to_phase(rig, trajectory, "polish")
    rig.tick(200)
    z_before = rig.cell.state().pose_base_tcp[2]
    rig.send(Stop())
    rig.tick()
    assert rig.phase() == "retract"
    forces = []
    while not finished(rig):
        rig.tick()
        forces.append(rig.cell.force_true_n)
    event = finished(rig)[0]
    assert (event.state, event.reason) == ("stopped", "stopped by the operator")
    # The force falls over the ramp-down instead of at once, to nothing, and the tool lifts.
    ramp_ticks = round(RECIPE.ramp_down_s * RATE_HZ)
    assert forces[ramp_ticks // 4] > 0.5 * RECIPE.force_n
    assert max(forces[-20:]) == 0.0
    assert rig.cell.state().pose_base_tcp[2] > z_before + 0.8 * RECIPE.retract_m
    assert rig.worker.mode == "idle"


def test_abort_stops_the_robot_at_once(rig: Rig, trajectory: Trajectory) -> None:
    run_job_to_phase(rig, trajectory, "polish")
    rig.tick(50)
    servoed = len(rig.robot.servoed)
    rig.send(Abort())
    t_abort = rig.vt.now_s
    rig.tick()
    assert rig.robot.stops and rig.robot.stops[0] == pytest.approx(t_abort)
    event = finished(rig)[0]
    assert (event.state, event.reason) == ("stopped", "aborted")
    rig.tick(100)
    assert len(rig.robot.servoed) == servoed  # the abort tick sent nothing, nor any after


def assert_failed_and_held(rig: Rig, match: str) -> JobFinished:
    """The job failed with the reason, a Fault went out, and nothing moves afterwards."""
    event = finished(rig)[0]
    assert event.state == "failed", event
    assert match in event.reason, event.reason
    faults = rig.events_of(Fault)
    assert faults and faults[0].reason == event.reason and faults[0].job_id == 1
    assert rig.robot.stops, "robot.stop() was not called"
    assert rig.robot.stops[-1] <= event.t + 1e-12
    servoed = len(rig.robot.servoed)
    pose = rig.cell.state().pose_base_tcp.copy()
    rig.tick(250)
    assert len(rig.robot.servoed) == servoed, "motion resumed after the fault"
    np.testing.assert_allclose(rig.cell.state().pose_base_tcp, pose, atol=1e-9)
    assert rig.worker.mode == "idle"
    return event


def assert_failed_and_backed_off(rig: Rig, match: str, job_id: int | None = 1) -> BackedOff:
    """The job (or the jog: ``job_id`` None) failed with the reason, a Fault went out, the
    robot was stopped at once; then the tool went straight up its axis (the tool points down)
    by the distance the reason names, at the back-off speed, never down, and held there."""
    faults = rig.events_of(Fault)
    assert faults, "no fault"
    fault = faults[0]
    assert match in fault.reason and "the tool backs off" in fault.reason, fault.reason
    assert fault.job_id == job_id
    if job_id is not None:
        event = finished(rig)[0]
        assert event.state == "failed", event
        assert event.reason == fault.reason
    assert rig.robot.stops and min(t for t in rig.robot.stops if t >= fault.t) == fault.t
    assert rig.worker.mode == "retract"
    rig.tick_until(lambda: rig.worker.mode == "idle", max_s=10.0)
    after = np.array([p for t, p in rig.robot.servoed if t > fault.t])
    step = SafetyLimits().fault_retract_speed_m_per_s * PERIOD
    dz = np.diff(after[:, 2])
    moving = dz[dz > 0]
    np.testing.assert_allclose(moving[:-1], step, rtol=1e-6)  # the last step may be shorter
    assert np.all(dz >= 0)  # never into the part; then it holds the last pose to settle
    assert np.all(dz[len(moving) :] == 0)
    np.testing.assert_allclose(
        after[:, [0, 1, 3, 4, 5]], np.tile(after[0, [0, 1, 3, 4, 5]], (len(after), 1))
    )
    found = re.search(r"backs off ([\d.]+) mm", fault.reason)
    assert found is not None
    travelled = after[-1, 2] - (after[0, 2] - step)
    assert travelled * 1e3 == pytest.approx(float(found.group(1)), abs=0.051)
    # Then it holds: nothing more is sent and nothing moves.
    servoed = len(rig.robot.servoed)
    rig.tick(100)
    pose = rig.cell.state().pose_base_tcp.copy()
    rig.tick(150)
    assert len(rig.robot.servoed) == servoed, "motion resumed after the back-off"
    np.testing.assert_allclose(rig.cell.state().pose_base_tcp, pose, atol=1e-9)
    modes = [e for e in rig.events_of(ModeChanged) if e.t >= fault.t]
    assert [m.mode for m in modes] == ["retract", "idle"] and "backed off" in modes[-1].reason
    return BackedOff(fault, after, travelled)


@dataclass
class BackedOff:
    fault: Fault
    commands: np.ndarray
    travelled_m: float


def test_a_force_spike_above_the_cap_fails_the_job_and_frees_the_part(
    rig: Rig, trajectory: Trajectory
) -> None:
    run_job_to_phase(rig, trajectory, "polish")
    rig.tick(50)
    job = rig.worker.job
    assert job is not None
    contact_offset = job.seq.contact_offset_m
    rig.cell.surface_shift_m = 0.004  # the part jumps 4 mm towards the tool: +20 N
    rig.tick_until(lambda: bool(finished(rig)), max_s=1.0)
    event = finished(rig)[0]
    before = [t for t, _ in rig.robot.servoed if t <= event.t]
    assert event.t - before[-1] <= PERIOD + 1e-9
    assert rig.cell.force_true_n > 15.0  # still pressing when it stopped
    backed = assert_failed_and_backed_off(rig, "above the job's cap of 15 N")
    # Before this, 30 N stood on the part after the fault; now nothing does, and the tool is
    # the recipe's retract distance above the point where it first touched the part.
    assert rig.cell.force_true_n == 0.0
    offset = -rig.cell.state().pose_base_tcp[2]  # along the plan's axis, (0, 0, -1) from z = 0
    assert contact_offset - offset >= RECIPE.retract_m - 1e-6
    assert backed.travelled_m > RECIPE.retract_m


def test_sensor_silence_fails_the_job_as_stale(rig: Rig, trajectory: Trajectory) -> None:
    run_job_to_phase(rig, trajectory, "ramp")
    rig.cell.silent = True
    rig.tick_until(lambda: bool(finished(rig)), max_s=1.0)
    event = finished(rig)[0]
    assert_failed_and_backed_off(rig, "stale")
    age = event.t - rig.cell.sensor.latest().t_s  # type: ignore[union-attr]
    limit = SafetyLimits().sensor_stale_s
    assert limit - 1e-9 < age <= limit + PERIOD + 1e-9


def test_a_protective_stop_fails_the_job_and_says_the_tool_may_be_in_contact(
    rig: Rig, trajectory: Trajectory
) -> None:
    run_job_to_phase(rig, trajectory, "polish")
    rig.cell.arm.safety = "protective_stop"
    rig.tick()
    event = assert_failed_and_held(rig, "protective stop")
    assert event.reason == (
        "robot protective stop; the robot cannot be moved, so the tool may still be in "
        "contact with the part"
    )
    assert rig.cell.force_true_n > 5.0  # it is: nothing backed off


def test_nan_from_the_sensor_fails_the_job_and_no_non_finite_command_is_sent(
    rig: Rig, trajectory: Trajectory
) -> None:
    run_job_to_phase(rig, trajectory, "polish")
    rig.cell.inject_nan = True
    rig.tick_until(lambda: bool(finished(rig)), max_s=1.0)
    assert_failed_and_backed_off(rig, "non-finite")
    assert all(np.isfinite(pose).all() for _, pose in rig.robot.servoed)


class NanSensor:
    """A sensor that publishes a NaN wrench (the simulated one refuses to)."""

    def __init__(self, inner: object) -> None:
        self._inner = inner
        self.nan = False

    def __getattr__(self, name: str) -> object:
        return getattr(self._inner, name)

    def __enter__(self) -> NanSensor:
        self._inner.connect()  # type: ignore[attr-defined]
        return self

    def __exit__(self, *exc: object) -> None:
        self._inner.close()  # type: ignore[attr-defined]

    def latest(self) -> object:
        sample = self._inner.latest()  # type: ignore[attr-defined]
        if self.nan and sample is not None:
            from dataclasses import replace

            return replace(sample, wrench_n=np.full(6, np.nan))
        return sample


def test_a_published_nan_reading_never_reaches_the_robot(trajectory: Trajectory) -> None:
    rig = make_rig()
    sensor = NanSensor(rig.cell.sensor)
    rig.worker.sensor = sensor  # type: ignore[assignment]
    rig.worker.open()
    rig.tick(3)
    run_job_to_phase(rig, trajectory, "polish")
    sensor.nan = True
    rig.tick()
    assert_failed_and_backed_off(rig, "non-finite force")
    assert all(np.isfinite(pose).all() for _, pose in rig.robot.servoed)
    rig.worker.close()


def test_a_new_job_runs_after_a_fault_but_only_when_started(
    rig: Rig, trajectory: Trajectory
) -> None:
    run_job_to_phase(rig, trajectory, "ramp")
    rig.cell.arm.safety = "protective_stop"
    rig.tick_until(lambda: bool(finished(rig)))
    rig.cell.arm.safety = "normal"
    servoed = len(rig.robot.servoed)
    rig.tick(100)
    assert len(rig.robot.servoed) == servoed
    # The arm stopped mid-ramp, pressing about the contact threshold: a job started there
    # faults in its free-space approach or not, by the noise. Lift it off first (by hand).
    rig.cell.arm.move_to(REST_POSE)
    rig.send(start_job(trajectory, job_id=2))
    rig.tick_until(lambda: rig.phase() == "contact")
    assert len(rig.robot.servoed) > servoed


def test_a_job_that_cannot_start_fails_without_moving(rig: Rig, trajectory: Trajectory) -> None:
    rig.send(start_job(trajectory, controller="no-such-controller"))
    rig.tick_until(lambda: bool(finished(rig)), max_s=1.0)
    event = finished(rig)[0]
    assert event.state == "failed" and "no-such-controller" in event.reason
    assert rig.robot.servoed == []


def test_a_second_job_while_one_runs_is_refused(rig: Rig, trajectory: Trajectory) -> None:
    run_job_to_phase(rig, trajectory, "contact")
    rig.send(start_job(trajectory, job_id=2))
    rig.tick()
    assert [(e.job_id, e.state) for e in finished(rig)] == [(2, "failed")]
    assert "busy (job 1)" in finished(rig)[0].reason
    assert rig.phase() == "contact"


# --- jog ------------------------------------------------------------------------------------


def test_jog_moves_capped_and_stops_200_ms_after_the_last_refresh(rig: Rig) -> None:
    start = rig.cell.state().pose_base_tcp.copy()
    rig.send(Jog(linear_m_per_s=(0.0, 0.0, 1.0)))  # 1 m/s asked, 0.25 m/s allowed
    rig.tick()
    assert rig.worker.mode == "jog"
    t_refresh = rig.vt.now_s
    for _ in range(5):  # held for 0.25 s, refreshed every 50 ms
        rig.tick(25)
        t_refresh = rig.vt.now_s
        rig.send(JogRefresh())
    rig.tick_until(lambda: rig.worker.mode == "idle", max_s=1.0)
    times = np.array([t for t, _ in rig.robot.servoed])
    poses = np.array([p for _, p in rig.robot.servoed])
    speed = np.linalg.norm(np.diff(poses[:, :3], axis=0), axis=1) / np.diff(times)
    np.testing.assert_allclose(speed, SafetyLimits().jog_max_speed_m_per_s, rtol=1e-9)
    last = times[-1] - t_refresh
    assert 0.2 - PERIOD - 1e-9 <= last <= 0.2 + 1e-9
    assert rig.robot.stops and rig.robot.stops[-1] >= times[-1]
    moved = rig.cell.state().pose_base_tcp[2] - start[2]
    rig.tick(100)
    assert rig.cell.state().pose_base_tcp[2] - start[2] == pytest.approx(moved, abs=1e-12)
    assert moved > 0.05
    assert any(e.mode == "idle" and "expired" in e.reason for e in rig.events_of(ModeChanged))


def test_jog_stop_ends_it_now_and_a_rotation_is_capped(rig: Rig) -> None:
    rig.send(Jog(angular_rad_per_s=(0.0, 0.0, 5.0), frame="tool"))
    rig.tick(20)
    rig.send(JogStop())
    rig.tick()
    assert rig.worker.mode == "idle"
    poses = [p for _, p in rig.robot.servoed]
    assert len(poses) == 20
    from app.worker.safety import _rotation_angle

    turned = _rotation_angle(poses[0][3:], poses[-1][3:])
    cap = SafetyLimits().jog_max_angular_speed_rad_per_s
    assert turned == pytest.approx(cap * 19 * PERIOD, rel=1e-6)


def test_jog_is_refused_during_a_job_and_bad_velocities_are_refused(
    rig: Rig, trajectory: Trajectory
) -> None:
    rig.send(Jog(linear_m_per_s=(math.nan, 0.0, 0.0)))
    rig.tick()
    assert rig.worker.mode == "idle" and rig.robot.servoed == []
    run_job_to_phase(rig, trajectory, "contact")
    rig.send(Jog(linear_m_per_s=(0.01, 0.0, 0.0)))
    rig.tick()
    refused = rig.events_of(CommandRefused)
    assert [r.command for r in refused] == ["Jog", "Jog"]
    assert "job" in refused[1].reason
    assert rig.phase() == "contact"


def test_a_jog_into_the_part_faults_on_the_absolute_force_cap_and_backs_off(rig: Rig) -> None:
    z_start = rig.cell.state().pose_base_tcp[2]
    rig.send(Jog(linear_m_per_s=(0.0, 0.0, -0.25)))
    rig.tick_until(lambda: bool(rig.events_of(Fault)), max_s=0.2)
    assert rig.cell.force_true_n > 100.0
    assert_failed_and_backed_off(rig, "absolute cap", job_id=None)
    # Back to where the jog started (the tool was free there), plus fault_retract_m.
    z = rig.cell.state().pose_base_tcp[2]
    assert z == pytest.approx(z_start + SafetyLimits().fault_retract_m, abs=0.3e-3)
    assert rig.cell.force_true_n == 0.0


# --- freedrive, record pose, zero sensor, shutdown --------------------------------------------


def test_freedrive_toggles_and_nothing_is_servoed_meanwhile(rig: Rig) -> None:
    rig.send(Freedrive(on=True))
    rig.tick()
    assert rig.cell.arm.freedrive_on and rig.worker.mode == "freedrive"
    rig.cell.move_to((0.5, 0.0, 0.2, 0.0, math.pi, 0.0))  # the operator's hand
    rig.send(RecordPose(path_id=7))
    rig.send(Jog(linear_m_per_s=(0.01, 0.0, 0.0)))
    rig.tick(10)
    recorded = rig.events_of(PoseRecorded)
    assert len(recorded) == 1 and recorded[0].path_id == 7
    np.testing.assert_allclose(recorded[0].pose_base_tcp[:3], (0.5, 0.0, 0.2), atol=1e-12)
    assert [r.command for r in rig.events_of(CommandRefused)] == ["Jog"]
    rig.send(Freedrive(on=False))
    rig.tick()
    assert not rig.cell.arm.freedrive_on and rig.worker.mode == "idle"
    assert rig.robot.servoed == []


def test_record_pose_reports_the_actual_pose(rig: Rig) -> None:
    rig.send(RecordPose())
    rig.tick()
    (event,) = rig.events_of(PoseRecorded)
    np.testing.assert_allclose(event.pose_base_tcp, rig.cell.state().pose_base_tcp)


def test_zero_sensor_biases_it_and_is_refused_during_a_job(
    rig: Rig, trajectory: Trajectory
) -> None:
    rig.cell.surface_shift_m = 0.004  # the arm rests 3 mm above the plane: now 1 mm into it
    rig.tick(2)
    assert -rig.cell.sensor.latest().wrench_n[2] == pytest.approx(5.0, abs=2.5)
    rig.send(ZeroSensor())
    rig.tick(2)
    assert abs(rig.cell.sensor.latest().wrench_n[2]) < 2.5
    rig.cell.surface_shift_m = 0.0
    run_job_to_phase(rig, trajectory, "approach")
    rig.send(ZeroSensor())
    rig.tick()
    assert [r.command for r in rig.events_of(CommandRefused)] == ["ZeroSensor"]


def test_snapshots_come_at_most_30_times_a_second(rig: Rig, trajectory: Trajectory) -> None:
    run_job_to_phase(rig, trajectory, "ramp")
    rig.seen.clear()
    t0 = rig.vt.now_s
    rig.tick(500)
    snaps = rig.events_of(Snapshot)
    elapsed = rig.vt.now_s - t0
    assert len(snaps) <= math.floor(elapsed * 30) + 1
    assert len(snaps) >= math.floor(elapsed * 30) - 1
    last = snaps[-1]
    assert last.job_id == 1 and last.mode == "job" and last.phase in ("ramp", "polish")
    assert last.pose_cmd is not None and np.isfinite(last.pose_act).all()
    assert last.loop.count > 0 and last.loop.p99_s == pytest.approx(PERIOD)


def test_shutdown_during_the_guarded_move_withdraws_and_leaves_the_loop(
    rig: Rig, trajectory: Trajectory
) -> None:
    run_job_to_phase(rig, trajectory, "contact")
    rig.send(Shutdown())
    rig.tick()
    assert rig.phase() == "retract"  # it withdraws at once (nothing to ramp down)
    ticks = 0
    while rig.worker.tick():
        ticks += 1
        assert ticks < 5 * RATE_HZ
    rig.drain()
    assert (finished(rig)[0].state, rig.worker.exit_reason) == ("stopped", "shutdown")
    assert finished(rig)[0].reason == "shutdown"
    assert rig.robot.stops


def test_shutdown_mid_polish_ramps_down_retracts_then_leaves(
    rig: Rig, trajectory: Trajectory
) -> None:
    run_job_to_phase(rig, trajectory, "polish")
    rig.tick(100)
    t0 = rig.vt.now_s
    rig.send(Shutdown("the service was shut down (SIGTERM)"))
    forces = []
    while rig.worker.tick():
        forces.append(rig.cell.force_true_n)
        assert rig.vt.now_s - t0 < 5.0 + PERIOD
    rig.drain()
    event = finished(rig)[0]
    assert (event.state, event.reason) == ("stopped", "the service was shut down (SIGTERM)")
    assert rig.worker.exit_reason == "the service was shut down (SIGTERM)"
    ramp_ticks = round(RECIPE.ramp_down_s * RATE_HZ)
    assert forces[ramp_ticks // 4] > 0.5 * RECIPE.force_n  # ramped down, not dropped
    assert max(forces[-20:]) == 0.0
    assert rig.cell.penetration_m < -0.8 * RECIPE.retract_m + 0.002


def test_shutdown_gives_up_on_a_ramp_down_longer_than_its_budget(trajectory: Trajectory) -> None:
    from dataclasses import replace

    from app.worker.transitions import SHUTDOWN_STOP_BUDGET_S

    rig = make_rig()
    rig.worker.open()
    rig.tick(3)
    slow = replace(RECIPE, ramp_down_s=8.0)
    run_job_to_phase(rig, trajectory, "polish", recipe=slow)
    t0 = rig.vt.now_s
    rig.send(Shutdown("the service was shut down (SIGINT)"))
    while rig.worker.tick():
        assert rig.vt.now_s - t0 < SHUTDOWN_STOP_BUDGET_S + 2 * PERIOD
    rig.drain()
    event = finished(rig)[0]
    assert event.state == "stopped"
    assert event.reason.startswith("the service was shut down (SIGINT); the ramp-down")
    assert "may still be in contact" in event.reason
    assert rig.vt.now_s - t0 == pytest.approx(SHUTDOWN_STOP_BUDGET_S, abs=2 * PERIOD)
    rig.worker.close()


def test_a_lost_robot_link_ends_the_worker_with_the_reason(
    rig: Rig, trajectory: Trajectory
) -> None:
    run_job_to_phase(rig, trajectory, "contact")
    rig.cell.arm.connected = False
    for _ in range(3):
        if not rig.worker.tick():
            break
    rig.drain()
    assert finished(rig)[0].state == "failed"
    assert rig.worker.exit_reason is not None and "robot gone" in rig.worker.exit_reason


def test_stop_during_the_approach_ends_the_job_where_it_is(
    rig: Rig, trajectory: Trajectory
) -> None:
    rig.send(start_job(trajectory))
    rig.tick_until(lambda: rig.phase() == "approach")
    rig.send(Stop("operator changed their mind"))
    rig.tick()
    event = finished(rig)[0]
    assert (event.state, event.reason) == ("stopped", "operator changed their mind")


def test_a_job_prepared_on_the_helper_thread_runs_the_same(trajectory: Trajectory) -> None:
    rig = make_rig(prepare_in_thread=True)
    rig.worker.open()
    rig.tick(3)
    rig.send(start_job(trajectory))
    rig.tick()
    assert rig.worker.mode == "job" and rig.worker.job_id == 1
    rig.tick_until(lambda: bool(finished(rig)))
    assert finished(rig)[0].state == "done"
    phases = [e.phase for e in rig.events_of(PhaseChanged)]
    assert phases == ["approach", "contact", "ramp", "polish", "retract", "done"]
    rig.worker.close()


def test_abort_while_the_job_is_being_prepared(trajectory: Trajectory) -> None:
    rig = make_rig(prepare_in_thread=True)
    rig.worker.open()
    rig.tick(3)
    rig.send(start_job(trajectory))
    rig.send(Abort())
    rig.tick()
    assert [(e.state, e.reason) for e in finished(rig)] == [("stopped", "aborted")]
    rig.tick(50)
    assert rig.worker.job is None and rig.robot.servoed == []
    rig.worker.close()


#: A path 200 mm above the flat plane the simulated cell has without a job: a tool pressed
#: into where that path's part was reads only what that part would push.
_RAISED = (START[0], START[1], 0.2)


@pytest.mark.parametrize("ending", ["done", "stopped", "aborted", "failed"])
def test_a_jobs_part_is_gone_once_the_job_has_ended_however_it_ended(ending: str) -> None:
    traj = plan_path(start=_RAISED)
    rig = make_rig(rest_pose=(_RAISED[0], _RAISED[1], _RAISED[2] + 0.003, *DOWN_ROTVEC))
    rig.worker.open()
    rig.tick(3)
    run_job_to_phase(rig, traj, "polish")
    rig.tick(100)
    assert rig.cell.force_true_n > 5.0  # the part is there while its job runs
    if ending == "stopped":
        rig.send(Stop())
    elif ending == "aborted":
        rig.send(Abort())
    elif ending == "failed":
        rig.cell.inject("sensor_nan")
    rig.tick_until(lambda: bool(finished(rig)) and rig.worker.mode == "idle")
    assert finished(rig)[0].state == ("stopped" if ending == "aborted" else ending)
    rig.cell.clear()
    # An abort leaves the tool pressed on the part: the part stays until the tool is off it.
    assert (rig.cell.force_true_n > 5.0) == (ending == "aborted")
    # Lifted by hand, then pushed 2 mm into where the path's end was (the search is there or
    # before it).
    end = traj.p_base_m[-1]
    rig.cell.move_to([end[0], end[1], end[2] + 0.003, *DOWN_ROTVEC])
    rig.tick(2)
    rig.cell.move_to([end[0], end[1], end[2] - 0.002, *DOWN_ROTVEC])
    seen = len(rig.events_of(Snapshot))
    rig.tick(50)
    assert rig.cell.force_true_n == 0.0
    snaps = rig.events_of(Snapshot)[seen:]
    assert snaps and all(s.mode == "idle" for s in snaps)
    assert max(abs(s.force_measured_n) for s in snaps) < 3.0  # 0.5 N of noise
    # The next job has its own part again.
    rig.cell.move_to([_RAISED[0], _RAISED[1], _RAISED[2] + 0.003, *DOWN_ROTVEC])
    rig.send(start_job(traj, job_id=2))
    rig.tick_until(lambda: rig.phase() == "polish")
    rig.tick(100)
    assert rig.cell.force_true_n > 5.0
